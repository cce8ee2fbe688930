//! Registration evaluation, the paper's second protocol (Tables 2-3, after 3DFeat-Net):
//! keypoints a scan, descriptors at them, one-way nearest-neighbour matching and RANSAC (1 m,
//! at most 10,000 trials, p = 0.99); a pair succeeds when the pose is within 2 m and 5 degrees
//! of the truth. The second scan of every pair is turned by a seeded yaw over the full circle.

use std::path::PathBuf;
use std::time::Instant;

use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64Mcg;
use serde::{Deserialize, Serialize};

use super::EvalError;
use crate::cloud::PointCloud;
use crate::detect::{DetectOptions, Detector};
use crate::geometry::Rigid;
use crate::kitti::ScanPair;
use crate::preprocess::voxel_downsample;
use crate::register::{
    DescriptorKind, PairSettings, Side, SupportCloud, describe::describe, register_pair,
};

/// Success thresholds of the protocol.
pub const MAX_RTE: f64 = 2.0;
pub const MAX_RRE_DEGREES: f64 = 5.0;
/// A match is an inlier of the truth when its keypoints lie this close under the true pose.
pub const INLIER_DISTANCE: f64 = 1.0;

/// What one run measures.
#[derive(Debug, Clone)]
pub struct RegistrationEvalConfig {
    pub descriptors: Vec<DescriptorKind>,
    pub keypoints: Vec<usize>,
    /// Support radius a descriptor; None takes its default.
    pub radius: Option<f32>,
    /// The paper's protocol (no refinement) and, where set, the service's defaults beside it.
    pub settings: Vec<(String, PairSettings)>,
    /// RANSAC caps of the failure-rate curve (run on the first setting).
    pub caps: Vec<usize>,
    pub seed: u64,
    pub voxel: f32,
    pub bootstrap: usize,
}

/// One pair under one pipeline.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PairOutcome {
    pub rte: f64,
    pub rre: f64,
    pub success: bool,
    pub converged: bool,
    /// Matches whose keypoints lie within 1 m under the true pose, of all matches.
    pub inlier_ratio: f64,
    pub iterations: usize,
    /// What the convergence rule reads: RANSAC inliers, their share, ICP fitness (0 without).
    pub inliers: usize,
    pub ransac_inlier_ratio: f64,
    pub fitness: f64,
    /// Description, matching, RANSAC and refinement of both scans (detection apart).
    pub seconds: f64,
}

/// A pipeline's figures over all pairs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Cell {
    pub detector: String,
    pub descriptor: String,
    pub keypoints: usize,
    pub setting: String,
    pub pairs: usize,
    pub failure_rate: f64,
    /// 95% bootstrap interval of the failure rate.
    pub failure_ci: [f64; 2],
    pub inlier_ratio: f64,
    pub inlier_ratio_ci: [f64; 2],
    /// Over successful pairs.
    pub rte_mean: f64,
    pub rte_std: f64,
    pub rre_mean: f64,
    pub rre_std: f64,
    pub iterations_mean: f64,
    /// Converged though wrong (a confident wrong pose), of all pairs.
    pub false_accept_rate: f64,
    pub converged_rate: f64,
    pub seconds_median: f64,
    /// Detection of one scan, median seconds.
    pub detect_seconds_median: f64,
    /// Every pair's outcome, in pair order (for choosing the convergence rule).
    pub outcomes: Vec<PairOutcome>,
}

/// Failure rate against the RANSAC cap for one pipeline.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CapCurve {
    pub detector: String,
    pub descriptor: String,
    pub keypoints: usize,
    pub points: Vec<(usize, f64)>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RegistrationReport {
    pub pairs: usize,
    pub seed: u64,
    pub cells: Vec<Cell>,
    pub caps: Vec<CapCurve>,
}

/// The true pose of the first scan in the frame of the yawed second scan.
pub fn truth(pair: &ScanPair) -> Rigid {
    Rigid::from_yaw(pair.yaw, [0.0; 3]).compose(&pair.first_to_second)
}

