//! Classical keypoint detectors used as baselines in the paper: random sampling, ISS,
//! Harris-3D and SIFT-3D, behind the same [`Detector`](crate::detect::Detector) trait as USIP.
//!
//! Every detector here works on the cloud the network sees: when the input has more than
//! [`ClassicalConfig::n_points`] points it is voxel-averaged on a 0.2 m grid and randomly
//! subsampled to 16,384 points (seeded by `DetectOptions::seed`); a cloud of that size or smaller
//! is taken as already prepared. Detectors then find their candidates and return exactly k of
//! them the way the reference evaluation did: a random subset when there are more, all of them
//! plus random cloud points when there are fewer.
//!
//! The `sigma` of a classical keypoint is `1 / (1 + response)`, a strictly decreasing map of the
//! detector's saliency (ISS: third eigenvalue; Harris: Harris response; SIFT: |DoG|), so smaller
//! is better as for USIP. Padding points and random samples carry [`PAD_SIGMA`] = 1, the value of
//! a zero response.

mod harris3d;
mod iss;
mod neighbours;
mod random;
mod sift3d;

pub use harris3d::{Harris3d, HarrisParams};
pub use iss::{Iss, IssParams, iss_keypoints};
pub use random::{RandomDetector, RandomSource};
pub use sift3d::{Sift3d, SiftParams};

use std::time::Instant;

use rand::Rng;
use rand::seq::index::sample;
use rand_pcg::Pcg64Mcg;
use serde::{Deserialize, Serialize};

use crate::cloud::PointCloud;
use crate::detect::{DetectError, DetectOptions, Detector, Keypoint, Keypoints, StageTimings};
use crate::geometry::greedy_nms;
use crate::preprocess::{random_subsample, voxel_downsample};

/// A classical detector as a name, its input reduction and a candidate search; the
/// [`Detector`] impl (reduction, search, selection to k) is shared by all of them.
pub trait CandidateFinder: Send + Sync {
    const NAME: &'static str;

    fn config(&self) -> &ClassicalConfig;

    /// Candidates on the reduced points; may record the stages it times (normals).
    fn find(&self, points: &[[f32; 3]], timings: &mut StageTimings) -> Vec<Keypoint>;
}

impl<T: CandidateFinder> Detector for T {
    fn name(&self) -> &str {
        T::NAME
    }

    fn max_keypoints(&self) -> usize {
        self.config().n_points
    }

    fn detect(
        &self,
        cloud: &PointCloud,
        options: &DetectOptions,
    ) -> Result<Keypoints, DetectError> {
        run_pipeline(
            self.config(),
            cloud,
            options,
            self.max_keypoints(),
            |points, timings| self.find(points, timings),
        )
    }
}

/// Sigma of a keypoint with zero response: random samples and padding.
pub const PAD_SIGMA: f32 = 1.0;

/// How the classical detectors reduce a raw scan before detecting (as the network's input).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ClassicalConfig {
    /// Voxel-grid cell size in metres applied before subsampling.
    pub voxel_size: f32,
    /// Points kept after the voxel grid; clouds with at most this many points are used as given.
    pub n_points: usize,
}

impl Default for ClassicalConfig {
    fn default() -> Self {
        Self {
            voxel_size: 0.2,
            n_points: 16_384,
        }
    }
}

impl ClassicalConfig {
    /// The detector input: voxel grid then a random subset of `n_points`, unless the cloud is
    /// already that small (then it is returned unchanged, so prepared clouds pass through).
    pub fn prepare(&self, cloud: &PointCloud, rng: &mut impl Rng) -> Vec<[f32; 3]> {
        if cloud.len() <= self.n_points {
            return cloud.points.clone();
        }
        let voxel = voxel_downsample(&PointCloud::new(cloud.points.clone()), self.voxel_size);
        if voxel.len() <= self.n_points {
            return voxel.points;
        }
        random_subsample(voxel.len(), self.n_points, rng)
            .into_iter()
            .map(|i| voxel.points[i])
            .collect()
    }
}

/// Maps a saliency (larger is better, >= 0) to a sigma (smaller is better) in (0, 1].
pub fn response_to_sigma(response: f64) -> f32 {
    (1.0 / (1.0 + response.max(0.0))) as f32
}

/// The RNG a detection draws from: seeded by the options so equal inputs give equal outputs.
pub(crate) fn detection_rng(options: &DetectOptions) -> Pcg64Mcg {
    use rand::SeedableRng;
    Pcg64Mcg::seed_from_u64(options.seed)
}

/// Checks the request and the cloud shared by every classical detector.
pub(crate) fn check_input(
    cloud: &PointCloud,
    options: &DetectOptions,
    max_keypoints: usize,
) -> Result<(), DetectError> {
    options.validate(max_keypoints)?;
    cloud.check_finite()?;
    cloud.check_size(1, usize::MAX)?;
    Ok(())
}

