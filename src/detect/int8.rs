//! A model's int8 form: each layer's input range, calibrated on simulated scans by
//! `usip quantize` and kept in the model folder as `int8.json`, and the precision a detector
//! runs at.

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::model::ModelError;

/// The calibration's file in a model folder.
pub const INT8_FILE: &str = "int8.json";
/// This build reads calibrations of this format.
pub const INT8_FORMAT: u32 = 1;
/// Under [`Precision::Auto`], int8 is kept only if at least this share of the calibration
/// scene's proposals lie within [`AUTO_DISTANCE`] of their f32 positions.
pub const AUTO_SHARE: f64 = 0.95;
/// Metres: the "a user would not notice" (2 cm, a tenth of the voxel).
pub const AUTO_DISTANCE: f32 = 0.02;

/// The precision the CPU path's network runs at.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, clap::ValueEnum)]
pub enum Precision {
    /// f32 throughout (with AMX tiles where `--matmul` allows them).
    #[default]
    F32,
    /// 16-bit integer products (each row quantised on its own step, each weight column on its
    /// own scale, summed exactly in i32), unchecked; needs no calibration file.
    Int16,
    /// int8 products on the model folder's calibration (`usip quantize`), unchecked
    /// (experimental: 8 bits move most proposals over 2 cm, docs/performance.md).
    Int8,
    /// int16 where, checked at load, at least 95% of the calibration scene's proposals stay
    /// within 2 cm of f32's and the CPU has no AMX tiles in use (they are faster); f32 otherwise.
    Auto,
}

/// Each layer's calibrated input range and how it was made.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Int8Calibration {
    pub format: u32,
    /// The `usip quantize` line that made it.
    pub command: String,
    /// The scans it saw.
    pub data: String,
    pub clouds: usize,
    /// SHA-256 of the weights it was calibrated for.
    pub weights_sha256: String,
    /// Per layer of the CPU path, in its fixed order: (min, max) of its inputs, or none (a layer
    /// that stays in f32).
    pub ranges: Vec<Option<(f32, f32)>>,
}

impl Int8Calibration {
    /// The calibration in `dir`, if it has one.
    pub fn read(dir: &Path) -> Result<Option<Self>, ModelError> {
        let path = dir.join(INT8_FILE);
        let invalid = |reason: String| ModelError::Manifest {
            path: path.clone(),
            reason,
        };
        let text = match std::fs::read_to_string(&path) {
            Ok(t) => t,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
            Err(e) => {
                return Err(ModelError::Io {
                    path: path.clone(),
                    reason: e.to_string(),
                });
            }
        };
        let c: Self = serde_json::from_str(&text).map_err(|e| invalid(e.to_string()))?;
        if c.format != INT8_FORMAT {
            return Err(invalid(format!(
                "format {} (this build reads {INT8_FORMAT})",
                c.format
            )));
        }
        Ok(Some(c))
    }

    /// Writes it into `dir` through a temporary file and a rename.
    pub fn write(&self, dir: &Path) -> std::io::Result<()> {
        let text = serde_json::to_string_pretty(self).expect("a calibration serialises");
        crate::atomic_file::write_atomic(&dir.join(INT8_FILE), text.as_bytes())
    }
}

/// The share of proposals (matched by index: the same node's proposal) within `distance` of
/// the reference's.
pub fn share_within(a: &[super::Keypoint], b: &[super::Keypoint], distance: f32) -> f64 {
    let near = a
        .iter()
        .zip(b)
        .filter(|(p, q)| crate::geometry::dist2(&p.position, &q.position) <= distance * distance)
        .count();
    near as f64 / a.len().max(1) as f64
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::detect::Keypoint;

    #[test]
    fn a_calibration_round_trips_and_a_missing_one_is_none() {
        let dir = tempfile::tempdir().unwrap();
        assert_eq!(Int8Calibration::read(dir.path()).unwrap(), None);
        let c = Int8Calibration {
            format: INT8_FORMAT,
            command: "usip quantize".into(),
            data: "data/sim-v1".into(),
            clouds: 3,
            weights_sha256: "ab".into(),
            ranges: vec![Some((-1.5, 2.25)), None, Some((0.0, 7.0))],
        };
        c.write(dir.path()).unwrap();
        assert_eq!(Int8Calibration::read(dir.path()).unwrap(), Some(c.clone()));
        let other = Int8Calibration { format: 9, ..c };
        other.write(dir.path()).unwrap();
        let e = Int8Calibration::read(dir.path()).unwrap_err().to_string();
        assert!(e.contains("format 9"), "{e}");
    }

    #[test]
    fn the_share_within_counts_proposals_by_index() {
        let k = |x: f32| Keypoint {
            position: [x, 0.0, 0.0],
            sigma: 1.0,
        };
        let a = [k(0.0), k(1.0), k(2.0), k(3.0)];
        let b = [k(0.01), k(1.03), k(2.0), k(3.019)];
        assert_eq!(share_within(&a, &b, 0.02), 0.75);
    }
}
