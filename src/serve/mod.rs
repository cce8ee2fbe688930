//! The detection service: one inference engine behind gRPC (tonic) and HTTP (axum).
//!
//! Split as in text-embeddings-inference: the transports (`grpc`, `http`) only translate;
//! `admission` decides what may enter, `engine` what runs and when.

pub mod admission;
pub mod auth;
pub mod classical;
pub mod codec;
pub mod config;
pub mod deadline;
pub mod drain;
pub mod engine;
pub mod error;
pub mod gate;
pub mod grpc;
pub mod health;
pub mod http;
pub mod idle_trim;
pub mod json;
pub mod limits;
pub mod linger;
pub mod metrics;
pub mod model_info;
pub mod models;
pub mod multipart;
pub mod odometry;
pub mod pace;
pub mod proto;
pub mod records;
pub mod register;
pub mod request;
pub mod server;
pub mod shutdown;
pub mod state;
pub mod tls;
pub mod viewer;
pub mod wire;

#[cfg(test)]
mod tests;

pub use config::{BatchingConfig, LogFormat, ServeConfig};
pub use error::ServeError;
pub use limits::Limits;
pub use model_info::ModelInfo;
pub use server::{Server, StartError};
