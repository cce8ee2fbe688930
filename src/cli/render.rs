use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::Args;

use usip::detect::DetectOptions;
use usip::eval::{Panel, detector_by_name, render_birdseye};

/// Draw a bird's-eye PNG of a scan with each detector's keypoints, one panel per detector.
#[derive(Debug, Args)]
pub struct RenderArgs {
    /// Scan to draw (.bin, .pcd or .ply).
    #[arg(long)]
    pub cloud: PathBuf,
    /// Detectors, comma separated: usip, iss, harris3d, sift3d, random, random-raw.
    #[arg(
        long,
        value_delimiter = ',',
        default_value = "iss,harris3d,sift3d,random"
    )]
    pub detectors: Vec<String>,
    /// USIP model file for the usip detector.
    #[arg(long, env = "USIP_MODEL")]
    pub model: Option<PathBuf>,
    /// Keypoints per detector.
    #[arg(long, default_value_t = 128)]
    pub keypoints: usize,
    /// Half-width of the drawn square around the sensor, metres.
    #[arg(long, default_value_t = 40.0)]
    pub range: f32,
    /// Width and height of each panel, pixels.
    #[arg(long, default_value_t = 600)]
    pub panel_size: u32,
    /// Seeds subsampling and the detectors.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// PNG to write.
    #[arg(long, default_value = "birdseye.png")]
    pub out: PathBuf,
}

impl RenderArgs {
    pub fn run(self) -> Result<()> {
        let cloud = usip::cloud::read(&self.cloud)
            .with_context(|| format!("reading {}", self.cloud.display()))?;
        let options = DetectOptions {
            keypoint_count: self.keypoints,
            seed: self.seed,
            ..Default::default()
        };
        let mut panels = Vec::new();
        for name in &self.detectors {
            let detector = detector_by_name(name.trim(), self.model.as_deref())?;
            let found = detector
                .detect(&cloud, &options)
                .with_context(|| format!("{} on {}", detector.name(), self.cloud.display()))?;
            panels.push(Panel {
                title: format!(
                    "{}: {} keypoints ({} found)",
                    detector.name(),
                    found.points.len(),
                    found.proposals
                ),
                keypoints: found.points.iter().map(|k| k.position).collect(),
            });
        }
        render_birdseye(
            &self.out,
            &cloud.points,
            &panels,
            self.range,
            self.panel_size,
        )?;
        eprintln!("wrote {}", self.out.display());
        Ok(())
    }
}
