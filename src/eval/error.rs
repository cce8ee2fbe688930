use thiserror::Error;

use crate::cloud::CloudError;
use crate::detect::DetectError;

/// Why an evaluation, plot or rendering could not be produced.
#[derive(Debug, Error)]
pub enum EvalError {
    #[error("cannot read {path}: {reason}")]
    Io { path: String, reason: String },
    #[error("{path}: {source}")]
    Cloud { path: String, source: CloudError },
    #[error("{detector} failed on {cloud}: {source}")]
    Detect {
        detector: String,
        cloud: String,
        source: DetectError,
    },
    #[error("unknown detector {name:?}; known: {known}")]
    UnknownDetector { name: String, known: String },
    #[error("detector {name:?} is not available: {reason}")]
    Unavailable { name: String, reason: String },
    #[error("invalid evaluation setting: {0}")]
    Config(String),
    #[error("cannot draw {path}: {reason}")]
    Plot { path: String, reason: String },
    #[error("registration: {0}")]
    Register(#[from] crate::register::RegisterError),
    #[error("cannot encode the report: {0}")]
    Encode(String),
}