/// Rotation (degrees) and translation (m) between two poses.
pub fn pose_error(estimate: &Rigid, truth: &Rigid) -> (f64, f64) {
    estimate.inverse().compose(truth).magnitude()
}

fn rigid_of(t: &[[f64; 4]; 4]) -> Rigid {
    let m = [
        t[0][0], t[0][1], t[0][2], t[0][3], t[1][0], t[1][1], t[1][2], t[1][3], t[2][0], t[2][1],
        t[2][2], t[2][3],
    ];
    Rigid::from_3x4(&m)
}

/// Share of the matches of `r` whose keypoints the true pose brings within 1 m.
fn true_inlier_ratio(
    all_matches: &[(usize, usize)],
    source: &[[f32; 3]],
    target: &[[f32; 3]],
    truth: &Rigid,
) -> f64 {
    if all_matches.is_empty() {
        return 0.0;
    }
    let near = all_matches
        .iter()
        .filter(|&&(s, t)| {
            let p = truth.apply(&source[s]);
            let q = target[t];
            let d2: f32 = (0..3).map(|a| (p[a] - q[a]).powi(2)).sum();
            (d2 as f64).sqrt() < INLIER_DISTANCE
        })
        .count();
    near as f64 / all_matches.len() as f64
}

/// One scan, ready: keypoints (most salient first), its voxel cloud and the detection time.
struct Scan {
    keypoints: Vec<[f32; 3]>,
    support: SupportCloud,
    detect_seconds: f64,
}

fn prepare(
    detector: &dyn Detector,
    cloud: &PointCloud,
    k: usize,
    seed: u64,
    voxel: f32,
) -> Result<Scan, EvalError> {
    // The paper's protocol: no NMS, no sigma threshold, the k most stable.
    let options = DetectOptions {
        keypoint_count: k.min(detector.max_keypoints()),
        seed,
        ..Default::default()
    };
    let t = Instant::now();
    let found = detector
        .detect(cloud, &options)
        .map_err(|source| EvalError::Detect {
            detector: detector.name().into(),
            cloud: "a pair's scan".into(),
            source,
        })?;
    let detect_seconds = t.elapsed().as_secs_f64();
    Ok(Scan {
        keypoints: found.points.iter().map(|k| k.position).collect(),
        support: SupportCloud::new(voxel_downsample(cloud, voxel).points, [0.0; 3]),
        detect_seconds,
    })
}

fn bootstrap(values: &[f64], rounds: usize, seed: u64) -> [f64; 2] {
    if values.is_empty() || rounds == 0 {
        return [f64::NAN; 2];
    }
    let mut rng = Pcg64Mcg::seed_from_u64(seed);
    let mut means: Vec<f64> = (0..rounds)
        .map(|_| {
            (0..values.len())
                .map(|_| values[rng.random_range(0..values.len())])
                .sum::<f64>()
                / values.len() as f64
        })
        .collect();
    means.sort_by(f64::total_cmp);
    let at = |q: f64| means[((rounds - 1) as f64 * q).round() as usize];
    [at(0.025), at(0.975)]
}

fn mean_std(v: &[f64]) -> (f64, f64) {
    if v.is_empty() {
        return (f64::NAN, f64::NAN);
    }
    let m = v.iter().sum::<f64>() / v.len() as f64;
    let var = v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (v.len().max(2) - 1) as f64;
    (m, var.sqrt())
}

