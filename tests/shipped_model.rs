//! The model shipped in models/default: it loads from the default location, has not degenerated
//! (paper Sec. 5), and beats random keypoints on held-out simulated and on real KITTI pairs.

use std::path::PathBuf;

use nalgebra::{Matrix3, SymmetricEigen, Vector3};
use rand::SeedableRng;
use rand::seq::index::sample;
use rand_pcg::Pcg64Mcg;
use usip::cloud::{self, PointCloud};
use usip::detect::{DetectOptions, Detector, UsipDetector};
use usip::eval::relative_repeatability;
use usip::geometry::Rigid;
use usip::model::default_model_dir;
use usip::sim::SimSequence;
use usip::sim::sensor::SensorModel;

fn shipped() -> UsipDetector {
    let dir = default_model_dir();
    UsipDetector::load(&dir)
        .unwrap_or_else(|e| panic!("the shipped model at {} must load: {e}", dir.display()))
}

/// Standard deviations along the principal axes, largest first.
fn principal_spread(points: &[[f32; 3]]) -> [f64; 3] {
    let n = points.len() as f64;
    let mean = points.iter().fold(Vector3::zeros(), |s, p| {
        s + Vector3::new(p[0] as f64, p[1] as f64, p[2] as f64)
    }) / n;
    let cov = points.iter().fold(Matrix3::zeros(), |c, p| {
        let d = Vector3::new(p[0] as f64, p[1] as f64, p[2] as f64) - mean;
        c + d * d.transpose()
    }) / n;
    let mut ev: Vec<f64> = SymmetricEigen::new(cov)
        .eigenvalues
        .iter()
        .map(|v| v.max(0.0).sqrt())
        .collect();
    ev.sort_by(|a, b| b.total_cmp(a));
    [ev[0], ev[1], ev[2]]
}

fn mean_distance_to_cloud(points: &[[f32; 3]], cloud: &PointCloud) -> f64 {
    use kiddo::{ImmutableKdTree, SquaredEuclidean};
    let tree: ImmutableKdTree<f32, 3> = ImmutableKdTree::new_from_slice(&cloud.points).unwrap();
    points
        .iter()
        .map(|p| {
            (tree
                .query(p)
                .nearest_one::<SquaredEuclidean<f32>>()
                .execute()
                .distance as f64)
                .sqrt()
        })
        .sum::<f64>()
        / points.len() as f64
}

fn random_raw(cloud: &PointCloud, k: usize, seed: u64) -> Vec<[f32; 3]> {
    let mut rng = Pcg64Mcg::seed_from_u64(seed);
    sample(&mut rng, cloud.len(), k)
        .into_iter()
        .map(|i| cloud.points[i])
        .collect()
}

/// A simulated sequence no training run used (training data comes from `usip simulate` seeds).
fn held_out_frames() -> (Vec<PointCloud>, Vec<Rigid>) {
    let seq = SimSequence::plan(0xDEC0DE, 12);
    let sensor = SensorModel::hdl64e();
    let frames = [0usize, 3, 6, 9];
    let clouds = frames.iter().map(|&k| seq.scan(&sensor, k).cloud).collect();
    let poses = frames.iter().map(|&k| seq.trajectory.poses[k]).collect();
    (clouds, poses)
}

#[test]
fn keypoints_have_not_collapsed_onto_the_centroid_or_an_axis() {
    let detector = shipped();
    let (clouds, _) = held_out_frames();
    let m = detector.config().nodes;
    for cloud in &clouds {
        let (prepared, _) = detector.prepare(cloud, &DetectOptions::default()).unwrap();
        let kps = detector
            .detect(
                cloud,
                &DetectOptions {
                    keypoint_count: 64.min(m),
                    ..Default::default()
                },
            )
            .unwrap();
        let q: Vec<[f32; 3]> = kps.points.iter().map(|k| k.position).collect();
        let (sk, sn) = (principal_spread(&q), principal_spread(&prepared.means));
        // collapse onto the centroid shrinks every axis, onto a principal axis the second one
        assert!(
            sk[0] > 0.3 * sn[0] && sk[1] > 0.3 * sn[1],
            "keypoint spread {sk:?} vs node spread {sn:?}"
        );
        let (dk, dn) = (
            mean_distance_to_cloud(&q, cloud),
            mean_distance_to_cloud(&prepared.means, cloud),
        );
        assert!(
            dk < (2.0 * dn).max(1.0),
            "keypoints {dk:.2} m from the cloud, nodes {dn:.2} m"
        );
        let distinct = q
            .iter()
            .filter(|a| {
                q.iter()
                    .filter(|b| usip::geometry::dist2(a, b) < 0.01)
                    .count()
                    == 1
            })
            .count();
        assert!(
            distinct > q.len() / 2,
            "only {distinct} of {} keypoints are distinct",
            q.len()
        );
    }
}

