//! End-to-end suite: the real `usip serve` binary with the shipped model, over real sockets,
//! driven by the Rust gRPC client, HTTP, `curl` and a Python grpcio client.
//! One binary so the crate links once; each test starts its own server (it loads in well under a second).

#[path = "integration/checks.rs"]
mod checks;
#[path = "integration/external_clients.rs"]
mod external_clients;
#[path = "integration/formats.rs"]
mod formats;
#[path = "integration/harness.rs"]
mod harness;
#[path = "integration/load.rs"]
mod load;
#[path = "integration/models.rs"]
mod models;
#[path = "integration/python_client.rs"]
mod python_client;
#[path = "integration/register_api.rs"]
mod register_api;
#[path = "integration/registration.rs"]
mod registration;
#[path = "integration/scans.rs"]
mod scans;
#[path = "integration/schemathesis.rs"]
mod schemathesis;
#[path = "integration/streaming.rs"]
mod streaming;
#[path = "integration/transports.rs"]
mod transports;
#[path = "integration/viewer.rs"]
mod viewer;