fn median(mut v: Vec<f64>) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// Summarises one pipeline's outcomes.
pub fn summarise(
    (detector, descriptor, keypoints, setting): (&str, &str, usize, &str),
    outcomes: &[PairOutcome],
    detect_seconds: &[f64],
    bootstrap_rounds: usize,
    seed: u64,
) -> Cell {
    let failures: Vec<f64> = outcomes
        .iter()
        .map(|o| f64::from(u8::from(!o.success)))
        .collect();
    let inliers: Vec<f64> = outcomes.iter().map(|o| o.inlier_ratio).collect();
    let ok: Vec<&PairOutcome> = outcomes.iter().filter(|o| o.success).collect();
    let (rte_mean, rte_std) = mean_std(&ok.iter().map(|o| o.rte).collect::<Vec<_>>());
    let (rre_mean, rre_std) = mean_std(&ok.iter().map(|o| o.rre).collect::<Vec<_>>());
    let n = outcomes.len().max(1) as f64;
    Cell {
        detector: detector.into(),
        descriptor: descriptor.into(),
        keypoints,
        setting: setting.into(),
        pairs: outcomes.len(),
        failure_rate: failures.iter().sum::<f64>() / n,
        failure_ci: bootstrap(&failures, bootstrap_rounds, seed),
        inlier_ratio: inliers.iter().sum::<f64>() / n,
        inlier_ratio_ci: bootstrap(&inliers, bootstrap_rounds, seed ^ 1),
        rte_mean,
        rte_std,
        rre_mean,
        rre_std,
        iterations_mean: outcomes.iter().map(|o| o.iterations as f64).sum::<f64>() / n,
        false_accept_rate: outcomes
            .iter()
            .filter(|o| o.converged && !o.success)
            .count() as f64
            / n,
        converged_rate: outcomes.iter().filter(|o| o.converged).count() as f64 / n,
        seconds_median: median(outcomes.iter().map(|o| o.seconds).collect()),
        detect_seconds_median: median(detect_seconds.to_vec()),
        outcomes: outcomes.to_vec(),
    }
}

/// Registers one prepared pair with the first `k` keypoints of each scan.
/// A pair's first `k` keypoints with their descriptors, described once for every setting and
/// RANSAC cap that registers them.
struct Described<'a> {
    source: &'a Scan,
    target: &'a Scan,
    /// Keypoints taken of each side (a detector may find fewer than k).
    k: [usize; 2],
    sd: crate::register::Descriptors,
    td: crate::register::Descriptors,
    seconds: f64,
}

fn describe_pair<'a>(
    source: &'a Scan,
    target: &'a Scan,
    k: usize,
    (kind, radius): (DescriptorKind, f32),
    learned: Option<&crate::descriptor::LearnedDescriptor>,
) -> Result<Described<'a>, EvalError> {
    let t = Instant::now();
    let k = [k.min(source.keypoints.len()), k.min(target.keypoints.len())];
    let sd = describe(
        &source.support,
        &source.keypoints[..k[0]],
        kind,
        radius,
        learned,
    )?;
    let td = describe(
        &target.support,
        &target.keypoints[..k[1]],
        kind,
        radius,
        learned,
    )?;
    Ok(Described {
        source,
        target,
        k,
        sd,
        td,
        seconds: t.elapsed().as_secs_f64(),
    })
}

fn register_prepared(
    d: &Described,
    settings: &PairSettings,
    truth: &Rigid,
) -> Result<PairOutcome, EvalError> {
    let t = Instant::now();
    let (source, target, sd, td) = (d.source, d.target, &d.sd, &d.td);
    let sk = &source.keypoints[..d.k[0]];
    let tk = &target.keypoints[..d.k[1]];
    let r = register_pair(
        Side {
            keypoints: sk,
            descriptors: sd,
            support: Some(&source.support),
        },
        Side {
            keypoints: tk,
            descriptors: td,
            support: Some(&target.support),
        },
        settings,
    );
    // The descriptors count once in every pipeline's time, as if each described its own.
    let seconds = d.seconds + t.elapsed().as_secs_f64();
    let r = match r {
        Ok(r) => r,
        // Too few keypoints or matches: a failed pair, not a failed evaluation.
        Err(_) => {
            return Ok(PairOutcome {
                rte: f64::INFINITY,
                rre: 180.0,
                success: false,
                converged: false,
                inlier_ratio: 0.0,
                iterations: 0,
                inliers: 0,
                ransac_inlier_ratio: 0.0,
                fitness: 0.0,
                seconds,
            });
        }
    };
    let matches = crate::register::pair::matches(sd, td, &settings.matching);
    let (rre, rte) = pose_error(&rigid_of(&r.transform), truth);
    Ok(PairOutcome {
        rte,
        rre,
        success: rte < MAX_RTE && rre < MAX_RRE_DEGREES,
        converged: r.converged,
        inlier_ratio: true_inlier_ratio(&matches, sk, tk, truth),
        iterations: r.iterations,
        inliers: r.inliers,
        ransac_inlier_ratio: r.inlier_ratio,
        fitness: r.fitness.unwrap_or(0.0),
        seconds,
    })
}

