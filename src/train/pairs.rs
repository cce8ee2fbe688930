use kiddo::{ImmutableKdTree, SquaredEuclidean};
use rand::Rng;
use rand_distr::{Distribution, Normal};

use crate::cloud::PointCloud;
use crate::geometry::Rigid;
use crate::model::{FpnConfig, PreparedCloud};
use crate::pipeline::{SampledCloud, build_graph, sample_cloud};

use super::thinning::Thinning;

/// How training pairs are rotated.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize, clap::ValueEnum,
)]
pub enum Rotation {
    /// Yaw about the up axis only (lidar on a vehicle).
    Yaw,
    /// Uniform rotations in SO(3).
    Full,
}

/// Augmentation of the reference code (see usip-reference.md, Training).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Augment {
    pub rotation: Rotation,
    pub scale: (f32, f32),
    pub shift: f32,
    pub point_sigma: f32,
    pub point_clip: f32,
    pub normal_sigma: f32,
    pub normal_clip: f32,
    pub node_sigma: f32,
    pub node_clip: f32,
    /// Density and beam dropout of each view (off by default; older manifests lack it).
    #[serde(default)]
    pub thinning: Thinning,
}

impl Default for Augment {
    fn default() -> Self {
        Self {
            rotation: Rotation::Yaw,
            scale: (0.9, 1.1),
            shift: 0.5,
            point_sigma: 0.04,
            point_clip: 0.12,
            normal_sigma: 0.01,
            normal_clip: 0.05,
            node_sigma: 0.04,
            node_clip: 0.12,
            thinning: Thinning::default(),
        }
    }
}

/// One training pair: the same scan twice, prepared independently.
pub struct TrainPair {
    pub first: PreparedCloud,
    pub second: PreparedCloud,
    /// Maps the first cloud's frame into the second's: p2 = T p1.
    pub first_to_second: Rigid,
    /// Trees over each cloud's N input points, for the point-to-point loss.
    pub first_tree: ImmutableKdTree<f32, 3>,
    pub second_tree: ImmutableKdTree<f32, 3>,
}

impl TrainPair {
    /// For each keypoint, the nearest of the cloud's input points.
    pub fn nearest_inputs(
        cloud: &PreparedCloud,
        tree: &ImmutableKdTree<f32, 3>,
        keypoints: &[[f32; 3]],
    ) -> Vec<[f32; 3]> {
        keypoints
            .iter()
            .map(|q| {
                cloud.points[tree
                    .query(q)
                    .nearest_one::<SquaredEuclidean<f32>>()
                    .execute()
                    .item as usize]
            })
            .collect()
    }
}

/// Builds a pair from one scan: two independent thinnings and subsamplings (own normals, own FPS); a shared
/// rotation and scale; a further rotation and shift of the second; jitter on points, normals,
/// curvature and nodes.
pub fn make_pair(
    scan: &PointCloud,
    config: &FpnConfig,
    aug: &Augment,
    rng: &mut impl Rng,
) -> TrainPair {
    let view = aug.thinning.apply(scan, rng);
    let (mut a, _) = sample_cloud(
        &view,
        config.voxel,
        config.points,
        config.normal_neighbors,
        rng,
    );
    let view = aug.thinning.apply(scan, rng);
    let (mut b, _) = sample_cloud(
        &view,
        config.voxel,
        config.points,
        config.normal_neighbors,
        rng,
    );
    let shared = rotation(aug.rotation, rng);
    let scale = rng.random_range(aug.scale.0..aug.scale.1);
    let mut second = rotation(aug.rotation, rng);
    second.translation =
        nalgebra::Vector3::from_fn(|_, _| rng.random_range(-aug.shift..aug.shift) as f64);
    transform(&mut a, &shared, scale);
    transform(&mut b, &shared, scale);
    transform(&mut b, &second, 1.0);
    jitter(&mut a, aug, rng);
    jitter(&mut b, aug, rng);
    let node_noise = clipped(aug.node_sigma, aug.node_clip);
    let graph = |c: &SampledCloud, rng: &mut _| {
        let mut noise_rng = rand_pcg::Pcg64Mcg::new(rng_u128(rng));
        build_graph(c, config, rng, |p| {
            for v in p.iter_mut() {
                *v += node_noise(&mut noise_rng);
            }
        })
        .0
    };
    let first = graph(&a, rng);
    let second_cloud = graph(&b, rng);
    let tree =
        |c: &PreparedCloud| ImmutableKdTree::new_from_slice(&c.points).expect("non-empty cloud");
    TrainPair {
        first_tree: tree(&first),
        second_tree: tree(&second_cloud),
        first,
        second: second_cloud,
        first_to_second: second,
    }
}

