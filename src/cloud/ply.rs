//! PLY reader and writer (being written; see issue [core]).

use super::{CloudError, PointCloud};

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PlyEncoding {
    Ascii,
    BinaryLittleEndian,
}

pub fn from_bytes(_bytes: &[u8]) -> Result<PointCloud, CloudError> {
    Err(CloudError::Unsupported {
        format: "PLY",
        detail: "reader not built yet".into(),
    })
}

pub fn to_bytes(_cloud: &PointCloud, _encoding: PlyEncoding) -> Vec<u8> {
    Vec::new()
}