/// Runs every detector x descriptor x k x setting on every pair.
pub fn evaluate_registration(
    pairs: &[ScanPair],
    detectors: &[Box<dyn Detector>],
    config: &RegistrationEvalConfig,
    progress: &(dyn Fn() + Sync),
) -> Result<RegistrationReport, EvalError> {
    let kmax = config.keypoints.iter().copied().max().unwrap_or(128);
    // outcomes[(detector, descriptor, k, setting)] over pairs
    let mut outcomes: std::collections::BTreeMap<(usize, usize, usize, usize), Vec<PairOutcome>> =
        Default::default();
    let mut caps: std::collections::BTreeMap<(usize, usize, usize, usize), Vec<bool>> =
        Default::default();
    let mut detect_seconds: Vec<Vec<f64>> = vec![Vec::new(); detectors.len()];
    for (i, pair) in pairs.iter().enumerate() {
        let first = crate::cloud::read(&pair.first).map_err(|source| EvalError::Cloud {
            path: pair.first.display().to_string(),
            source,
        })?;
        let second = crate::cloud::read(&pair.second).map_err(|source| EvalError::Cloud {
            path: pair.second.display().to_string(),
            source,
        })?;
        let yaw = Rigid::from_yaw(pair.yaw, [0.0; 3]);
        let second = PointCloud::new(yaw.apply_all(&second.points));
        let truth = truth(pair);
        for (d, detector) in detectors.iter().enumerate() {
            let seed = config.seed ^ (i as u64) << 8;
            let source = prepare(detector.as_ref(), &first, kmax, seed, config.voxel)?;
            let target = prepare(detector.as_ref(), &second, kmax, seed ^ 1, config.voxel)?;
            detect_seconds[d].extend([source.detect_seconds, target.detect_seconds]);
            for (e, &kind) in config.descriptors.iter().enumerate() {
                let radius = config.radius.unwrap_or(kind.default_radius());
                for (ki, &k) in config.keypoints.iter().enumerate() {
                    let described = describe_pair(
                        &source,
                        &target,
                        k,
                        (kind, radius),
                        detector.learned_descriptor(),
                    )?;
                    for (s, (_, settings)) in config.settings.iter().enumerate() {
                        let mut settings = *settings;
                        settings.ransac.seed = seed;
                        let o = register_prepared(&described, &settings, &truth)?;
                        outcomes.entry((d, e, ki, s)).or_default().push(o);
                    }
                    if let Some((_, base)) = config.settings.first() {
                        for (c, &cap) in config.caps.iter().enumerate() {
                            let mut settings = *base;
                            settings.ransac.seed = seed;
                            settings.ransac.max_iterations = cap;
                            let o = register_prepared(&described, &settings, &truth)?;
                            caps.entry((d, e, ki, c)).or_default().push(o.success);
                        }
                    }
                }
            }
        }
        progress();
    }
    let mut cells = Vec::new();
    for ((d, e, ki, s), o) in &outcomes {
        cells.push(summarise(
            (
                detectors[*d].name(),
                config.descriptors[*e].name(),
                config.keypoints[*ki],
                &config.settings[*s].0,
            ),
            o,
            &detect_seconds[*d],
            config.bootstrap,
            config.seed,
        ));
    }
    let mut curves: Vec<CapCurve> = Vec::new();
    for ((d, e, ki, c), ok) in &caps {
        let fail = ok.iter().filter(|s| !**s).count() as f64 / ok.len().max(1) as f64;
        let key = (
            detectors[*d].name(),
            config.descriptors[*e].name(),
            config.keypoints[*ki],
        );
        match curves
            .iter_mut()
            .find(|cv| (cv.detector.as_str(), cv.descriptor.as_str(), cv.keypoints) == key)
        {
            Some(cv) => cv.points.push((config.caps[*c], fail)),
            None => curves.push(CapCurve {
                detector: key.0.into(),
                descriptor: key.1.into(),
                keypoints: key.2,
                points: vec![(config.caps[*c], fail)],
            }),
        }
    }
    Ok(RegistrationReport {
        pairs: pairs.len(),
        seed: config.seed,
        cells,
        caps: curves,
    })
}

