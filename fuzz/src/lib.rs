//! What the fuzz targets share: the server's limits and a model's description, as a server
//! started with the shipped model and default options holds them.

use usip::serve::error::ServeError;
use usip::serve::limits::Limits;
use usip::serve::model_info::ModelInfo;

pub fn limits() -> Limits {
    Limits {
        // Small enough that a fuzzer reaches the limit; the checks are the same at any size.
        max_points: 4096,
        ..Limits::default()
    }
}

pub fn model() -> ModelInfo {
    ModelInfo {
        name: "fuzz".into(),
        version: "0".into(),
        config: serde_json::Value::Null,
        sha256: "0".repeat(64),
        min_points: 256,
        max_keypoints: 256,
        memory_bytes: 0,
    }
}

/// Every refusal maps to an error status on both transports and says what was wrong.
pub fn check_refusal(e: &ServeError) {
    let status = e.http_status();
    assert!(
        status.is_client_error() || status.is_server_error(),
        "{e}: {status}"
    );
    assert_ne!(e.grpc_code(), tonic::Code::Ok, "{e}");
    assert!(!e.to_string().is_empty());
    assert!(!e.reason().is_empty());
}