/// Turns a detector's candidates into exactly `keypoint_count` keypoints, as the reference:
/// sigma threshold and NMS when asked, then a random subset of the candidates when there are
/// more than k, or all of them plus random points of `cloud` (sigma [`PAD_SIGMA`]) when fewer.
/// Padding is skipped when a sigma threshold at or below [`PAD_SIGMA`] would reject it.
pub(crate) fn select_keypoints(
    mut candidates: Vec<Keypoint>,
    cloud: &[[f32; 3]],
    options: &DetectOptions,
    rng: &mut impl Rng,
) -> Vec<Keypoint> {
    let k = options.keypoint_count;
    if let Some(t) = options.sigma_threshold {
        candidates.retain(|c| c.sigma < t);
    }
    candidates.sort_by(|a, b| a.sigma.total_cmp(&b.sigma));
    let mut chosen = greedy_nms(&candidates, options.nms_radius);
    if chosen.len() > k {
        let idx = sample(rng, chosen.len(), k);
        chosen = idx.iter().map(|i| chosen[i]).collect();
    } else if chosen.len() < k && options.sigma_threshold.is_none_or(|t| PAD_SIGMA < t) {
        let missing = k - chosen.len();
        let pad = if cloud.len() >= missing {
            sample(rng, cloud.len(), missing).into_vec()
        } else {
            random_subsample(cloud.len(), missing, rng)
        };
        chosen.extend(pad.into_iter().map(|i| Keypoint {
            position: cloud[i],
            sigma: PAD_SIGMA,
        }));
    }
    chosen.sort_by(|a, b| a.sigma.total_cmp(&b.sigma));
    chosen
}

/// The shared detection pipeline: prepare, find candidates (timed as `network`), select k.
pub(crate) fn run_pipeline(
    config: &ClassicalConfig,
    cloud: &PointCloud,
    options: &DetectOptions,
    max_keypoints: usize,
    find: impl FnOnce(&[[f32; 3]], &mut StageTimings) -> Vec<Keypoint>,
) -> Result<Keypoints, DetectError> {
    check_input(cloud, options, max_keypoints)?;
    let mut timings = StageTimings::default();
    let mut rng = detection_rng(options);
    let t = Instant::now();
    let points = config.prepare(cloud, &mut rng);
    timings.preprocess = t.elapsed().as_secs_f64();
    let t = Instant::now();
    let candidates = find(&points, &mut timings);
    timings.network = t.elapsed().as_secs_f64() - timings.normals;
    let proposals = candidates.len();
    let t = Instant::now();
    let points = select_keypoints(candidates, &points, options, &mut rng);
    timings.select = t.elapsed().as_secs_f64();
    Ok(Keypoints {
        points,
        proposals,
        timings,
        ..Default::default()
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    fn kp(x: f32, sigma: f32) -> Keypoint {
        Keypoint {
            position: [x, 0.0, 0.0],
            sigma,
        }
    }

    #[test]
    fn sigma_is_strictly_decreasing_in_response() {
        let s: Vec<f32> = [0.0, 0.001, 0.1, 1.0, 10.0]
            .iter()
            .map(|&r| response_to_sigma(r))
            .collect();
        assert_eq!(s[0], PAD_SIGMA);
        assert!(s.windows(2).all(|w| w[1] < w[0]), "{s:?}");
        assert_eq!(response_to_sigma(-3.0), PAD_SIGMA);
    }

    #[test]
    fn subsamples_or_pads_to_exactly_k() {
        let cloud: Vec<[f32; 3]> = (0..50).map(|i| [100.0 + i as f32, 0.0, 0.0]).collect();
        let cands: Vec<Keypoint> = (0..10)
            .map(|i| kp(i as f32, 0.5 - i as f32 * 0.01))
            .collect();
        let mut rng = Pcg64Mcg::seed_from_u64(1);
        let opts = |k| DetectOptions {
            keypoint_count: k,
            ..Default::default()
        };
        let few = select_keypoints(cands.clone(), &cloud, &opts(4), &mut rng);
        assert_eq!(few.len(), 4);
        assert!(few.iter().all(|k| cands.contains(k)));
        assert!(few.windows(2).all(|w| w[0].sigma <= w[1].sigma));
        let many = select_keypoints(cands.clone(), &cloud, &opts(30), &mut rng);
        assert_eq!(many.len(), 30);
        assert_eq!(many.iter().filter(|k| k.sigma == PAD_SIGMA).count(), 20);
        // candidates first (smaller sigma), padding drawn from the cloud without repeats
        assert!(many[..10].iter().all(|k| cands.contains(k)));
        let mut pads: Vec<i32> = many[10..].iter().map(|k| k.position[0] as i32).collect();
        pads.sort();
        pads.dedup();
        assert_eq!(pads.len(), 20);
        assert!(pads.iter().all(|&x| x >= 100));
    }

    #[test]
    fn threshold_blocks_padding_and_prepared_clouds_pass_through() {
        let cloud: Vec<[f32; 3]> = (0..5).map(|i| [i as f32, 0.0, 0.0]).collect();
        let opts = DetectOptions {
            keypoint_count: 3,
            sigma_threshold: Some(0.6),
            ..Default::default()
        };
        let out = select_keypoints(
            vec![kp(0.0, 0.5), kp(1.0, 0.7)],
            &cloud,
            &opts,
            &mut Pcg64Mcg::seed_from_u64(0),
        );
        assert_eq!(out, vec![kp(0.0, 0.5)]);
        let config = ClassicalConfig {
            voxel_size: 0.2,
            n_points: 5,
        };
        let small = PointCloud::new(cloud.clone());
        assert_eq!(
            config.prepare(&small, &mut Pcg64Mcg::seed_from_u64(0)),
            cloud
        );
        let big = PointCloud::new((0..40).map(|i| [i as f32 * 0.01, 0.0, 0.0]).collect());
        // 0.4 m of points on a 0.2 m grid: two cells, fewer than n_points, so no subsampling
        assert_eq!(
            config.prepare(&big, &mut Pcg64Mcg::seed_from_u64(0)).len(),
            2
        );
    }
}
