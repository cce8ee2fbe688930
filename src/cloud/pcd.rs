//! PCD reader and writer (being written; see issue [core]).

use super::{CloudError, PointCloud};

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PcdEncoding {
    Ascii,
    Binary,
}

pub fn from_bytes(_bytes: &[u8]) -> Result<PointCloud, CloudError> {
    Err(CloudError::Unsupported {
        format: "PCD",
        detail: "reader not built yet".into(),
    })
}

pub fn to_bytes(_cloud: &PointCloud, _encoding: PcdEncoding) -> Vec<u8> {
    Vec::new()
}