fn rng_u128(rng: &mut impl Rng) -> u128 {
    ((rng.random::<u64>() as u128) << 64) | rng.random::<u64>() as u128
}

fn rotation(kind: Rotation, rng: &mut impl Rng) -> Rigid {
    match kind {
        Rotation::Yaw => Rigid::from_yaw(rng.random_range(0.0..std::f64::consts::TAU), [0.0; 3]),
        Rotation::Full => Rigid::random_rotation(rng),
    }
}

fn transform(c: &mut SampledCloud, t: &Rigid, scale: f32) {
    for p in c.points.iter_mut() {
        let q = t.apply(&[p[0] * scale, p[1] * scale, p[2] * scale]);
        *p = q;
    }
    // a uniform scale about the origin commutes with the rotation, so the translation is scaled
    // separately only when both are present; here translation is zero whenever scale != 1
    for n in c.normals.iter_mut() {
        *n = t.rotate(n);
    }
}

/// Gaussian noise clipped to +-clip, as the reference's jitter.
fn clipped(sigma: f32, clip: f32) -> impl Fn(&mut rand_pcg::Pcg64Mcg) -> f32 {
    let normal = Normal::new(0.0f32, sigma.max(1e-12)).expect("valid sigma");
    move |rng| {
        if sigma == 0.0 {
            0.0
        } else {
            normal.sample(rng).clamp(-clip, clip)
        }
    }
}

fn jitter(c: &mut SampledCloud, aug: &Augment, rng: &mut impl Rng) {
    let mut r = rand_pcg::Pcg64Mcg::new(rng_u128(rng));
    let point = clipped(aug.point_sigma, aug.point_clip);
    let normal = clipped(aug.normal_sigma, aug.normal_clip);
    for p in c.points.iter_mut() {
        p.iter_mut().for_each(|v| *v += point(&mut r));
    }
    for n in c.normals.iter_mut() {
        n.iter_mut().for_each(|v| *v += normal(&mut r));
    }
    for k in c.curvature.iter_mut() {
        *k += normal(&mut r);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_pcg::Pcg64Mcg;

    /// Without jitter, the second cloud's points are exactly T applied to the scan points
    /// the first cloud would hold under the same shared transform.
    #[test]
    fn known_transform_maps_first_frame_to_second() {
        let mut rng = Pcg64Mcg::seed_from_u64(4);
        let pts: Vec<[f32; 3]> = (0..3000)
            .map(|_| {
                [
                    rng.random_range(-10.0..10.0),
                    rng.random_range(-10.0..10.0),
                    rng.random_range(-2.0..2.0),
                ]
            })
            .collect();
        let scan = PointCloud::new(pts);
        let config = FpnConfig::tiny();
        let aug = Augment {
            point_sigma: 0.0,
            normal_sigma: 0.0,
            node_sigma: 0.0,
            scale: (1.0, 1.0 + 1e-6),
            ..Default::default()
        };
        let pair = make_pair(&scan, &config, &aug, &mut rng);
        // every point of the second cloud, mapped back, is a point of the first cloud's frame:
        // the first cloud holds other samples of the same scan, so check against the scan
        // transformed into the first frame via the nearest first-cloud point being the same
        // scan point: distance 0 where the two subsamplings share it.
        let inv = pair.first_to_second.inverse();
        let tree = &pair.first_tree;
        let mut exact = 0;
        for p in &pair.second.points {
            let q = inv.apply(p);
            let d = tree
                .query(&q)
                .nearest_one::<SquaredEuclidean<f32>>()
                .execute()
                .distance;
            if d < 1e-8 {
                exact += 1;
            }
        }
        // both clouds hold all 3000 scan points when N = 1024 < 3000? they hold 1024 of them:
        // the expected overlap of two independent 1024-subsets of 3000 is about 350
        assert!(
            exact > 250,
            "only {exact} points mapped onto the first cloud"
        );
        assert_eq!(pair.first.points.len(), config.points);
        assert_eq!(pair.first.means.len(), config.nodes);
    }
}
