//! The evaluation repeated over several seeds: every figure as the mean over seeds with its
//! spread, the per-seed runs kept, and the real pairs broken down by their distance.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use super::EvalError;
use super::distance::{DistanceBins, pair_distance};
use super::protocol::{EvalConfig, PairSamples, evaluate_detailed};
use super::report::{Curve, EvalReport, Timing};
use super::spread::Spread;
use crate::detect::Detector;
use crate::kitti::ScanPair;

/// One sweep value's figures over seeds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SeedPoint {
    pub x: f64,
    /// Relative repeatability in the reference's direction (Eq. 9).
    pub repeatability: Spread,
    /// The mean of both directions.
    pub symmetric: Spread,
    /// Candidates per cloud before cutting or padding to k.
    pub proposals: Spread,
    /// The repeatability of each seed, in the order of [`SeedsReport::seeds`].
    pub per_seed: Vec<f64>,
}

/// One detector's figures over seeds at each value of a sweep.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SeedCurve {
    pub detector: String,
    pub points: Vec<SeedPoint>,
}

/// The keypoint sweep restricted to the pairs of one distance bin.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DistanceBin {
    /// `lo <= distance < hi`, metres.
    pub lo: f64,
    pub hi: f64,
    /// Pairs in the bin (the same for every seed: the pairs do not depend on it).
    pub pairs: usize,
    /// Per detector, x = keypoint count; empty when the bin has no pairs.
    pub curves: Vec<SeedCurve>,
}

/// Everything a multi-seed `usip eval` measured; written as JSON and Markdown.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SeedsReport {
    pub pairs: usize,
    pub epsilon: f32,
    pub seeds: Vec<u64>,
    pub sweep_keypoints: usize,
    pub n_points: usize,
    pub by_keypoints: Vec<SeedCurve>,
    pub by_noise: Vec<SeedCurve>,
    pub by_downsample: Vec<SeedCurve>,
    /// Each pair's distance (m), in pair order.
    pub pair_distances: Vec<f64>,
    pub distance_edges: Vec<f64>,
    pub by_distance: Vec<DistanceBin>,
    /// Pairs outside every distance bin.
    pub outside_bins: usize,
    /// Timed once, with the first seed.
    pub timing: Vec<Timing>,
    /// Each seed's own report (its timing empty but for the first), in seed order.
    pub runs: Vec<EvalReport>,
}

/// Runs [`evaluate`](super::evaluate) once per seed (each re-draws the pair yaws,
/// subsampling, noise and the random detectors; the pairs themselves do not depend on it) and
/// aggregates. The timing runs once, with the first seed. `progress` is called once per
/// finished (seed, pair, detector) and once per timed detector.
pub fn evaluate_seeds(
    pairs: &[ScanPair],
    detectors: &[Box<dyn Detector>],
    config: &EvalConfig,
    seeds: &[u64],
    progress: &(dyn Fn() + Sync),
) -> Result<SeedsReport, EvalError> {
    if seeds.is_empty() {
        return Err(EvalError::Config("no seeds".into()));
    }
    let bins = DistanceBins::new(&config.distance_bins)?;
    let mut runs = Vec::with_capacity(seeds.len());
    let mut samples = Vec::with_capacity(seeds.len());
    for (n, &seed) in seeds.iter().enumerate() {
        let one = EvalConfig {
            seed,
            ..config.clone()
        };
        let (report, per_pair) = evaluate_detailed(pairs, detectors, &one, n == 0, progress)?;
        runs.push(report);
        samples.push(per_pair);
    }
    let distances: Vec<f64> = pairs.iter().map(pair_distance).collect();
    let first = &runs[0];
    let pick = |f: fn(&EvalReport) -> &Vec<Curve>| {
        aggregate_curves(&runs.iter().map(|r| f(r).as_slice()).collect::<Vec<_>>())
    };
    Ok(SeedsReport {
        pairs: first.pairs,
        epsilon: first.epsilon,
        seeds: seeds.to_vec(),
        sweep_keypoints: first.sweep_keypoints,
        n_points: first.n_points,
        by_keypoints: pick(|r| &r.by_keypoints),
        by_noise: pick(|r| &r.by_noise),
        by_downsample: pick(|r| &r.by_downsample),
        by_distance: by_distance(&bins, &distances, &samples, first),
        outside_bins: distances
            .iter()
            .filter(|&&d| bins.bin_of(d).is_none())
            .count(),
        pair_distances: distances,
        distance_edges: bins.edges().to_vec(),
        timing: first.timing.clone(),
        runs,
    })
}

