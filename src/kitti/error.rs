use thiserror::Error;

/// Everything that can go wrong reading or writing KITTI odometry files.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum KittiError {
    #[error("cannot access {path}: {reason}")]
    Io { path: String, reason: String },
    #[error("{path} line {line}: {detail}")]
    Parse {
        path: String,
        line: usize,
        detail: String,
    },
    #[error("{path}: {detail}")]
    Invalid { path: String, detail: String },
}

impl KittiError {
    pub(crate) fn io(path: &std::path::Path, e: std::io::Error) -> Self {
        Self::Io {
            path: path.display().to_string(),
            reason: e.to_string(),
        }
    }
}

/// Reads a text file, mapping the error.
pub(crate) fn read_text(path: &std::path::Path) -> Result<String, KittiError> {
    std::fs::read_to_string(path).map_err(|e| KittiError::io(path, e))
}

/// Parses whitespace-separated floats, naming the line on failure.
pub(crate) fn parse_floats(
    fields: &[&str],
    path: &str,
    line: usize,
) -> Result<Vec<f64>, KittiError> {
    fields
        .iter()
        .map(|f| {
            f.parse::<f64>()
                .ok()
                .filter(|v| v.is_finite())
                .ok_or_else(|| KittiError::Parse {
                    path: path.to_string(),
                    line,
                    detail: format!("not a finite number: {f:?}"),
                })
        })
        .collect()
}
