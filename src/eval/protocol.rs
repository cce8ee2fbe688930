use std::path::{Path, PathBuf};
use std::time::Instant;

use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64Mcg;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::EvalError;
use super::perturb::{add_gaussian_noise, downsample_by};
use super::repeatability::pair_repeatability;
use super::report::{Curve, CurvePoint, EvalReport, Timing};
use super::seeds::derive_seed;
use super::timing::median;
use crate::classical::ClassicalConfig;
use crate::cloud::PointCloud;
use crate::detect::{DetectOptions, Detector};
use crate::geometry::Rigid;
use crate::kitti::ScanPair;

/// What one evaluation run measures.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EvalConfig {
    /// Keypoint counts of the repeatability-vs-k sweep (paper Fig. 4).
    pub keypoints: Vec<usize>,
    /// Repeatability threshold in metres (0.5 for KITTI).
    pub epsilon: f32,
    /// Noise standard deviations in metres (paper Fig. 5).
    pub noise: Vec<f32>,
    /// Downsampling factors alpha: N / alpha points are kept (paper Fig. 6).
    pub downsample: Vec<usize>,
    /// Keypoint count of the noise and downsampling sweeps and of the timing (128).
    pub sweep_keypoints: usize,
    /// Seeds the yaw of every pair, subsampling, noise and the detectors.
    pub seed: u64,
    /// How clouds are reduced to the network's input for the noise and downsampling sweeps.
    pub classical: ClassicalConfig,
    /// At most this many distinct clouds are timed.
    pub timing_clouds: usize,
    /// Edges (m) of the pair-distance bins of [`evaluate_seeds`](super::evaluate_seeds): bin i
    /// holds the pairs with `edges[i] <= distance < edges[i + 1]`.
    pub distance_bins: Vec<f64>,
}

impl Default for EvalConfig {
    fn default() -> Self {
        Self {
            keypoints: vec![4, 8, 16, 32, 64, 128, 256, 512],
            epsilon: 0.5,
            noise: vec![0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6],
            downsample: vec![1, 2, 4, 8, 16],
            sweep_keypoints: 128,
            seed: 0,
            classical: ClassicalConfig::default(),
            timing_clouds: 10,
            distance_bins: super::distance::DEFAULT_EDGES.to_vec(),
        }
    }
}

impl EvalConfig {
    fn validate(&self, pairs: usize, detectors: &[Box<dyn Detector>]) -> Result<(), EvalError> {
        let bad = |m: String| Err(EvalError::Config(m));
        if pairs == 0 {
            return bad("no pairs to evaluate".into());
        }
        if detectors.is_empty() {
            return bad("no detectors".into());
        }
        if !(self.epsilon.is_finite() && self.epsilon > 0.0) {
            return bad(format!(
                "epsilon must be a positive number, got {}",
                self.epsilon
            ));
        }
        if let Some(s) = self.noise.iter().find(|s| !(s.is_finite() && **s >= 0.0)) {
            return bad(format!("noise levels must be finite and >= 0, got {s}"));
        }
        if self.downsample.contains(&0) {
            return bad("downsampling factors must be >= 1".into());
        }
        super::distance::DistanceBins::new(&self.distance_bins)?;
        for d in detectors {
            for &k in self.keypoints.iter().chain([&self.sweep_keypoints]) {
                let options = DetectOptions {
                    keypoint_count: k,
                    ..Default::default()
                };
                options
                    .validate(d.max_keypoints())
                    .map_err(|e| EvalError::Config(format!("{}: {e}", d.name())))?;
            }
        }
        Ok(())
    }
}

/// One pair's repeatability for one detector and setting.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub(super) struct Sample {
    pub reference: f64,
    pub symmetric: f64,
    pub proposals: f64,
}

/// Per detector, the samples of each sweep, in the order of the config's values.
#[derive(Debug, Clone, Default)]
struct PairOutcome {
    by_keypoints: Vec<Vec<Sample>>,
    by_noise: Vec<Vec<Sample>>,
    by_downsample: Vec<Vec<Sample>>,
}

/// The yaw the evaluation applies to the second scan of pair `index`, U(0, 2 pi), seeded.
pub fn pair_yaw(seed: u64, index: usize) -> f64 {
    Pcg64Mcg::seed_from_u64(derive_seed(seed, &[0, index as u64]))
        .random_range(0.0..std::f64::consts::TAU)
}

fn read_cloud(path: &Path) -> Result<PointCloud, EvalError> {
    crate::cloud::read(path).map_err(|source| EvalError::Cloud {
        path: path.display().to_string(),
        source,
    })
}