/// Open3D's global registration on the same pairs (its FPFH on every point of a `voxel` grid,
/// `registration_ransac_based_on_feature_matching`), through `tests/python/open3d_registration.py`
/// under `python`: one cell, timed by the script around its own pipeline.
pub fn open3d_peer(
    pairs: &[ScanPair],
    python: &str,
    voxel: f32,
    bootstrap_rounds: usize,
    seed: u64,
) -> Result<Cell, EvalError> {
    let dir = tempfile::tempdir().map_err(|e| EvalError::Io {
        path: "a temporary folder".into(),
        reason: e.to_string(),
    })?;
    let list = dir.path().join("pairs.txt");
    let out = dir.path().join("poses.txt");
    let lines: String = pairs
        .iter()
        .map(|p| format!("{} {} {}\n", p.first.display(), p.second.display(), p.yaw))
        .collect();
    let io = |path: &std::path::Path, e: std::io::Error| EvalError::Io {
        path: path.display().to_string(),
        reason: e.to_string(),
    };
    std::fs::write(&list, lines).map_err(|e| io(&list, e))?;
    let script = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/python/open3d_registration.py"
    );
    let status = std::process::Command::new(python)
        .arg(script)
        .arg(&list)
        .arg(&out)
        .arg(voxel.to_string())
        .status()
        .map_err(|e| EvalError::Unavailable {
            name: "open3d".into(),
            reason: format!("{python}: {e}"),
        })?;
    if !status.success() {
        return Err(EvalError::Unavailable {
            name: "open3d".into(),
            reason: format!("{script} exited with {status}"),
        });
    }
    let text = std::fs::read_to_string(&out).map_err(|e| io(&out, e))?;
    let mut outcomes = Vec::new();
    for (pair, line) in pairs.iter().zip(text.lines()) {
        let v: Vec<f64> = line
            .split_whitespace()
            .filter_map(|x| x.parse().ok())
            .collect();
        if v.len() != 17 {
            return Err(EvalError::Config(format!("open3d peer: bad line {line:?}")));
        }
        let m: [[f64; 4]; 4] = std::array::from_fn(|r| std::array::from_fn(|c| v[r * 4 + c]));
        let (rre, rte) = pose_error(&rigid_of(&m), &truth(pair));
        outcomes.push(PairOutcome {
            rte,
            rre,
            success: rte < MAX_RTE && rre < MAX_RRE_DEGREES,
            converged: true,
            inlier_ratio: f64::NAN,
            iterations: 0,
            inliers: 0,
            ransac_inlier_ratio: 0.0,
            fitness: 0.0,
            seconds: v[16],
        });
    }
    let mut cell = summarise(
        (
            "open3d",
            "fpfh (every point)",
            0,
            &format!("open3d, {voxel} m voxels"),
        ),
        &outcomes,
        &[],
        bootstrap_rounds,
        seed,
    );
    cell.inlier_ratio = f64::NAN;
    cell.inlier_ratio_ci = [f64::NAN; 2];
    Ok(cell)
}

