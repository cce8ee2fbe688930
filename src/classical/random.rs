use std::time::Instant;

use rand::seq::index::sample;

use super::{ClassicalConfig, PAD_SIGMA, check_input, detection_rng};
use crate::cloud::PointCloud;
use crate::detect::{DetectError, DetectOptions, Detector, Keypoint, Keypoints, StageTimings};
use crate::preprocess::random_subsample;

/// Which points random sampling draws from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum RandomSource {
    /// The prepared cloud (voxel grid + 16,384 points), as the paper's baseline (`random`).
    #[default]
    Prepared,
    /// The raw input points, without voxel grid or subsampling (`random-raw`).
    Raw,
}

/// Keypoints drawn uniformly at random without replacement; every sigma is [`PAD_SIGMA`].
#[derive(Debug, Clone, Default)]
pub struct RandomDetector {
    pub config: ClassicalConfig,
    pub source: RandomSource,
}

impl RandomDetector {
    pub fn new(config: ClassicalConfig, source: RandomSource) -> Self {
        Self { config, source }
    }
}

impl Detector for RandomDetector {
    fn name(&self) -> &str {
        match self.source {
            RandomSource::Prepared => "random",
            RandomSource::Raw => "random-raw",
        }
    }

    fn max_keypoints(&self) -> usize {
        self.config.n_points
    }

    fn detect(
        &self,
        cloud: &PointCloud,
        options: &DetectOptions,
    ) -> Result<Keypoints, DetectError> {
        check_input(cloud, options, self.max_keypoints())?;
        let mut timings = StageTimings::default();
        let mut rng = detection_rng(options);
        let t = Instant::now();
        let prepared;
        let points: &[[f32; 3]] = match self.source {
            RandomSource::Prepared => {
                prepared = self.config.prepare(cloud, &mut rng);
                &prepared
            }
            RandomSource::Raw => &cloud.points,
        };
        timings.preprocess = t.elapsed().as_secs_f64();
        let t = Instant::now();
        let k = options.keypoint_count;
        // Without replacement when possible; a cloud smaller than k repeats points.
        let idx = if points.len() >= k {
            sample(&mut rng, points.len(), k).into_vec()
        } else {
            random_subsample(points.len(), k, &mut rng)
        };
        let keypoints = if options.sigma_threshold.is_none_or(|t| PAD_SIGMA < t) {
            idx.into_iter()
                .map(|i| Keypoint {
                    position: points[i],
                    sigma: PAD_SIGMA,
                })
                .collect()
        } else {
            Vec::new()
        };
        let keypoints = crate::geometry::greedy_nms(&keypoints, options.nms_radius);
        timings.select = t.elapsed().as_secs_f64();
        Ok(Keypoints {
            points: keypoints,
            proposals: points.len(),
            timings,
            ..Default::default()
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn raw_draws_from_input_and_prepared_from_voxels() {
        // 2,000 points in one 0.2 m cell plus 100 far points: the voxel grid leaves 101 points
        let mut pts: Vec<[f32; 3]> = (0..2000)
            .map(|i| [0.01 + (i % 10) as f32 * 0.001, 0.05, 0.05])
            .collect();
        pts.extend((0..100).map(|i| [10.0 + i as f32, 0.0, 0.0]));
        let cloud = PointCloud::new(pts.clone());
        let config = ClassicalConfig {
            voxel_size: 0.2,
            n_points: 1000,
        };
        let opts = DetectOptions {
            keypoint_count: 50,
            seed: 3,
            ..Default::default()
        };
        let raw = RandomDetector::new(config, RandomSource::Raw)
            .detect(&cloud, &opts)
            .unwrap();
        assert_eq!(raw.points.len(), 50);
        assert_eq!(raw.proposals, 2100);
        assert!(raw.points.iter().all(|k| pts.contains(&k.position)));
        let prep = RandomDetector::new(config, RandomSource::Prepared)
            .detect(&cloud, &opts)
            .unwrap();
        assert_eq!(prep.proposals, 101);
        // at most one keypoint can come from the dense cell once it is one voxel
        assert!(prep.points.iter().filter(|k| k.position[0] < 1.0).count() <= 1);
        let again = RandomDetector::new(config, RandomSource::Prepared)
            .detect(&cloud, &opts)
            .unwrap();
        assert_eq!(prep.points, again.points);
    }
}
