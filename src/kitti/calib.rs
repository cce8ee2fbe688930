//! `calib.txt`: camera projection matrices P0..P3 and Tr (Velodyne to camera 0).

use std::path::Path;

use nalgebra::{Matrix3, Rotation3};

use super::error::{KittiError, parse_floats, read_text};
use crate::geometry::Rigid;

/// A sequence's calibration.
#[derive(Debug, Clone, PartialEq)]
pub struct Calib {
    /// P0..P3 (3x4 row-major) where present.
    pub projections: Vec<(String, [f64; 12])>,
    /// Maps Velodyne coordinates into the camera-0 frame.
    pub tr: Rigid,
}

impl Calib {
    /// KITTI odometry sequence 00's calibration, with Tr's rotation made exactly orthonormal
    /// (the published one deviates by about 1e-6) so simulated poses invert exactly.
    pub fn kitti_like() -> Self {
        let p = |tx: f64, ty: f64, tz: f64| {
            [
                718.856, 0.0, 607.1928, tx, 0.0, 718.856, 185.2157, ty, 0.0, 0.0, 1.0, tz,
            ]
        };
        let tr = Rigid::from_3x4(&[
            4.276802385584e-04,
            -9.999672484946e-01,
            -8.084491683471e-03,
            -1.198459927713e-02,
            -7.210626507497e-03,
            8.081198471645e-03,
            -9.999413164504e-01,
            -5.403984729748e-02,
            9.999738645903e-01,
            4.859485810390e-04,
            -7.206933692422e-03,
            -2.921968648686e-01,
        ]);
        let rot = Rotation3::from_matrix_eps(&tr.rotation, 1e-15, 100, Rotation3::identity());
        Self {
            projections: vec![
                ("P0".into(), p(0.0, 0.0, 0.0)),
                ("P1".into(), p(-386.1448, 0.0, 0.0)),
                ("P2".into(), p(45.38225, -0.1130887, 3.779761e-03)),
                ("P3".into(), p(-337.2877, 2.369057, 4.915215e-03)),
            ],
            tr: Rigid::new(*rot.matrix(), tr.translation),
        }
    }

    /// Parses calib.txt text; `Tr:` (or `Tr_velo_to_cam:`) is required.
    pub fn parse(text: &str, path: &str) -> Result<Self, KittiError> {
        let mut projections = Vec::new();
        let mut tr = None;
        for (n, line) in text.lines().enumerate() {
            let Some((key, rest)) = line.split_once(':') else {
                continue;
            };
            let fields: Vec<&str> = rest.split_whitespace().collect();
            let key = key.trim();
            if !(key.starts_with('P') || key.starts_with("Tr")) {
                continue;
            }
            let v = parse_floats(&fields, path, n + 1)?;
            let m: [f64; 12] = v.try_into().map_err(|v: Vec<f64>| KittiError::Parse {
                path: path.to_string(),
                line: n + 1,
                detail: format!("{key} has {} numbers, expected 12", v.len()),
            })?;
            if key == "Tr" || key == "Tr_velo_to_cam" {
                tr = Some(Rigid::from_3x4(&m));
            } else {
                projections.push((key.to_string(), m));
            }
        }
        let tr = tr.ok_or_else(|| KittiError::Invalid {
            path: path.to_string(),
            detail: "no Tr line".into(),
        })?;
        if tr.rotation.determinant().abs() < 1e-6 {
            return Err(KittiError::Invalid {
                path: path.to_string(),
                detail: "Tr is singular".into(),
            });
        }
        Ok(Self { projections, tr })
    }

    pub fn read(path: &Path) -> Result<Self, KittiError> {
        Self::parse(&read_text(path)?, &path.display().to_string())
    }

    /// calib.txt text; numbers in shortest round-trip form, so reading back is exact.
    pub fn to_text(&self) -> String {
        let mut out = String::new();
        for (name, m) in &self.projections {
            out.push_str(&format!("{name}: {}\n", format_row(m)));
        }
        out.push_str(&format!("Tr: {}\n", format_row(&self.tr.to_3x4())));
        out
    }

    /// Tr^-1 as a true affine inverse (Tr's rotation need not be exactly orthonormal).
    pub fn tr_inverse(&self) -> Rigid {
        affine_inverse(&self.tr)
    }
}

/// The inverse of p -> A p + t for a general invertible A.
pub fn affine_inverse(t: &Rigid) -> Rigid {
    let inv: Matrix3<f64> = t.rotation.try_inverse().unwrap_or(t.rotation.transpose());
    Rigid::new(inv, -(inv * t.translation))
}

/// Twelve numbers separated by spaces, each in `{:e}` (shortest exact) form.
pub fn format_row(m: &[f64; 12]) -> String {
    m.iter()
        .map(|v| format!("{v:e}"))
        .collect::<Vec<_>>()
        .join(" ")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_and_orthonormal_tr() {
        let c = Calib::kitti_like();
        let r = c.tr.rotation;
        assert!((r * r.transpose() - Matrix3::identity()).norm() < 1e-12);
        // Tr maps Velodyne forward (x) to camera forward (z).
        let fwd = c.tr.rotation * nalgebra::Vector3::x();
        assert!(fwd.z > 0.999);
        let back = Calib::parse(&c.to_text(), "mem").unwrap();
        assert_eq!(back, c);
        assert!(Calib::parse("P0: 1 2 3\n", "mem").is_err());
        assert!(Calib::parse("P0: 1 2 x 4 5 6 7 8 9 10 11 12\n", "mem").is_err());
        assert!(matches!(
            Calib::parse("P0: 1 0 0 0 0 1 0 0 0 0 1 0\n", "mem"),
            Err(KittiError::Invalid { .. })
        ));
    }
}