#[test]
fn beats_random_keypoints_on_held_out_simulated_pairs() {
    let detector = shipped();
    let (clouds, poses) = held_out_frames();
    let (mut usip_sum, mut rand_sum, mut n) = (0.0, 0.0, 0.0);
    for i in 0..clouds.len() - 1 {
        let t = poses[i + 1].inverse().compose(&poses[i]);
        let o = |s| DetectOptions {
            keypoint_count: 64,
            seed: s,
            ..Default::default()
        };
        let a = detector.detect(&clouds[i], &o(i as u64)).unwrap();
        let b = detector.detect(&clouds[i + 1], &o(100 + i as u64)).unwrap();
        let qa: Vec<[f32; 3]> = a.points.iter().map(|k| k.position).collect();
        let qb: Vec<[f32; 3]> = b.points.iter().map(|k| k.position).collect();
        usip_sum += relative_repeatability(&qa, &qb, &t, 0.5);
        rand_sum += relative_repeatability(
            &random_raw(&clouds[i], 64, 1),
            &random_raw(&clouds[i + 1], 64, 2),
            &t,
            0.5,
        );
        n += 1.0;
    }
    let (u, r) = (usip_sum / n, rand_sum / n);
    println!("held-out simulated pairs, 64 keypoints: usip {u:.3}, random (raw points) {r:.3}");
    assert!(u > 2.0 * r && u > 0.15, "usip {u:.3} vs random {r:.3}");
}

#[test]
fn beats_random_keypoints_on_real_kitti_pairs() {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../shared/data/kitti-real");
    let pairs_file = root.join("relative_poses_icp.txt");
    if !pairs_file.is_file() {
        return usip::require::skip("kitti-real", &format!("{} is absent", pairs_file.display()));
    }
    let detector = shipped();
    let pairs = usip::kitti::read_pairs_file(&pairs_file, 7).unwrap();
    let (mut usip_sum, mut rand_sum) = (0.0, 0.0);
    for (i, p) in pairs.iter().enumerate() {
        let a = cloud::read(&p.first).unwrap();
        let b = cloud::read(&p.second).unwrap();
        let yaw = Rigid::from_yaw(p.yaw, [0.0; 3]);
        let b = PointCloud {
            points: yaw.apply_all(&b.points),
            intensity: b.intensity,
        };
        let t = yaw.compose(&p.first_to_second);
        let o = |s| DetectOptions {
            keypoint_count: 64,
            seed: s,
            ..Default::default()
        };
        let ka = detector.detect(&a, &o(2 * i as u64)).unwrap();
        let kb = detector.detect(&b, &o(2 * i as u64 + 1)).unwrap();
        let qa: Vec<[f32; 3]> = ka.points.iter().map(|k| k.position).collect();
        let qb: Vec<[f32; 3]> = kb.points.iter().map(|k| k.position).collect();
        usip_sum += relative_repeatability(&qa, &qb, &t, 0.5);
        rand_sum += relative_repeatability(
            &random_raw(&a, 64, i as u64),
            &random_raw(&b, 64, 99 + i as u64),
            &t,
            0.5,
        );
    }
    let n = pairs.len() as f64;
    let (u, r) = (usip_sum / n, rand_sum / n);
    println!("real KITTI pairs, 64 keypoints: usip {u:.3}, random (raw points) {r:.3}");
    assert!(u >= 2.0 * r, "usip {u:.3} is not twice random {r:.3}");
}
