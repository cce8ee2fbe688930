//! End-to-end checks of the simulator: files on disk, determinism, pose consistency, and the
//! sensor profiles' geometry and registration under their ground-truth poses.

use std::num::NonZero;
use std::path::Path;

use kiddo::{ImmutableKdTree, SquaredEuclidean};
use nalgebra::{Matrix3, Vector3};
use rand::SeedableRng;

use usip::cloud;
use usip::geometry::Rigid;
use usip::kitti::poses::camera_poses;
use usip::kitti::{Calib, OdometryRoot, protocol_pairs};
use usip::model::FpnConfig;
use usip::sim::material::{Material, SurfaceClass};
use usip::sim::primitive::Shape;
use usip::sim::profile::SensorProfile;
use usip::sim::pushbroom::{Pushbroom, PushbroomSequence};
use usip::sim::scene::{Primitive, Scene};
use usip::sim::sensor::SensorModel;
use usip::sim::writer::{DatasetSpec, write_dataset, write_pushbroom_dataset};
use usip::sim::{SimSequence, sequence_seed};
use usip::train::{Augment, ScanSet, make_pair};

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

// ---- Sensor profiles (issue 24): beam geometry against the datasheets, registration under
// ---- the ground-truth poses, and the datasets train and eval read.

/// Elevation (radians) of a sensor-frame point or direction.
fn elevation(p: [f32; 3]) -> f32 {
    (p[2] / (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt()).asin()
}

/// A spinning profile's datasheet figures, written out by hand (degrees, metres).
struct Spec {
    profile: SensorProfile,
    lasers: usize,
    top: f32,
    bottom: f32,
    /// Spacing between neighbouring lasers; `None` where it is not uniform (HDL-64E).
    spacing: Option<f32>,
    azimuths: usize,
    max_range: f32,
}

fn specs() -> Vec<Spec> {
    vec![
        Spec {
            profile: SensorProfile::Hdl64e,
            lasers: 64,
            top: 2.610,
            bottom: -23.741,
            spacing: None,
            azimuths: 2160,
            max_range: 120.0,
        },
        Spec {
            profile: SensorProfile::Hdl32e,
            lasers: 32,
            top: 10.67,
            bottom: -30.67,
            spacing: Some(4.0 / 3.0),
            azimuths: 2170,
            max_range: 100.0,
        },
        Spec {
            profile: SensorProfile::Vlp16,
            lasers: 16,
            top: 15.0,
            bottom: -15.0,
            spacing: Some(2.0),
            azimuths: 1808,
            max_range: 100.0,
        },
        Spec {
            profile: SensorProfile::Os1x64,
            lasers: 64,
            top: 22.5,
            bottom: -22.5,
            spacing: Some(45.0 / 63.0),
            azimuths: 1024,
            max_range: 120.0,
        },
        Spec {
            profile: SensorProfile::Os1x128,
            lasers: 128,
            top: 22.5,
            bottom: -22.5,
            spacing: Some(45.0 / 127.0),
            azimuths: 1024,
            max_range: 120.0,
        },
    ]
}

#[test]
fn spinning_profiles_fire_their_datasheet_beams() {
    let seq = SimSequence::plan(sequence_seed(24, 0), 2);
    for spec in specs() {
        let name = spec.profile.name();
        let sensor = spec.profile.spinning().unwrap();
        assert_eq!(sensor.profile, spec.profile);
        assert_eq!(sensor.max_range, spec.max_range, "{name}");
        // The generated rays: one per (laser, firing), at the datasheet elevations.
        assert_eq!(sensor.elevations.len(), spec.lasers, "{name}");
        assert_eq!(sensor.azimuths, spec.azimuths, "{name}");
        assert_eq!(sensor.rays(), spec.lasers * spec.azimuths, "{name}");
        let ring_elev: Vec<f32> = (0..spec.lasers)
            .map(|r| elevation(sensor.direction(r, 0).into()).to_degrees())
            .collect();
        assert!(
            (ring_elev[0] - spec.top).abs() < 1e-3,
            "{name} top {}",
            ring_elev[0]
        );
        let last = ring_elev[spec.lasers - 1];
        assert!((last - spec.bottom).abs() < 1e-3, "{name} bottom {last}");
        for w in ring_elev.windows(2) {
            assert!(w[0] > w[1], "{name}: lasers not top first");
            if let Some(s) = spec.spacing {
                assert!(
                    (w[0] - w[1] - s).abs() < 0.011,
                    "{name} spacing {}",
                    w[0] - w[1]
                );
            }
        }
        let step = 360.0 / spec.azimuths as f32;
        for r in [0, spec.lasers / 2, spec.lasers - 1] {
            for j in [0, 1, spec.azimuths / 3, spec.azimuths - 1] {
                let d = sensor.direction(r, j);
                assert!((d.norm() - 1.0).abs() < 1e-5);
                assert!((elevation(d.into()).to_degrees() - ring_elev[r]).abs() < 1e-3);
                let az = d.y.atan2(d.x).to_degrees();
                let want = sensor.phase(r).to_degrees() + j as f32 * step;
                let diff = (az - want).rem_euclid(360.0);
                assert!(
                    diff.min(360.0 - diff) < 2e-3,
                    "{name} ring {r} firing {j}: {az}"
                );
            }
        }
        // A scan of a street: every point lies on one of those rays, within the range limits.
        let scan = seq.scan(&sensor, 0);
        assert!(scan.cloud.len() > spec.lasers * spec.azimuths / 3, "{name}");
        let mut per_ring = vec![0usize; spec.lasers];
        for (p, &ring) in scan.cloud.points.iter().zip(&scan.ring) {
            let r = ring as usize;
            per_ring[r] += 1;
            assert!(
                (elevation(*p).to_degrees() - ring_elev[r]).abs() < 2e-3,
                "{name}"
            );
            let fire = ((p[1].atan2(p[0]) - sensor.phase(r)).to_degrees() / step)
                .rem_euclid(spec.azimuths as f32);
            let off = (fire - fire.round()).abs();
            assert!(off < 0.02, "{name}: a point between firings ({fire})");
            let range = (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt();
            assert!(range <= sensor.max_range + 1e-3 && range >= sensor.min_range - 1e-3);
        }
        assert!(
            per_ring.iter().all(|&n| n > 0),
            "{name}: a laser without returns"
        );
        assert!(per_ring.iter().all(|&n| n <= spec.azimuths), "{name}");
    }
}

/// A white cube room of half-size `half` around the origin (quads seen from inside).
fn white_room(half: f32) -> Scene {
    let axes = [Vector3::x(), Vector3::y(), Vector3::z()];
    let mut prims = Vec::new();
    for i in 0..3 {
        let (u, v) = (axes[(i + 1) % 3], axes[(i + 2) % 3]);
        for s in [-1.0f32, 1.0] {
            prims.push(Primitive {
                shape: Shape::Quad {
                    center: axes[i] * s * half,
                    u,
                    v,
                    half_u: half,
                    half_v: half,
                },
                material: 0,
                front_material: 0,
            });
        }
    }
    Scene::new(prims, vec![Material::solid(1.0, SurfaceClass::Building)])
}

#[test]
fn no_profile_returns_past_its_maximum_range() {
    for spec in specs() {
        // Without the car (it would hide the floor) and at a tenth of the firings.
        let mut sensor = spec.profile.spinning().unwrap().with_azimuths(200);
        sensor.ego.clear();
        let returns = |half: f32| {
            let scan = sensor.scan(&white_room(half), &Rigid::identity(), 5);
            let far = scan
                .cloud
                .points
                .iter()
                .map(|p| (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt())
                .fold(0.0f32, f32::max);
            (scan.cloud.len(), far)
        };
        // Walls at 10 m: almost every ray returns (2 % drop).
        let (near, _) = returns(10.0);
        assert!(
            near as f64 > 0.95 * sensor.rays() as f64,
            "{}",
            spec.profile.name()
        );
        // Walls just inside the maximum range (the corners lie beyond it).
        let (inside, far) = returns(spec.max_range * 0.55);
        assert!(
            inside > 0 && far <= spec.max_range + 0.1,
            "{}",
            spec.profile.name()
        );
        // Walls past it: nothing.
        let (beyond, _) = returns(spec.max_range + 1.0);
        assert_eq!(beyond, 0, "{}", spec.profile.name());
    }
}

#[test]
fn pushbroom_scans_its_vertical_plane_at_fifty_hertz() {
    let pb = Pushbroom::lms151();
    assert_eq!(pb.angles.len(), 541);
    assert!((pb.angles[0].to_degrees() + 135.0).abs() < 1e-4);
    assert!((pb.angles[540].to_degrees() - 135.0).abs() < 1e-4);
    for w in pb.angles.windows(2) {
        assert!(((w[1] - w[0]).to_degrees() - 0.5).abs() < 1e-4);
    }
    for i in 0..pb.angles.len() {
        let d = pb.direction(i);
        // In the plane across the vehicle; nothing within 45 degrees of straight up.
        assert_eq!(d.x, 0.0);
        assert!(d.z < 45f32.to_radians().cos() + 1e-5);
    }
    assert_eq!(pb.pulse.max_range, 50.0);
    let seq = PushbroomSequence::plan(sequence_seed(24, 0), 1, &pb);
    let lines = &seq.lines;
    assert!(lines.last().unwrap().travel >= 60.0);
    for w in lines.windows(2) {
        assert!((w[1].time - w[0].time - 0.02).abs() < 1e-9);
        assert!(w[1].travel > w[0].travel);
    }
    // The line poses follow the drive: at a frame's time they are the frame's pose.
    let tr = &seq.drive.trajectory;
    let l = lines.iter().position(|l| l.time >= tr.times[3]).unwrap();
    let a = (lines[l].time - tr.times[3]) / (tr.times[4] - tr.times[3]);
    let expect = tr.poses[3].translation * (1.0 - a) + tr.poses[4].translation * a;
    assert!((lines[l].pose.translation - expect).norm() < 1e-9);
    // A line's returns lie in the scan plane, within range, in the world frame.
    let line = seq.scan_line(&pb, 100);
    assert!(line.points.len() > 300, "{} returns", line.points.len());
    let vehicle = lines[100].pose.inverse();
    for p in &line.points {
        let v = vehicle.rotation * Vector3::from(*p) + vehicle.translation;
        let m = Vector3::new(pb.mount.x, pb.mount.y, pb.mount.z).cast::<f64>();
        let d = v - m;
        assert!(d.x.abs() < 1e-4, "{d:?}");
        assert!(d.norm() <= 50.0 + 1e-3 && d.norm() >= 0.5 - 1e-3);
    }
}

/// Median distance from each point of `a` to its nearest neighbour in `b`.
fn median_nn(a: &[[f32; 3]], b: &[[f32; 3]]) -> f32 {
    let tree: ImmutableKdTree<f32, 3> = ImmutableKdTree::new_from_slice(b).unwrap();
    let mut d: Vec<f32> = a
        .iter()
        .map(|p| {
            tree.query(p)
                .nearest_one::<SquaredEuclidean<f32>>()
                .execute()
                .distance
                .sqrt()
        })
        .collect();
    d.sort_by(f32::total_cmp);
    d[d.len() / 2]
}

#[test]
fn pushbroom_submaps_register_under_their_ground_truth_poses() {
    let pb = Pushbroom::lms151();
    let seq = PushbroomSequence::plan(sequence_seed(24, 1), 3, &pb);
    let mut maps = Vec::new();
    seq.for_each_submap(&pb, |k, s, t| {
        assert_eq!(k, maps.len());
        maps.push((s, t));
        Ok::<(), ()>(())
    })
    .unwrap();
    assert_eq!(maps.len(), 3);
    let cell = |p: &[f32; 3]| p.map(|v| (v / 0.2).floor() as i32);
    for (s, _) in &maps {
        let pts = &s.cloud.points;
        assert!(pts.len() > 16_384, "{} points", pts.len());
        assert!(s.raw_points > 3 * pts.len());
        // Cropped to 30 m around the centroid, one point a 0.2 m cell.
        assert!(
            pts.iter()
                .all(|p| (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt() <= 30.0)
        );
        let mut cells: Vec<[i32; 3]> = pts.iter().map(cell).collect();
        cells.sort();
        cells.dedup();
        assert_eq!(cells.len(), pts.len());
    }
    // The ground-truth pose maps the submap onto the world points of the line scans it holds.
    let first = seq.submap_lines(&pb.submap, 0);
    let raw: Vec<[f32; 3]> = first
        .flat_map(|l| seq.scan_line(&pb, l).points)
        .map(|p| p.map(|v| v as f32))
        .collect();
    let world = maps[0].0.pose.apply_all(&maps[0].0.cloud.points);
    let nn = median_nn(&world, &raw);
    assert!(nn < 0.1, "submap 0 lies {nn} m from its line scans");
    let turn = maps[0].0.pose.rotation.transpose() * maps[2].0.pose.rotation;
    eprintln!(
        "submap 0 to its lines: median NN {nn:.4} m; heading change over the drive {:.2} deg",
        turn[(1, 0)].atan2(turn[(0, 0)]).to_degrees()
    );
    // One submap every 10 m of travel, each recentred: neighbours' origins about 10 m apart.
    for w in maps.windows(2) {
        let d = (w[1].0.pose.translation - w[0].0.pose.translation).norm();
        assert!(d > 5.0 && d < 15.0, "origins {d} m apart");
        assert!(w[1].1 > w[0].1);
    }
    for w in maps.windows(2) {
        let (a, b) = (&w[0].0, &w[1].0);
        // Submap i+1 in submap i's frame, where both saw the street: within 25 m of both origins.
        let rel = a.pose.inverse().compose(&b.pose);
        let inside = |p: &[f32; 3], o: &[f32; 3]| {
            (0..3).map(|k| (p[k] - o[k]).powi(2)).sum::<f32>() < 25.0 * 25.0
        };
        let ob = rel.apply(&[0.0; 3]);
        let moved: Vec<[f32; 3]> = b
            .cloud
            .points
            .iter()
            .map(|p| rel.apply(p))
            .filter(|p| inside(p, &[0.0; 3]) && inside(p, &ob))
            .collect();
        assert!(moved.len() > 5000, "{} overlap points", moved.len());
        let (nn, plane) = overlap(&moved, &a.cloud.points);
        eprintln!("submaps: median NN {nn:.4} m, point-to-plane {plane:.4} m");
        assert!(nn < 0.1, "median nearest-neighbour distance {nn}");
        assert!(plane < 0.03, "median point-to-plane distance {plane}");
        // Half a metre off, they do not.
        let off = 0.5 / 3f32.sqrt();
        let shifted: Vec<[f32; 3]> = moved.iter().map(|p| p.map(|v| v + off)).collect();
        let (nn_off, plane_off) = overlap(&shifted, &a.cloud.points);
        eprintln!("0.5 m off: median NN {nn_off:.4} m, point-to-plane {plane_off:.4} m");
        assert!(nn_off > 0.2 && plane_off > 0.15, "{nn_off} {plane_off}");
        assert!(median_nn(&shifted, &a.cloud.points) > 2.0 * nn);
    }
}

#[test]
fn consecutive_scans_of_every_profile_register_under_their_poses() {
    let seq = SimSequence::plan(sequence_seed(24, 2), 5);
    let poses = &seq.trajectory.poses;
    assert!((poses[4].translation - poses[0].translation).norm() > 3.0);
    for spec in specs() {
        let sensor = spec.profile.spinning().unwrap();
        let world_points = |k: usize| -> Vec<[f32; 3]> {
            let scan = seq.scan(&sensor, k);
            scan.cloud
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
        // Scan 0 against scans 1-4 (a single sparse scan's rings are too far apart for
        // neighbourhoods), point to plane.
        let a = world_points(0);
        let b: Vec<[f32; 3]> = (1..5).flat_map(world_points).collect();
        let (_, plane) = overlap(&a, &b);
        let off = 0.5 / 3f32.sqrt();
        let shifted: Vec<[f32; 3]> = a.iter().map(|p| p.map(|v| v + off)).collect();
        let (_, plane_off) = overlap(&shifted, &b);
        eprintln!(
            "{}: median point-to-plane {plane:.4} m, 0.5 m off {plane_off:.4} m ({} points)",
            spec.profile.name(),
            a.len()
        );
        assert!(plane < 0.05, "{}: {plane}", spec.profile.name());
        assert!(plane_off > 0.15, "{}: {plane_off}", spec.profile.name());
    }
}

#[test]
fn profile_datasets_read_back_for_train_and_eval() {
    // A VLP-16 dataset: KITTI layout, the sensor named in the README's command line.
    let dir = tempfile::tempdir().unwrap();
    let spec = DatasetSpec {
        sequences: 1,
        frames: 2,
        seed: 9,
    };
    let vlp = SensorModel::vlp16().with_azimuths(400);
    write_dataset(dir.path(), &spec, &vlp, &|| {}).unwrap();
    let readme = std::fs::read_to_string(dir.path().join("README.md")).unwrap();
    assert!(
        readme.contains("Made by `usip simulate --sensor vlp16 --sequences 1 --frames 2 --seed 9`")
    );
    assert!(readme.contains("VLP-16 model"));
    let read = OdometryRoot::open(dir.path())
        .unwrap()
        .sequence("00")
        .unwrap();
    assert_eq!(read.len(), 2);
    assert_eq!(
        read.scan(1).unwrap(),
        SimSequence::plan(sequence_seed(9, 0), 2)
            .scan(&vlp, 1)
            .cloud
    );
    // The default profile's README keeps its old command line (existing data depend on it).
    let d64 = tempfile::tempdir().unwrap();
    write_dataset(
        d64.path(),
        &spec,
        &SensorModel::hdl64e().with_azimuths(100),
        &|| {},
    )
    .unwrap();
    let readme = std::fs::read_to_string(d64.path().join("README.md")).unwrap();
    assert!(readme.contains("Made by `usip simulate --sequences 1 --frames 2 --seed 9`"));

    // A pushbroom dataset: one submap a frame, poses the submap frames'.
    let pb = Pushbroom::lms151();
    let spec = DatasetSpec {
        sequences: 1,
        frames: 3,
        seed: 24,
    };
    let a = tempfile::tempdir().unwrap();
    write_pushbroom_dataset(a.path(), &spec, &pb, &|| {}).unwrap();
    let seq = PushbroomSequence::plan(sequence_seed(24, 0), 3, &pb);
    let mut maps = Vec::new();
    seq.for_each_submap(&pb, |_, s, _| {
        maps.push(s);
        Ok::<(), ()>(())
    })
    .unwrap();
    let read = OdometryRoot::open(a.path())
        .unwrap()
        .sequence("00")
        .unwrap();
    assert_eq!(read.len(), 3);
    let v = read.poses.as_ref().unwrap();
    for k in 0..3 {
        assert_eq!(read.scan(k).unwrap().points, maps[k].cloud.points);
        let rel_true = maps[0].pose.inverse().compose(&maps[k].pose);
        let rel_read = v[0].inverse().compose(&v[k]);
        assert!((rel_true.translation - rel_read.translation).norm() < 1e-9);
        assert!((rel_true.rotation - rel_read.rotation).norm() < 1e-9);
    }
    let readme = std::fs::read_to_string(a.path().join("README.md")).unwrap();
    assert!(readme.contains("--sensor pushbroom --sequences 1 --frames 3 --seed 24"));
    // Same seed, same bytes.
    let b = tempfile::tempdir().unwrap();
    write_pushbroom_dataset(b.path(), &spec, &pb, &|| {}).unwrap();
    assert_eq!(files_under(a.path()), files_under(b.path()));
    // Training reads the submaps as scans and builds a pair from one.
    let set = ScanSet::open(a.path(), &[]).unwrap();
    assert_eq!(set.train.len(), 3);
    let config = FpnConfig::paper();
    let submap = usip::cloud::read(&set.train[1]).unwrap();
    let pair = make_pair(
        &submap,
        &config,
        &Augment::default(),
        &mut rand_pcg::Pcg64Mcg::seed_from_u64(1),
    );
    assert_eq!(pair.first.points.len(), config.points);
    // Evaluation's protocol finds the pairs of submaps less than the spacing apart.
    let pairs = protocol_pairs(&read.scans, v, 12.0, 12.0, 0);
    assert!(!pairs.is_empty());
}