/// Per detector and sweep value, the spread over runs (one run per seed, all with the same
/// detectors and sweep values in the same order).
pub(super) fn aggregate_curves(runs: &[&[Curve]]) -> Vec<SeedCurve> {
    let Some(first) = runs.first() else {
        return Vec::new();
    };
    first
        .iter()
        .enumerate()
        .map(|(d, curve)| SeedCurve {
            detector: curve.detector.clone(),
            points: curve
                .points
                .iter()
                .enumerate()
                .map(|(s, p)| {
                    let values = |f: fn(&super::CurvePoint) -> f64| -> Vec<f64> {
                        runs.iter().map(|r| f(&r[d].points[s])).collect()
                    };
                    let rep = values(|p| p.repeatability);
                    SeedPoint {
                        x: p.x,
                        repeatability: Spread::of(&rep).expect("at least one run"),
                        symmetric: Spread::of(&values(|p| p.symmetric)).expect("one run"),
                        proposals: Spread::of(&values(|p| p.proposals)).expect("one run"),
                        per_seed: rep,
                    }
                })
                .collect(),
        })
        .collect()
}

/// For each bin, each seed's keypoint sweep averaged over the bin's pairs, then aggregated
/// over seeds. `samples` is `[seed][pair][detector][k]`; `layout` gives detector names and
/// keypoint counts.
pub(super) fn by_distance(
    bins: &DistanceBins,
    distances: &[f64],
    samples: &[PairSamples],
    layout: &EvalReport,
) -> Vec<DistanceBin> {
    (0..bins.len())
        .map(|b| {
            let (lo, hi) = bins.bounds(b);
            let members: Vec<usize> = (0..distances.len())
                .filter(|&p| bins.bin_of(distances[p]) == Some(b))
                .collect();
            let curves = if members.is_empty() {
                Vec::new()
            } else {
                let per_seed: Vec<Vec<Curve>> = samples
                    .iter()
                    .map(|run| {
                        layout
                            .by_keypoints
                            .iter()
                            .enumerate()
                            .map(|(d, c)| Curve {
                                detector: c.detector.clone(),
                                points: c
                                    .points
                                    .iter()
                                    .enumerate()
                                    .map(|(s, p)| {
                                        let mean = |f: fn(&super::protocol::Sample) -> f64| {
                                            members.iter().map(|&m| f(&run[m][d][s])).sum::<f64>()
                                                / members.len() as f64
                                        };
                                        super::CurvePoint {
                                            x: p.x,
                                            repeatability: mean(|s| s.reference),
                                            symmetric: mean(|s| s.symmetric),
                                            proposals: mean(|s| s.proposals),
                                        }
                                    })
                                    .collect(),
                            })
                            .collect()
                    })
                    .collect();
                aggregate_curves(&per_seed.iter().map(Vec::as_slice).collect::<Vec<_>>())
            };
            DistanceBin {
                lo,
                hi,
                pairs: members.len(),
                curves,
            }
        })
        .collect()
}