fn detect_positions(
    detector: &dyn Detector,
    cloud: &PointCloud,
    options: &DetectOptions,
    name: &Path,
) -> Result<(Vec<[f32; 3]>, usize), EvalError> {
    let kps = detector
        .detect(cloud, options)
        .map_err(|source| EvalError::Detect {
            detector: detector.name().into(),
            cloud: name.display().to_string(),
            source,
        })?;
    Ok((
        kps.points.iter().map(|k| k.position).collect(),
        kps.proposals,
    ))
}

/// Runs every sweep on every pair (pairs in parallel on the rayon pool), then times each
/// detector on up to `timing_clouds` distinct clouds. `progress` is called once per finished
/// (pair, detector) and once per timed detector.
///
/// The keypoint sweep gives each detector the raw scans (the second one turned by the pair's
/// yaw), so each detector reduces them itself (`random-raw` samples the raw points). The noise
/// and downsampling sweeps reduce both scans once with `config.classical`, as the paper
/// perturbs the network's 16,384-point input, then add noise or drop points; detectors take
/// such clouds as given. Seeds depend on the pair, setting and cloud but not on the detector,
/// so all detectors see the same points.
pub fn evaluate(
    pairs: &[ScanPair],
    detectors: &[Box<dyn Detector>],
    config: &EvalConfig,
    progress: &(dyn Fn() + Sync),
) -> Result<EvalReport, EvalError> {
    evaluate_detailed(pairs, detectors, config, true, progress).map(|(report, _)| report)
}

/// The keypoint sweep's samples of one run, indexed `[pair][detector][keypoint count]`.
pub(super) type PairSamples = Vec<Vec<Vec<Sample>>>;

/// As [`evaluate`], also returning every pair's keypoint-sweep samples; the timing is run only
/// when `timing` is true (otherwise the report's timing is empty).
pub(super) fn evaluate_detailed(
    pairs: &[ScanPair],
    detectors: &[Box<dyn Detector>],
    config: &EvalConfig,
    timing: bool,
    progress: &(dyn Fn() + Sync),
) -> Result<(EvalReport, PairSamples), EvalError> {
    config.validate(pairs.len(), detectors)?;
    let outcomes: Vec<PairOutcome> = pairs
        .par_iter()
        .enumerate()
        .map(|(i, pair)| evaluate_pair(i, pair, detectors, config, progress))
        .collect::<Result<_, _>>()?;
    let curves = |pick: &dyn Fn(&PairOutcome) -> &Vec<Vec<Sample>>, xs: &[f64]| -> Vec<Curve> {
        detectors
            .iter()
            .enumerate()
            .map(|(d, det)| Curve {
                detector: det.name().to_string(),
                points: xs
                    .iter()
                    .enumerate()
                    .map(|(s, &x)| {
                        let samples: Vec<Sample> = outcomes.iter().map(|o| pick(o)[d][s]).collect();
                        let mean = |f: &dyn Fn(&Sample) -> f64| {
                            samples.iter().map(f).sum::<f64>() / samples.len() as f64
                        };
                        CurvePoint {
                            x,
                            repeatability: mean(&|s| s.reference),
                            symmetric: mean(&|s| s.symmetric),
                            proposals: mean(&|s| s.proposals),
                        }
                    })
                    .collect(),
            })
            .collect()
    };
    let ks: Vec<f64> = config.keypoints.iter().map(|&k| k as f64).collect();
    let noise: Vec<f64> = config.noise.iter().map(|&s| s as f64).collect();
    let down: Vec<f64> = config.downsample.iter().map(|&a| a as f64).collect();
    let by_keypoints = curves(&|o| &o.by_keypoints, &ks);
    let by_noise = curves(&|o| &o.by_noise, &noise);
    let by_downsample = curves(&|o| &o.by_downsample, &down);
    let timing = if timing {
        time_detectors(pairs, detectors, config, progress)?
    } else {
        Vec::new()
    };
    let report = EvalReport {
        pairs: pairs.len(),
        epsilon: config.epsilon,
        seed: config.seed,
        sweep_keypoints: config.sweep_keypoints,
        n_points: config.classical.n_points,
        by_keypoints,
        by_noise,
        by_downsample,
        timing,
    };
    let samples = outcomes.into_iter().map(|o| o.by_keypoints).collect();
    Ok((report, samples))
}

