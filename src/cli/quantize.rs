use std::path::PathBuf;

use anyhow::{Context, bail};
use clap::Args;

use usip::cloud;
use usip::detect::{INT8_FILE, INT8_FORMAT, Int8Calibration, UsipDetector};
use usip::inference::Matmul;
use usip::kitti::OdometryRoot;
use usip::model::default_model_dir;

/// Calibrate a model's int8 form on simulated scans: each layer's input range, written into the
/// model folder as int8.json (experimental: `usip bench --model DIR` shows it beside f32).
#[derive(Debug, Args)]
pub struct QuantizeArgs {
    /// Model directory to calibrate (and write int8.json into).
    #[arg(long, env = "USIP_MODEL")]
    pub model: Option<PathBuf>,
    /// KITTI-layout root of simulated scans to calibrate on (keep held-out sequences out).
    #[arg(long)]
    pub data: PathBuf,
    /// Sequences the scans come from, comma separated.
    #[arg(long, value_delimiter = ',', default_value = "00")]
    pub sequences: Vec<String>,
    /// Scans to calibrate on, spread evenly over those sequences.
    #[arg(long, default_value_t = 16)]
    pub clouds: usize,
}

impl QuantizeArgs {
    pub fn run(self) -> anyhow::Result<()> {
        if self.clouds == 0 {
            bail!("--clouds must be at least 1");
        }
        let dir = self.model.clone().unwrap_or_else(default_model_dir);
        let detector = UsipDetector::load_with(&dir, Matmul::F32)
            .with_context(|| format!("loading model {}", dir.display()))?;
        let root = OdometryRoot::open(&self.data)?;
        let mut scans = Vec::new();
        for id in &self.sequences {
            scans.extend(root.sequence(id)?.scans);
        }
        if scans.is_empty() {
            bail!(
                "no scans in sequences {:?} of {}",
                self.sequences,
                self.data.display()
            );
        }
        let n = self.clouds.min(scans.len());
        let clouds = (0..n)
            .map(|i| {
                let path = &scans[i * scans.len() / n];
                cloud::read(path).with_context(|| path.display().to_string())
            })
            .collect::<anyhow::Result<Vec<_>>>()?;
        let ranges = detector.calibrate_int8(&clouds)?;
        let calibration = Int8Calibration {
            format: INT8_FORMAT,
            command: usip::paths::command_line(std::env::args()),
            data: format!(
                "{} (sequences {})",
                self.data.display(),
                self.sequences.join(",")
            ),
            clouds: n,
            weights_sha256: detector.manifest().weights_sha256.clone(),
            ranges,
        };
        calibration
            .write(&dir)
            .with_context(|| format!("writing {}", dir.join(INT8_FILE).display()))?;
        let mut quantised = detector.clone();
        let share = quantised
            .set_precision(usip::detect::Precision::Int8, Some(&calibration))
            .map_err(anyhow::Error::msg)?;
        println!(
            "wrote {} from {n} scans: {} of {} layer inputs ranged; on the calibration scene {:.1}% of the proposals stay within 2 cm of f32",
            dir.join(INT8_FILE).display(),
            calibration.ranges.iter().filter(|r| r.is_some()).count(),
            calibration.ranges.len(),
            100.0 * share.unwrap_or(0.0)
        );
        Ok(())
    }
}