impl RegistrationReport {
    pub fn to_markdown(&self) -> String {
        let mut s = format!(
            "# Registration\n\n{} pairs, the second scan turned by a seeded yaw in [0, 2 pi); seed {}. Success: RTE < {MAX_RTE} m and RRE < {MAX_RRE_DEGREES} deg. Inlier ratio: matches within {INLIER_DISTANCE} m under the true pose. 95% bootstrap intervals in brackets. RTE and RRE over successful pairs.\n\n",
            self.pairs, self.seed
        );
        s += "| detector | descriptor | k | pipeline | failure rate | inlier ratio | RTE m | RRE deg | RANSAC iterations | converged | converged but wrong | registration s | detection s |\n|---|---|---:|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|\n";
        for c in &self.cells {
            s += &format!(
                "| {} | {} | {} | {} | {:.2}% [{:.2}, {:.2}] | {:.1}% [{:.1}, {:.1}] | {:.2} ± {:.2} | {:.2} ± {:.2} | {:.0} | {:.1}% | {:.1}% | {:.3} | {:.3} |\n",
                c.detector,
                c.descriptor,
                c.keypoints,
                c.setting,
                100.0 * c.failure_rate,
                100.0 * c.failure_ci[0],
                100.0 * c.failure_ci[1],
                100.0 * c.inlier_ratio,
                100.0 * c.inlier_ratio_ci[0],
                100.0 * c.inlier_ratio_ci[1],
                c.rte_mean,
                c.rte_std,
                c.rre_mean,
                c.rre_std,
                c.iterations_mean,
                100.0 * c.converged_rate,
                100.0 * c.false_accept_rate,
                c.seconds_median,
                c.detect_seconds_median,
            );
        }
        if !self.caps.is_empty() {
            s += "\n## Failure rate against the RANSAC cap (paper protocol)\n\n| detector | descriptor | k |";
            let caps: Vec<usize> = self.caps[0].points.iter().map(|p| p.0).collect();
            for c in &caps {
                s += &format!(" {c} |");
            }
            s += "\n|---|---|---:|";
            s += &"---:|".repeat(caps.len());
            s += "\n";
            for cv in &self.caps {
                s += &format!("| {} | {} | {} |", cv.detector, cv.descriptor, cv.keypoints);
                for p in &cv.points {
                    s += &format!(" {:.2}% |", 100.0 * p.1);
                }
                s += "\n";
            }
        }
        s
    }