impl SeedsReport {
    /// Markdown: one table per sweep (detectors as rows; each cell mean ± sample std over
    /// seeds and the min-max), the distance breakdown and the timing table.
    pub fn to_markdown(&self) -> String {
        let mut md = String::new();
        let seeds: Vec<String> = self.seeds.iter().map(u64::to_string).collect();
        let _ = writeln!(md, "# Keypoint repeatability\n");
        let _ = writeln!(
            md,
            "{} pairs, each with a random yaw; epsilon {} m; clouds of {} points; {} seeds ({}).",
            self.pairs,
            self.epsilon,
            self.n_points,
            self.seeds.len(),
            seeds.join(", ")
        );
        let _ = writeln!(
            md,
            "Relative repeatability (paper Eq. 9): the share of the second scan's keypoints whose \
             nearest keypoint of the first scan, after the known transform, lies within epsilon. \
             Each seed re-draws the pair yaws, subsampling, noise and the random detectors; each \
             cell is the mean over seeds ± the sample standard deviation, then the lowest and \
             highest seed. Per-seed values are in `repeatability.json`.\n"
        );
        let sections: [(&str, &[SeedCurve], bool); 3] = [
            (
                "Repeatability vs number of keypoints (Fig. 4)",
                &self.by_keypoints,
                true,
            ),
            (
                "Repeatability vs Gaussian noise sigma in m (Fig. 5)",
                &self.by_noise,
                false,
            ),
            (
                "Repeatability vs downsampling factor alpha (Fig. 6)",
                &self.by_downsample,
                false,
            ),
        ];
        for (title, curves, k_sweep) in sections {
            if curves.is_empty() {
                continue;
            }
            let _ = writeln!(md, "## {title}\n");
            if !k_sweep {
                let _ = writeln!(md, "{} keypoints.\n", self.sweep_keypoints);
            }
            table(&mut md, curves, |p| p.repeatability.full());
            let _ = writeln!(md, "Both directions (mean ± std over seeds):\n");
            table(&mut md, curves, |p| p.symmetric.mean_std());
            if k_sweep {
                let _ = writeln!(
                    md,
                    "Mean candidates per cloud before cutting or padding to k (first sweep value, \
                     mean over seeds):\n"
                );
                let _ = writeln!(md, "| detector | proposals |");
                let _ = writeln!(md, "|---|---:|");
                for c in curves {
                    let proposals = c.points.first().map_or(0.0, |p| p.proposals.mean);
                    let _ = writeln!(md, "| {} | {proposals:.0} |", c.detector);
                }
                let _ = writeln!(md);
            }
        }
        self.distance_markdown(&mut md);
        if !self.timing.is_empty() {
            let _ = writeln!(md, "## Time per cloud (Table 4)\n");
            let _ = writeln!(
                md,
                "Median seconds for one detection of {} keypoints from a raw scan (reduction \
                 included), timed once with seed {}.\n",
                self.sweep_keypoints, self.seeds[0]
            );
            super::report::timing_table(&mut md, &self.timing);
        }
        md
    }

    fn distance_markdown(&self, md: &mut String) {
        if self.by_distance.is_empty() {
            return;
        }
        let _ = writeln!(md, "## Repeatability by pair distance\n");
        let _ = writeln!(
            md,
            "Pair distance: the translation norm of the pair's relative pose. Bins are \
             [lo, hi) m, so a pair exactly on an edge counts in the bin above it.{}\n",
            if self.outside_bins > 0 {
                format!(
                    " {} of {} pairs lie outside the bins.",
                    self.outside_bins, self.pairs
                )
            } else {
                String::new()
            }
        );
        let _ = writeln!(md, "| bin (m) | pairs |");
        let _ = writeln!(md, "|---|---:|");
        for b in &self.by_distance {
            let _ = writeln!(md, "| {}-{} | {} |", fmt_x(b.lo), fmt_x(b.hi), b.pairs);
        }
        let _ = writeln!(md);
        for b in self.by_distance.iter().filter(|b| b.pairs > 0) {
            let _ = writeln!(
                md,
                "### {}-{} m ({} pair{})\n",
                fmt_x(b.lo),
                fmt_x(b.hi),
                b.pairs,
                if b.pairs == 1 { "" } else { "s" }
            );
            table(md, &b.curves, |p| p.repeatability.full());
        }
    }

