//! The batch client: streams scans to one or more `usip serve` replicas, balancing on the
//! client side, retrying transient failures, and writing one result file per scan.

pub mod backoff;
pub mod balancer;
pub mod context;
pub mod endpoint;
pub mod error;
pub mod input;
pub mod output;
pub mod probe;
pub mod queue;
pub mod runner;
pub mod shard;
pub mod stream;

pub use balancer::{Balancer, Endpoint, EndpointStats};
pub use context::{Context, RunSettings};
pub use error::ClientError;
pub use input::ScanJob;
pub use output::ResultFormat;
pub use runner::{Summary, run};
pub use shard::Shard;
