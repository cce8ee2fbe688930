//! `poses/NN.txt` (camera-0 poses, 3x4 a line) and `times.txt`, and the Velodyne-frame poses
//! they imply: V = Tr^-1 P Tr.

use std::path::Path;

use super::calib::{Calib, format_row};
use super::error::{KittiError, parse_floats, read_text};
use crate::geometry::Rigid;

/// Parses a poses file: one 3x4 row-major matrix per non-empty line.
pub fn parse_poses(text: &str, path: &str) -> Result<Vec<Rigid>, KittiError> {
    let mut out = Vec::new();
    for (n, line) in text.lines().enumerate() {
        let fields: Vec<&str> = line.split_whitespace().collect();
        if fields.is_empty() {
            continue;
        }
        let v = parse_floats(&fields, path, n + 1)?;
        let m: [f64; 12] = v.try_into().map_err(|v: Vec<f64>| KittiError::Parse {
            path: path.to_string(),
            line: n + 1,
            detail: format!("{} numbers, expected 12", v.len()),
        })?;
        out.push(Rigid::from_3x4(&m));
    }
    Ok(out)
}

pub fn read_poses(path: &Path) -> Result<Vec<Rigid>, KittiError> {
    parse_poses(&read_text(path)?, &path.display().to_string())
}

/// Poses text, exact on reading back.
pub fn format_poses(poses: &[Rigid]) -> String {
    poses
        .iter()
        .map(|p| format_row(&p.to_3x4()) + "\n")
        .collect()
}

/// Parses times.txt: one number of seconds per non-empty line.
pub fn parse_times(text: &str, path: &str) -> Result<Vec<f64>, KittiError> {
    let mut out = Vec::new();
    for (n, line) in text.lines().enumerate() {
        let fields: Vec<&str> = line.split_whitespace().collect();
        match fields.len() {
            0 => continue,
            1 => out.push(parse_floats(&fields, path, n + 1)?[0]),
            k => {
                return Err(KittiError::Parse {
                    path: path.to_string(),
                    line: n + 1,
                    detail: format!("{k} fields, expected 1"),
                });
            }
        }
    }
    Ok(out)
}

pub fn read_times(path: &Path) -> Result<Vec<f64>, KittiError> {
    parse_times(&read_text(path)?, &path.display().to_string())
}

pub fn format_times(times: &[f64]) -> String {
    times.iter().map(|t| format!("{t:e}\n")).collect()
}

/// Velodyne poses in the first camera frame's world: V_k = Tr^-1 P_k Tr.
pub fn velodyne_poses(camera: &[Rigid], calib: &Calib) -> Vec<Rigid> {
    let inv = calib.tr_inverse();
    camera
        .iter()
        .map(|p| inv.compose(p).compose(&calib.tr))
        .collect()
}

/// Camera-0 poses for Velodyne poses given in any world frame: P_k = Tr V_0^-1 V_k Tr^-1,
/// so that the first camera pose is the identity, as in KITTI.
pub fn camera_poses(velodyne: &[Rigid], calib: &Calib) -> Vec<Rigid> {
    let Some(first) = velodyne.first() else {
        return Vec::new();
    };
    let to_first = first.inverse();
    let inv = calib.tr_inverse();
    velodyne
        .iter()
        .map(|v| calib.tr.compose(&to_first.compose(v)).compose(&inv))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn camera_and_velodyne_poses_are_inverse_conversions() {
        let calib = Calib::kitti_like();
        let v = vec![
            Rigid::from_yaw(0.3, [10.0, -4.0, 1.7]),
            Rigid::from_yaw(0.5, [11.0, -3.2, 1.75]),
        ];
        let cam = camera_poses(&v, &calib);
        assert!((cam[0].rotation - nalgebra::Matrix3::identity()).norm() < 1e-12);
        assert!(cam[0].translation.norm() < 1e-12);
        let back = velodyne_poses(&cam, &calib);
        // Relative Velodyne motion is preserved.
        let rel_in = v[0].inverse().compose(&v[1]);
        let rel_out = back[0].inverse().compose(&back[1]);
        assert!((rel_in.rotation - rel_out.rotation).norm() < 1e-12);
        assert!((rel_in.translation - rel_out.translation).norm() < 1e-12);
        // Forward driving in the Velodyne frame (x) is forward in camera 0 (z).
        let step = Rigid::from_yaw(0.0, [1.0, 0.0, 0.0]);
        let c = camera_poses(&[Rigid::identity(), step], &calib);
        assert!(c[1].translation.z > 0.99);
        let text = format_poses(&cam);
        assert_eq!(parse_poses(&text, "mem").unwrap(), cam);
        assert!(parse_poses("1 2 3\n", "mem").is_err());
        let times = vec![0.0, 0.1036, 0.2071999];
        assert_eq!(parse_times(&format_times(&times), "mem").unwrap(), times);
        assert!(parse_times("0.1 0.2\n", "mem").is_err());
    }
}