    /// Writes `repeatability.md` and `repeatability.json` into `dir` (created if needed).
    pub fn write_tables(&self, dir: &Path) -> Result<Vec<PathBuf>, EvalError> {
        let io = |path: &Path, e: std::io::Error| EvalError::Io {
            path: path.display().to_string(),
            reason: e.to_string(),
        };
        std::fs::create_dir_all(dir).map_err(|e| io(dir, e))?;
        let json =
            serde_json::to_string_pretty(self).map_err(|e| EvalError::Encode(e.to_string()))?;
        let md_path = dir.join("repeatability.md");
        let json_path = dir.join("repeatability.json");
        std::fs::write(&md_path, self.to_markdown()).map_err(|e| io(&md_path, e))?;
        std::fs::write(&json_path, json).map_err(|e| io(&json_path, e))?;
        Ok(vec![md_path, json_path])
    }
}

/// A table with detectors as rows and the curves' x values as columns.
fn table(md: &mut String, curves: &[SeedCurve], cell: impl Fn(&SeedPoint) -> String) {
    let Some(first) = curves.first() else {
        return;
    };
    let header: Vec<String> = first.points.iter().map(|p| fmt_x(p.x)).collect();
    let _ = writeln!(md, "| detector | {} |", header.join(" | "));
    let _ = writeln!(md, "|---|{}", "---:|".repeat(header.len()));
    for c in curves {
        let cells: Vec<String> = c.points.iter().map(&cell).collect();
        let _ = writeln!(md, "| {} | {} |", c.detector, cells.join(" | "));
    }
    let _ = writeln!(md);
}

/// At most three decimals (noise levels arrive as f32).
fn fmt_x(x: f64) -> String {
    let s = format!("{x:.3}");
    s.trim_end_matches('0').trim_end_matches('.').to_string()
}

#[cfg(test)]
mod tests {
    use super::super::CurvePoint;
    use super::super::protocol::Sample;
    use super::*;

    fn curve(detector: &str, values: &[(f64, f64)]) -> Curve {
        Curve {
            detector: detector.into(),
            points: values
                .iter()
                .map(|&(x, r)| CurvePoint {
                    x,
                    repeatability: r,
                    symmetric: r / 2.0,
                    proposals: 100.0 * r,
                })
                .collect(),
        }
    }

    fn close(a: f64, b: f64) -> bool {
        (a - b).abs() < 1e-12
    }

    #[test]
    fn curves_are_aggregated_per_detector_and_value() {
        // three seeds, two detectors, two keypoint counts
        let runs = [
            vec![
                curve("a", &[(4.0, 0.1), (8.0, 0.5)]),
                curve("b", &[(4.0, 0.0), (8.0, 0.2)]),
            ],
            vec![
                curve("a", &[(4.0, 0.3), (8.0, 0.5)]),
                curve("b", &[(4.0, 0.3), (8.0, 0.4)]),
            ],
            vec![
                curve("a", &[(4.0, 0.2), (8.0, 0.5)]),
                curve("b", &[(4.0, 0.6), (8.0, 0.9)]),
            ],
        ];
        let refs: Vec<&[Curve]> = runs.iter().map(Vec::as_slice).collect();
        let agg = aggregate_curves(&refs);
        assert_eq!(agg.len(), 2);
        let a4 = &agg[0].points[0];
        assert_eq!((agg[0].detector.as_str(), a4.x), ("a", 4.0));
        // 0.1, 0.3, 0.2: mean 0.2, deviations -0.1, 0.1, 0: sample std sqrt(0.02 / 2) = 0.1
        assert!(close(a4.repeatability.mean, 0.2));
        assert!(close(a4.repeatability.std, 0.1), "{a4:?}");
        assert!(close(a4.repeatability.min, 0.1) && close(a4.repeatability.max, 0.3));
        assert_eq!(a4.per_seed, vec![0.1, 0.3, 0.2]);
        assert!(close(a4.symmetric.mean, 0.1) && close(a4.symmetric.std, 0.05));
        assert!(close(a4.proposals.mean, 20.0));
        // the same value every seed: no spread
        let a8 = &agg[0].points[1];
        assert!(close(a8.repeatability.mean, 0.5) && a8.repeatability.std.abs() < 1e-12);
        // b at 8: 0.2, 0.4, 0.9: mean 0.5, deviations -0.3, -0.1, 0.4: sqrt(0.26 / 2)
        let b8 = &agg[1].points[1];
        assert_eq!(agg[1].detector, "b");
        assert!(close(b8.repeatability.mean, 0.5));
        assert!(close(b8.repeatability.std, 0.13f64.sqrt()), "{b8:?}");
        assert!(close(b8.repeatability.min, 0.2) && close(b8.repeatability.max, 0.9));
    }

