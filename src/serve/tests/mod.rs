//! In-process tests over real loopback sockets, with a tonic client and reqwest.

mod batching;
mod errors;
mod fixture;
mod lifecycle;
mod models;
mod real_model;
mod slow_clients;
mod stream;
mod tls;
