//! End-to-end checks of the simulator: files on disk, determinism, and pose consistency.

use std::num::NonZero;
use std::path::Path;

use kiddo::{ImmutableKdTree, SquaredEuclidean};
use nalgebra::{Matrix3, Vector3};

use usip::cloud;
use usip::kitti::poses::camera_poses;
use usip::kitti::{Calib, OdometryRoot};
use usip::sim::material::SurfaceClass;
use usip::sim::sensor::SensorModel;
use usip::sim::writer::{DatasetSpec, write_dataset};
use usip::sim::{SimSequence, sequence_seed};

fn files_under(dir: &Path) -> Vec<(String, Vec<u8>)> {
    let mut out = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else {
                let rel = p.strip_prefix(dir).unwrap().display().to_string();
                out.push((rel, std::fs::read(&p).unwrap()));
            }
        }
    }
    out.sort();
    out
}

#[test]
fn written_files_read_back_exactly_and_same_seed_same_bytes() {
    let sensor = SensorModel::hdl64e().with_azimuths(360);
    let spec = DatasetSpec {
        sequences: 2,
        frames: 3,
        seed: 42,
    };
    let a = tempfile::tempdir().unwrap();
    write_dataset(a.path(), &spec, &sensor, &|| {}).unwrap();
    let root = OdometryRoot::open(a.path()).unwrap();
    assert_eq!(root.sequence_ids().unwrap(), vec!["00", "01"]);
    let seq = SimSequence::plan(sequence_seed(42, 1), 3);
    let read = root.sequence("01").unwrap();
    assert_eq!(read.len(), 3);
    for k in 0..3 {
        let expect = seq.scan(&sensor, k).cloud;
        let got = read.scan(k).unwrap();
        assert!(expect.len() > 1000);
        assert_eq!(got.len(), expect.len());
        let bits = |c: &cloud::PointCloud| -> Vec<u32> {
            c.points
                .iter()
                .flat_map(|p| p.map(f32::to_bits))
                .chain(c.intensity.as_ref().unwrap().iter().map(|v| v.to_bits()))
                .collect()
        };
        assert_eq!(bits(&got), bits(&expect));
    }
    let calib = Calib::kitti_like();
    assert_eq!(read.calib.as_ref().unwrap(), &calib);
    assert_eq!(read.times.as_ref().unwrap(), &seq.trajectory.times);
    // poses/01.txt holds exactly the camera poses of the drive.
    let cam = usip::kitti::poses::read_poses(&a.path().join("poses/01.txt")).unwrap();
    assert_eq!(cam, camera_poses(&seq.trajectory.poses, &calib));
    // The reader's Velodyne poses reproduce the drive's relative motion.
    let v = read.poses.as_ref().unwrap();
    let rel_true = seq.trajectory.poses[0]
        .inverse()
        .compose(&seq.trajectory.poses[2]);
    let rel_read = v[0].inverse().compose(&v[2]);
    assert!((rel_true.translation - rel_read.translation).norm() < 1e-9);
    assert!((rel_true.rotation - rel_read.rotation).norm() < 1e-9);
    assert!(a.path().join("README.md").is_file());

    let b = tempfile::tempdir().unwrap();
    write_dataset(b.path(), &spec, &sensor, &|| {}).unwrap();
    assert_eq!(files_under(a.path()), files_under(b.path()));
    let c = tempfile::tempdir().unwrap();
    write_dataset(c.path(), &DatasetSpec { seed: 43, ..spec }, &sensor, &|| {}).unwrap();
    assert_ne!(files_under(a.path()), files_under(c.path()));
}

/// Median nearest-neighbour and point-to-plane distances from `a` to `b`.
fn overlap(a: &[[f32; 3]], b: &[[f32; 3]]) -> (f32, f32) {
    let tree: ImmutableKdTree<f32, 3> = ImmutableKdTree::new_from_slice(b).unwrap();
    let mut nn = Vec::new();
    let mut plane = Vec::new();
    for p in a {
        let near = tree
            .query(p)
            .nearest_n::<SquaredEuclidean<f32>>(NonZero::new(10).unwrap())
            .execute();
        nn.push(near[0].distance.sqrt());
        let pts: Vec<Vector3<f32>> = near
            .iter()
            .map(|r| Vector3::from(b[r.item as usize]))
            .collect();
        let mean = pts.iter().sum::<Vector3<f32>>() / pts.len() as f32;
        let cov: Matrix3<f32> = pts
            .iter()
            .map(|q| (q - mean) * (q - mean).transpose())
            .sum();
        let eig = cov.symmetric_eigen();
        let i = eig.eigenvalues.imin();
        let n = eig.eigenvectors.column(i);
        plane.push((Vector3::from(*p) - mean).dot(&n).abs());
    }
    let median = |mut v: Vec<f32>| {
        v.sort_by(f32::total_cmp);
        v[v.len() / 2]
    };
    (median(nn), median(plane))
}

#[test]
fn frames_overlap_on_static_structure() {
    let sensor = SensorModel::hdl64e();
    let spec = DatasetSpec {
        sequences: 1,
        frames: 5,
        seed: 7,
    };
    let dir = tempfile::tempdir().unwrap();
    write_dataset(dir.path(), &spec, &sensor, &|| {}).unwrap();
    let read = OdometryRoot::open(dir.path())
        .unwrap()
        .sequence("00")
        .unwrap();
    let poses = read.poses.clone().unwrap();
    let seq = SimSequence::plan(sequence_seed(7, 0), 5);
    // Static, deterministic surfaces only: no leaves, glass or screens (their returns scatter).
    let world_points = |k: usize| -> Vec<[f32; 3]> {
        let scan = seq.scan(&sensor, k);
        let cloud = read.scan(k).unwrap();
        assert_eq!(cloud.points, scan.cloud.points);
        cloud
            .points
            .iter()
            .zip(&scan.class)
            .filter(|(p, c)| {
                (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt() < 30.0
                    && !matches!(c, SurfaceClass::Vegetation | SurfaceClass::Vehicle)
            })
            .map(|(p, _)| poses[k].apply(p))
            .collect()
    };
    // Frame 0 against the union of frames 1-4 (a denser reference: nearest neighbours between
    // two single scans are limited by the ring spacing, not by the poses).
    let a = world_points(0);
    let b: Vec<[f32; 3]> = (1..5).flat_map(world_points).collect();
    let moved = (poses[4].translation - poses[0].translation).norm();
    assert!(moved > 3.0, "the vehicle moved {moved} m");
    let (nn, plane) = overlap(&a, &b);
    eprintln!(
        "median NN {nn:.4} m, median point-to-plane {plane:.4} m over {} points",
        a.len()
    );
    assert!(plane < 0.05, "median point-to-plane distance {plane}");
    assert!(nn < 0.05, "median nearest-neighbour distance {nn}");
}