    pub fn write(&self, out: &std::path::Path) -> Result<Vec<PathBuf>, EvalError> {
        std::fs::create_dir_all(out).map_err(|e| EvalError::Io {
            path: out.display().to_string(),
            reason: e.to_string(),
        })?;
        let md = out.join("registration.md");
        let json = out.join("registration.json");
        let io = |p: &PathBuf| {
            let p = p.display().to_string();
            move |e: std::io::Error| EvalError::Io {
                path: p.clone(),
                reason: e.to_string(),
            }
        };
        std::fs::write(&md, self.to_markdown()).map_err(io(&md))?;
        std::fs::write(
            &json,
            serde_json::to_vec_pretty(self).expect("a report serialises"),
        )
        .map_err(io(&json))?;
        let mut written = vec![md, json];
        written.extend(super::plot::write_cap_plot(&self.caps, out)?);
        Ok(written)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_report_writes_its_failure_curve_as_a_plot_a_line_a_pipeline() {
        let curve = |descriptor: &str, fails: [f64; 3]| CapCurve {
            detector: "usip".into(),
            descriptor: descriptor.into(),
            keypoints: 256,
            points: vec![(100, fails[0]), (1000, fails[1]), (10000, fails[2])],
        };
        let report = RegistrationReport {
            pairs: 3,
            seed: 0,
            cells: Vec::new(),
            caps: vec![
                curve("fpfh", [0.87, 0.47, 0.1]),
                curve("learned", [0.34, 0.02, 0.0]),
            ],
        };
        let dir = tempfile::tempdir().unwrap();
        let written = report.write(dir.path()).unwrap();
        let names: Vec<String> = written
            .iter()
            .map(|p| p.file_name().unwrap().to_string_lossy().into_owned())
            .collect();
        for want in [
            "registration.md",
            "failure_vs_ransac_cap.png",
            "failure_vs_ransac_cap.svg",
        ] {
            assert!(names.iter().any(|n| n == want), "{want} not in {names:?}");
        }
        let svg = std::fs::read_to_string(dir.path().join("failure_vs_ransac_cap.svg")).unwrap();
        // each pipeline's line is one polyline through its three caps (grid lines, axes and
        // legend marks have two points)
        let through_three = svg
            .split("points=\"")
            .skip(1)
            .filter(|rest| rest.split('"').next().unwrap().split_whitespace().count() == 3)
            .count();
        assert_eq!(through_three, 2);
        // without caps there is no figure
        let empty = RegistrationReport {
            caps: Vec::new(),
            ..report
        };
        let dir = tempfile::tempdir().unwrap();
        assert_eq!(empty.write(dir.path()).unwrap().len(), 2);
    }

    #[test]
    fn the_truth_composes_the_yaw_after_the_pair_pose_and_the_error_of_the_truth_is_zero() {
        let pair = ScanPair {
            first: PathBuf::new(),
            second: PathBuf::new(),
            first_to_second: Rigid::from_yaw(0.1, [1.0, 2.0, 0.0]),
            yaw: std::f64::consts::FRAC_PI_2,
        };
        let t = truth(&pair);
        // (1, 0, 0) -> pair pose -> yaw of 90 degrees.
        let p = t.apply(&[1.0, 0.0, 0.0]);
        let q = pair.first_to_second.apply(&[1.0, 0.0, 0.0]);
        assert!(
            (p[0] + q[1]).abs() < 1e-5 && (p[1] - q[0]).abs() < 1e-5,
            "{p:?} {q:?}"
        );
        let (rre, rte) = pose_error(&t, &t);
        assert!(rre < 1e-6 && rte < 1e-9);
        let off = Rigid::from_yaw(0.0, [1.5, 0.0, 0.0]).compose(&t);
        let (rre, rte) = pose_error(&off, &t);
        assert!(rre < 1e-6 && (rte - 1.5).abs() < 1e-9, "{rre} {rte}");
    }

    #[test]
    fn summary_rates_and_intervals_by_hand() {
        let o = |success, converged, inlier_ratio, rte| PairOutcome {
            rte,
            rre: 1.0,
            success,
            converged,
            inlier_ratio,
            iterations: 100,
            inliers: 20,
            ransac_inlier_ratio: 0.1,
            fitness: 0.5,
            seconds: 0.01,
        };
        let outcomes = [
            o(true, true, 0.4, 0.2),
            o(true, true, 0.2, 0.4),
            o(false, true, 0.0, 9.0),
            o(false, false, 0.0, 9.0),
        ];
        let c = summarise(("usip", "fpfh", 64, "paper"), &outcomes, &[0.03], 200, 1);
        assert_eq!(c.failure_rate, 0.5);
        assert!((c.inlier_ratio - 0.15).abs() < 1e-12);
        assert!((c.rte_mean - 0.3).abs() < 1e-12);
        assert!((c.rte_std - (0.02f64).sqrt()).abs() < 1e-12);
        assert_eq!(c.false_accept_rate, 0.25);
        assert_eq!(c.converged_rate, 0.75);
        assert!(c.failure_ci[0] <= 0.5 && 0.5 <= c.failure_ci[1]);
        assert!(c.failure_ci[0] >= 0.0 && c.failure_ci[1] <= 1.0);
    }
}
