use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use super::EvalError;

/// One detector's mean results over the pairs at each value of a sweep.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Curve {
    pub detector: String,
    pub points: Vec<CurvePoint>,
}

/// Means over pairs at one sweep value `x` (keypoint count, noise sigma or factor alpha).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct CurvePoint {
    pub x: f64,
    /// Relative repeatability in the reference's direction (Eq. 9).
    pub repeatability: f64,
    /// The mean of both directions.
    pub symmetric: f64,
    /// Candidates the detector found before being cut or padded to k, per cloud.
    pub proposals: f64,
}

/// A detector's median time per cloud for one detection of `sweep_keypoints` keypoints.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Timing {
    pub detector: String,
    pub clouds: usize,
    /// On the whole rayon pool (all cores).
    pub median_seconds: Option<f64>,
    /// On one thread, as the paper's Table 4.
    pub median_seconds_one_thread: Option<f64>,
}

/// Everything one `usip eval` run measured; written as JSON and Markdown.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EvalReport {
    pub pairs: usize,
    pub epsilon: f32,
    pub seed: u64,
    pub sweep_keypoints: usize,
    pub n_points: usize,
    pub by_keypoints: Vec<Curve>,
    pub by_noise: Vec<Curve>,
    pub by_downsample: Vec<Curve>,
    pub timing: Vec<Timing>,
}

/// Seconds to extract 128 keypoints from a 16,384-point KITTI cloud, paper Table 4.
/// Table 4's rows: each detector's median seconds on all cores and on one, beside the paper's.
pub fn timing_table(md: &mut String, timing: &[Timing]) {
    let _ = writeln!(
        md,
        "| detector | clouds | all cores (s) | one thread (s) | paper (s) |"
    );
    let _ = writeln!(md, "|---|---:|---:|---:|---:|");
    let s = |v: Option<f64>| v.map_or("-".to_string(), |v| format!("{v:.4}"));
    for t in timing {
        let paper = PAPER_SECONDS
            .iter()
            .find(|(n, _)| *n == t.detector)
            .map(|(_, v)| *v);
        let _ = writeln!(
            md,
            "| {} | {} | {} | {} | {} |",
            t.detector,
            t.clouds,
            s(t.median_seconds),
            s(t.median_seconds_one_thread),
            s(paper)
        );
    }
}

pub const PAPER_SECONDS: &[(&str, f64)] = &[
    ("usip", 0.011),
    ("iss", 0.388),
    ("harris3d", 0.150),
    ("sift3d", 0.163),
    ("random", 0.0005),
];

impl EvalReport {
    /// Markdown: one table per sweep (detectors as rows) and the timing table.
    pub fn to_markdown(&self) -> String {
        let mut md = String::new();
        let _ = writeln!(md, "# Keypoint repeatability\n");
        let _ = writeln!(
            md,
            "{} pairs, each with a random yaw; epsilon {} m; clouds of {} points; seed {}.",
            self.pairs, self.epsilon, self.n_points, self.seed
        );
        let _ = writeln!(
            md,
            "Relative repeatability (paper Eq. 9): the share of the second scan's keypoints whose \
             nearest keypoint of the first scan, after the known transform, lies within epsilon; \
             in brackets the mean of both directions.\n"
        );
        // (title, curves, whether it is the keypoint sweep)
        let sections: [(&str, &[Curve], bool); 3] = [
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
            let Some(first) = curves.first() else {
                continue;
            };
            let _ = writeln!(md, "## {title}\n");
            if !k_sweep {
                let _ = writeln!(md, "{} keypoints.\n", self.sweep_keypoints);
            }
            let header: Vec<String> = first.points.iter().map(|p| format_x(p.x)).collect();
            let _ = writeln!(md, "| detector | {} |", header.join(" | "));
            let _ = writeln!(md, "|---|{}", "---:|".repeat(header.len()));
            for c in curves {
                let cells: Vec<String> = c
                    .points
                    .iter()
                    .map(|p| format!("{:.3} ({:.3})", p.repeatability, p.symmetric))
                    .collect();
                let _ = writeln!(md, "| {} | {} |", c.detector, cells.join(" | "));
            }
            let _ = writeln!(md);
            if k_sweep {
                let _ = writeln!(
                    md,
                    "Mean candidates per cloud before cutting or padding to k:\n"
                );
                let _ = writeln!(md, "| detector | proposals |");
                let _ = writeln!(md, "|---|---:|");
                for c in curves {
                    let proposals = c.points.first().map_or(0.0, |p| p.proposals);
                    let _ = writeln!(md, "| {} | {proposals:.0} |", c.detector);
                }
                let _ = writeln!(md);
            }
        }
        if !self.timing.is_empty() {
            let _ = writeln!(md, "## Time per cloud (Table 4)\n");
            let _ = writeln!(
                md,
                "Median seconds for one detection of {} keypoints from a raw scan (reduction included).\n",
                self.sweep_keypoints
            );
            timing_table(&mut md, &self.timing);
        }
        md
    }

    /// Writes `repeatability.md` and `repeatability.json` into `dir` (created if needed).
    pub fn write_tables(&self, dir: &Path) -> Result<Vec<PathBuf>, EvalError> {
        std::fs::create_dir_all(dir).map_err(|e| io_error(dir, e))?;
        let json =
            serde_json::to_string_pretty(self).map_err(|e| EvalError::Encode(e.to_string()))?;
        let md_path = dir.join("repeatability.md");
        let json_path = dir.join("repeatability.json");
        std::fs::write(&md_path, self.to_markdown()).map_err(|e| io_error(&md_path, e))?;
        std::fs::write(&json_path, json).map_err(|e| io_error(&json_path, e))?;
        Ok(vec![md_path, json_path])
    }
}

/// A sweep value for a header: at most three decimals (noise levels arrive as f32).
fn format_x(x: f64) -> String {
    let s = format!("{x:.3}");
    s.trim_end_matches('0').trim_end_matches('.').to_string()
}

fn io_error(path: &Path, e: std::io::Error) -> EvalError {
    EvalError::Io {
        path: path.display().to_string(),
        reason: e.to_string(),
    }
}