    #[test]
    fn one_seed_gives_zero_spread() {
        let run = vec![curve("a", &[(4.0, 0.37), (64.0, 0.63)])];
        let agg = aggregate_curves(&[run.as_slice()]);
        for p in &agg[0].points {
            assert_eq!(p.repeatability.std, 0.0);
            assert_eq!(p.repeatability.n, 1);
            assert_eq!(p.repeatability.min, p.repeatability.max);
            assert_eq!(p.repeatability.mean, p.per_seed[0]);
        }
    }

    fn sample(r: f64) -> Sample {
        Sample {
            reference: r,
            symmetric: r,
            proposals: 1.0,
        }
    }

    #[test]
    fn distance_bins_average_their_own_pairs_per_seed() {
        let bins = DistanceBins::new(&[0.0, 1.0, 2.0, 4.0]).unwrap();
        // pair 1 sits exactly on the 1 m edge, so it joins pair 2 in [1, 2); pair 3 is outside
        let distances = [0.7, 1.0, 1.4, 5.0];
        let layout = EvalReport {
            pairs: 4,
            epsilon: 0.5,
            seed: 0,
            sweep_keypoints: 128,
            n_points: 16384,
            by_keypoints: vec![curve("a", &[(16.0, 0.0), (64.0, 0.0)])],
            by_noise: vec![],
            by_downsample: vec![],
            timing: vec![],
        };
        // [seed][pair][detector][k]
        let pair = |r16: f64, r64: f64| vec![vec![sample(r16), sample(r64)]];
        let samples: Vec<PairSamples> = vec![
            vec![
                pair(0.1, 0.5),
                pair(0.2, 0.6),
                pair(0.4, 0.2),
                pair(0.9, 0.9),
            ],
            vec![
                pair(0.3, 0.5),
                pair(0.4, 0.8),
                pair(0.6, 0.4),
                pair(0.9, 0.9),
            ],
        ];
        let out = by_distance(&bins, &distances, &samples, &layout);
        assert_eq!(out.len(), 3);
        assert_eq!(
            out.iter().map(|b| b.pairs).collect::<Vec<_>>(),
            vec![1, 2, 0]
        );
        assert!(out[2].curves.is_empty());
        // bin 0: pair 0 only; seeds give 0.1 and 0.3 at k = 16
        let b0 = &out[0].curves[0].points[0];
        assert!(close(b0.repeatability.mean, 0.2));
        assert!(close(b0.repeatability.std, 0.02f64.sqrt()), "{b0:?}");
        // bin 1 at k = 16: seed 0 (0.2 + 0.4) / 2 = 0.3, seed 1 (0.4 + 0.6) / 2 = 0.5
        let b1 = &out[1].curves[0].points[0];
        assert!(
            close(b1.per_seed[0], 0.3) && close(b1.per_seed[1], 0.5),
            "{b1:?}"
        );
        assert!(close(b1.repeatability.mean, 0.4));
        assert!(close(b1.repeatability.min, 0.3) && close(b1.repeatability.max, 0.5));
        // k = 64: seed 0 0.4, seed 1 0.6
        let b1_64 = &out[1].curves[0].points[1];
        assert_eq!(b1_64.x, 64.0);
        assert!(close(b1_64.repeatability.mean, 0.5));
    }
}
