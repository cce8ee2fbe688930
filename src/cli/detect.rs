use std::io::Write;
use std::path::{Path, PathBuf};

use anyhow::{Context, bail};
use clap::{Args, ValueEnum};

use usip::cloud::{self, PointCloud};
use usip::detect::{DetectOptions, Detector, Keypoints, UsipDetector};
use usip::inference::Matmul;
use usip::model::default_model_dir;
use usip::register::DescriptorKind;
use usip::serve::json;

/// Detect keypoints in point cloud files (.bin, .pcd, .ply).
#[derive(Debug, Args)]
pub struct DetectArgs {
    /// Point cloud files.
    #[arg(required = true)]
    pub files: Vec<PathBuf>,
    /// Model directory (manifest.json + weights.bpk); defaults to the shipped model.
    #[arg(long, env = "USIP_MODEL")]
    pub model: Option<PathBuf>,
    /// Matrix-product kernel: auto runs on AMX tiles where the CPU has them and a check at load
    /// finds this model's proposals on them within 2 mm of f32's; f32 and tiles force one or the other.
    #[arg(long, env = "USIP_MATMUL", value_enum, default_value_t = Matmul::Auto)]
    pub matmul: Matmul,
    /// Keypoints to return per cloud (1..=M).
    #[arg(long, default_value_t = 128)]
    pub keypoints: usize,
    /// Keep only keypoints whose sigma is below this.
    #[arg(long)]
    pub sigma_threshold: Option<f32>,
    /// Non-maximum suppression radius in metres (0 = off).
    #[arg(long, default_value_t = 0.0)]
    pub nms_radius: f32,
    /// Seed for subsampling and FPS.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// A descriptor at every keypoint (written in the JSON output).
    #[arg(long, value_enum)]
    pub descriptor: Option<DescriptorKind>,
    /// The descriptor's support radius in metres (default 1.5).
    #[arg(long)]
    pub descriptor_radius: Option<f32>,
    /// The sensor's position x,y,z in the clouds' frame, which normals face; default a PCD's
    /// VIEWPOINT, else the origin.
    #[arg(long, value_parser = parse_viewpoint)]
    pub viewpoint: Option<[f32; 3]>,
    /// Output format.
    #[arg(long, value_enum, default_value_t = OutputFormat::Json)]
    pub format: OutputFormat,
    /// Write one file per input here (NAME.keypoints.EXT) instead of printing to stdout.
    #[arg(long)]
    pub out: Option<PathBuf>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum OutputFormat {
    Json,
    Csv,
    Ply,
}

impl DetectArgs {
    pub fn run(self) -> anyhow::Result<()> {
        let dir = self.model.clone().unwrap_or_else(default_model_dir);
        let detector = UsipDetector::load_with(&dir, self.matmul)
            .with_context(|| format!("loading model {}", dir.display()))?;
        let options = DetectOptions {
            keypoint_count: self.keypoints,
            sigma_threshold: self.sigma_threshold,
            nms_radius: self.nms_radius,
            seed: self.seed,
            descriptor: self.descriptor,
            descriptor_radius: self.descriptor_radius,
            viewpoint: self.viewpoint,
        };
        options.validate(detector.max_keypoints())?;
        if let Some(out) = &self.out {
            std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
        }
        let mut failed = 0;
        for file in &self.files {
            let result = file_viewpoint(file).and_then(|viewpoint| {
                let options = DetectOptions {
                    viewpoint: options.viewpoint.or(viewpoint),
                    ..options
                };
                let c = cloud::read(file)?;
                Ok(detector.detect(&c, &options)?)
            });
            match result {
                Ok(kps) => self.emit(file, &kps, &detector.manifest().version)?,
                Err(e) => {
                    failed += 1;
                    eprintln!("{}: {e:#}", file.display());
                }
            }
        }
        if failed > 0 {
            bail!("{failed} of {} files failed", self.files.len());
        }
        Ok(())
    }

    fn emit(&self, file: &Path, kps: &Keypoints, model_version: &str) -> anyhow::Result<()> {
        let bytes = encode(file, kps, model_version, self.format)?;
        match &self.out {
            Some(dir) => {
                let stem = file.file_stem().unwrap_or_default().to_string_lossy();
                let ext = match self.format {
                    OutputFormat::Json => "json",
                    OutputFormat::Csv => "csv",
                    OutputFormat::Ply => "ply",
                };
                let path = dir.join(format!("{stem}.keypoints.{ext}"));
                std::fs::write(&path, bytes).with_context(|| format!("writing {}", path.display()))
            }
            None => Ok(std::io::stdout().write_all(&bytes)?),
        }
    }
}

/// A PCD file's VIEWPOINT position; other formats name none.
fn file_viewpoint(file: &Path) -> anyhow::Result<Option<[f32; 3]>> {
    if !matches!(
        cloud::CloudFormat::from_path(file),
        Ok(cloud::CloudFormat::Pcd)
    ) {
        return Ok(None);
    }
    let bytes = std::fs::read(file).with_context(|| format!("reading {}", file.display()))?;
    Ok(cloud::pcd::viewpoint(&bytes)?)
}

fn parse_viewpoint(text: &str) -> Result<[f32; 3], String> {
    let v: Vec<f32> = text
        .split(',')
        .map(|p| p.trim().parse::<f32>())
        .collect::<Result<_, _>>()
        .map_err(|e| format!("{text:?}: {e}"))?;
    match v.as_slice() {
        [x, y, z] if v.iter().all(|c| c.is_finite()) => Ok([*x, *y, *z]),
        _ => Err(format!("{text:?}: expected three finite numbers x,y,z")),
    }
}

fn encode(
    file: &Path,
    kps: &Keypoints,
    model_version: &str,
    format: OutputFormat,
) -> anyhow::Result<Vec<u8>> {
    Ok(match format {
        OutputFormat::Json => {
            // The HTTP API's schema, so one parser reads both; the file is the id.
            let body = json::DetectResponse::from_keypoints(
                Some(file.display().to_string()),
                kps,
                0.0,
                model_version,
            );
            let mut v = serde_json::to_vec(&body)?;
            v.push(b'\n');
            v
        }
        OutputFormat::Csv => {
            let mut s = String::from("x,y,z,sigma\n");
            for k in &kps.points {
                s += &format!(
                    "{},{},{},{}\n",
                    k.position[0], k.position[1], k.position[2], k.sigma
                );
            }
            s.into_bytes()
        }
        OutputFormat::Ply => {
            // sigma travels as the intensity property, so any PLY viewer can colour by it
            let cloud = PointCloud::with_intensity(
                kps.points.iter().map(|k| k.position).collect(),
                kps.points.iter().map(|k| k.sigma).collect(),
            )?;
            cloud::ply::to_bytes(&cloud, cloud::ply::PlyEncoding::Ascii)
        }
    })
}
