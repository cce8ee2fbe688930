//! What can go wrong before or around the streaming itself.

use thiserror::Error;

use crate::kitti::KittiError;

/// A client error: bad settings, unreadable inputs, no server to talk to.
#[derive(Debug, Error)]
pub enum ClientError {
    #[error("server {url:?}: {reason}")]
    BadServer { url: String, reason: String },
    #[error("no server address: {0}")]
    NoEndpoints(String),
    #[error("shard {spec:?}: {reason}")]
    BadShard { spec: String, reason: String },
    #[error("{path}: {reason}")]
    Io { path: String, reason: String },
    #[error("{first} and {second} would both write the result {name}")]
    DuplicateName {
        name: String,
        first: String,
        second: String,
    },
    #[error(transparent)]
    Kitti(#[from] KittiError),
}

impl ClientError {
    pub(crate) fn io(path: &std::path::Path, e: impl std::fmt::Display) -> Self {
        Self::Io {
            path: path.display().to_string(),
            reason: e.to_string(),
        }
    }
}
