use thiserror::Error;

/// Everything that can be wrong with a point cloud or its encoding.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum CloudError {
    #[error("byte length {len} is not a multiple of the {record}-byte record")]
    RecordLength { len: usize, record: usize },
    #[error("point {index} has a non-finite coordinate (NaN or Inf)")]
    NonFinite { index: usize },
    #[error("cloud has {got} points, fewer than the {min} required")]
    TooFewPoints { got: usize, min: usize },
    #[error("cloud has {got} points, more than the limit of {max}")]
    TooManyPoints { got: usize, max: usize },
    #[error("{points} points but {values} per-point values")]
    LengthMismatch { points: usize, values: usize },
    #[error("unsupported {format} variant: {detail}")]
    Unsupported {
        format: &'static str,
        detail: String,
    },
    #[error("malformed {format}: {detail}")]
    Malformed {
        format: &'static str,
        detail: String,
    },
    #[error("unknown point cloud file type for {path}: expected .bin, .pcd or .ply")]
    UnknownExtension { path: String },
    #[error("cannot read {path}: {reason}")]
    Io { path: String, reason: String },
}