fn evaluate_pair(
    index: usize,
    pair: &ScanPair,
    detectors: &[Box<dyn Detector>],
    config: &EvalConfig,
    progress: &(dyn Fn() + Sync),
) -> Result<PairOutcome, EvalError> {
    let i = index as u64;
    let seed = |path: &[u64]| derive_seed(config.seed, path);
    let rng = |path: &[u64]| Pcg64Mcg::seed_from_u64(seed(path));
    let first = read_cloud(&pair.first)?;
    let second_raw = read_cloud(&pair.second)?;
    let yaw = Rigid::from_yaw(pair_yaw(config.seed, index), [0.0, 0.0, 0.0]);
    let second = PointCloud {
        points: yaw.apply_all(&second_raw.points),
        intensity: second_raw.intensity,
    };
    let first_to_second = yaw.compose(&pair.first_to_second);
    let prepared = [
        config.classical.prepare(&first, &mut rng(&[1, i, 1])),
        config.classical.prepare(&second, &mut rng(&[1, i, 2])),
    ];
    let noisy: Vec<[PointCloud; 2]> = config
        .noise
        .iter()
        .enumerate()
        .map(|(s, &sigma)| {
            [0, 1].map(|c| {
                PointCloud::new(add_gaussian_noise(
                    &prepared[c],
                    sigma,
                    &mut rng(&[3, i, s as u64, c as u64]),
                ))
            })
        })
        .collect();
    let thinned: Vec<[PointCloud; 2]> = config
        .downsample
        .iter()
        .enumerate()
        .map(|(s, &alpha)| {
            [0, 1].map(|c| {
                PointCloud::new(downsample_by(
                    &prepared[c],
                    alpha,
                    &mut rng(&[4, i, s as u64, c as u64]),
                ))
            })
        })
        .collect();
    let names = [pair.first.as_path(), pair.second.as_path()];
    let mut outcome = PairOutcome::default();
    for det in detectors {
        let det = det.as_ref();
        let run = |clouds: [&PointCloud; 2], k: usize, tag: &[u64]| -> Result<Sample, EvalError> {
            let mut found = Vec::with_capacity(2);
            for c in 0..2 {
                let mut path = tag.to_vec();
                path.extend([i, c as u64]);
                let options = DetectOptions {
                    keypoint_count: k,
                    seed: seed(&path),
                    ..Default::default()
                };
                found.push(detect_positions(det, clouds[c], &options, names[c])?);
            }
            let r = pair_repeatability(&found[0].0, &found[1].0, &first_to_second, config.epsilon);
            Ok(Sample {
                reference: r.reference,
                symmetric: r.symmetric,
                proposals: 0.5 * (found[0].1 + found[1].1) as f64,
            })
        };
        let by_k = config
            .keypoints
            .iter()
            .map(|&k| run([&first, &second], k, &[2]))
            .collect::<Result<Vec<_>, _>>()?;
        let k = config.sweep_keypoints;
        let by_noise = noisy
            .iter()
            .enumerate()
            .map(|(s, c)| run([&c[0], &c[1]], k, &[5, s as u64]))
            .collect::<Result<Vec<_>, _>>()?;
        let by_down = thinned
            .iter()
            .enumerate()
            .map(|(s, c)| run([&c[0], &c[1]], k, &[6, s as u64]))
            .collect::<Result<Vec<_>, _>>()?;
        outcome.by_keypoints.push(by_k);
        outcome.by_noise.push(by_noise);
        outcome.by_downsample.push(by_down);
        progress();
    }
    Ok(outcome)
}

/// Median wall time of one `detect` of `sweep_keypoints` keypoints on a raw scan, serially
/// over clouds: once on the whole rayon pool and once on a single thread (as the paper's
/// single-threaded timings).
fn time_detectors(
    pairs: &[ScanPair],
    detectors: &[Box<dyn Detector>],
    config: &EvalConfig,
    progress: &(dyn Fn() + Sync),
) -> Result<Vec<Timing>, EvalError> {
    let mut paths: Vec<PathBuf> = Vec::new();
    for p in pairs.iter().flat_map(|p| [&p.first, &p.second]) {
        if paths.len() < config.timing_clouds && !paths.contains(p) {
            paths.push(p.clone());
        }
    }
    let clouds: Vec<PointCloud> = paths
        .iter()
        .map(|p| read_cloud(p))
        .collect::<Result<_, _>>()?;
    let single = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .map_err(|e| EvalError::Config(format!("cannot start a timing thread: {e}")))?;
    let mut out = Vec::new();
    for det in detectors {
        let time_all = || -> Result<Vec<f64>, EvalError> {
            clouds
                .iter()
                .zip(&paths)
                .enumerate()
                .map(|(c, (cloud, path))| {
                    let options = DetectOptions {
                        keypoint_count: config.sweep_keypoints,
                        seed: derive_seed(config.seed, &[7, c as u64]),
                        ..Default::default()
                    };
                    let t = Instant::now();
                    detect_positions(det.as_ref(), cloud, &options, path)?;
                    Ok(t.elapsed().as_secs_f64())
                })
                .collect()
        };
        let pooled = time_all()?;
        let one = single.install(time_all)?;
        out.push(Timing {
            detector: det.name().to_string(),
            clouds: clouds.len(),
            median_seconds: median(&pooled),
            median_seconds_one_thread: median(&one),
        });
        progress();
    }
    Ok(out)
}
