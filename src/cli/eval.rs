use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};

use usip::classical::ClassicalConfig;
use usip::eval::{DEFAULT_EDGES, EvalConfig, detector_by_name, evaluate_seeds, write_seed_plots};
use usip::kitti::{OdometryRoot, protocol_pairs, read_pairs_file};

/// Measure keypoint repeatability on scan pairs with known poses (paper Eq. 9, Fig. 4-6,
/// Table 4) and write a Markdown table, JSON and PNG/SVG plots.
#[derive(Debug, Args)]
pub struct EvalArgs {
    /// Pairs file: per line `first second fitness rmse` and the 3x4 matrix (row by row) mapping
    /// first-scan points into the second scan's frame; scan paths relative to the file.
    #[arg(
        long,
        env = "USIP_EVAL_PAIRS",
        required_unless_present = "data",
        conflicts_with = "data"
    )]
    pub pairs: Option<PathBuf>,
    /// KITTI odometry root with poses: test pairs by the 3DFeat-Net protocol (one scan every
    /// 10 m of travel; pairs of kept scans less than 10 m apart).
    #[arg(long)]
    pub data: Option<PathBuf>,
    /// Sequences of --data to use (default: all that have poses).
    #[arg(long, value_delimiter = ',')]
    pub sequences: Vec<String>,
    /// Travel between kept scans and the largest pair distance of the protocol, in metres.
    #[arg(long, default_value_t = 10.0)]
    pub spacing: f64,
    /// Detectors to compare, comma separated: usip, iss, harris3d, sift3d, random, random-raw.
    #[arg(
        long,
        env = "USIP_EVAL_DETECTORS",
        value_delimiter = ',',
        default_value = "iss,harris3d,sift3d,random,random-raw"
    )]
    pub detectors: Vec<String>,
    /// USIP model file for the usip detector.
    #[arg(long, env = "USIP_MODEL")]
    pub model: Option<PathBuf>,
    /// The usip detector's network precision, as `usip serve --precision` (int8 reads the model
    /// folder's int8.json, made by `usip quantize`).
    #[arg(long, value_enum, default_value = "f32")]
    pub precision: usip::detect::Precision,
    /// The usip detector's matrix-product kernel, as `usip serve --matmul` (auto: AMX tiles where
    /// the model's check at load passes).
    #[arg(long, env = "USIP_MATMUL", value_enum, default_value_t = usip::inference::Matmul::Auto)]
    pub matmul: usip::inference::Matmul,
    /// Keypoint counts of the repeatability-vs-k sweep.
    #[arg(
        long,
        value_delimiter = ',',
        default_value = "4,8,16,32,64,128,256,512"
    )]
    pub keypoints: Vec<usize>,
    /// A keypoint repeats when the other cloud has one within this many metres.
    #[arg(long, default_value_t = 0.5)]
    pub epsilon: f32,
    /// Standard deviations (m) of the Gaussian noise sweep.
    #[arg(
        long,
        value_delimiter = ',',
        default_value = "0,0.1,0.2,0.3,0.4,0.5,0.6"
    )]
    pub noise: Vec<f32>,
    /// Downsampling factors alpha (N / alpha points kept).
    #[arg(long, value_delimiter = ',', default_value = "1,2,4,8,16")]
    pub downsample: Vec<usize>,
    /// Keypoint count of the noise and downsampling sweeps and of the timing.
    #[arg(long, default_value_t = 128)]
    pub sweep_keypoints: usize,
    /// Seeds the pair yaws, subsampling, noise and detectors (one run; see --seeds).
    #[arg(long, env = "USIP_EVAL_SEED", default_value_t = 0)]
    pub seed: u64,
    /// Several seeds, comma separated (e.g. 0,1,2,3,4): the evaluation runs once per seed and
    /// every figure is reported as the mean over seeds ± the sample standard deviation, with
    /// the min-max; wins over --seed. The timing runs once, with the first seed.
    #[arg(long, value_delimiter = ',')]
    pub seeds: Vec<u64>,
    /// Edges (m) of the pair-distance bins of the breakdown by distance (the translation norm
    /// of the pair's relative pose); bins are [lo, hi), so a pair on an edge counts in the bin
    /// above it [default: 0,1,2,3,4,6,8,10].
    #[arg(long, value_delimiter = ',')]
    pub distance_bins: Vec<f64>,
    /// Evaluate only the first this many pairs.
    #[arg(long)]
    pub max_pairs: Option<usize>,
    /// Time each detector on at most this many distinct clouds.
    #[arg(long, default_value_t = 10)]
    pub timing_clouds: usize,
    /// Output folder for repeatability.md, repeatability.json and the plots.
    #[arg(long, env = "USIP_EVAL_OUT", default_value = "eval-out")]
    pub out: PathBuf,
    /// Evaluate registration (descriptors, matching, RANSAC) instead of repeatability.
    #[arg(long)]
    pub registration: bool,
    #[command(flatten)]
    pub registration_options: super::register::RegistrationEvalArgs,
}

impl EvalArgs {
    fn protocol_pairs(&self, root: &std::path::Path) -> Result<Vec<usip::kitti::ScanPair>> {
        let odometry = OdometryRoot::open(root)?;
        let ids = if self.sequences.is_empty() {
            odometry.sequence_ids()?
        } else {
            self.sequences.clone()
        };
        let mut pairs = Vec::new();
        for (i, id) in ids.iter().enumerate() {
            let seq = odometry.sequence(id)?;
            let Some(poses) = &seq.poses else {
                eprintln!("sequence {id} has no poses; skipped");
                continue;
            };
            pairs.extend(protocol_pairs(
                &seq.scans,
                poses,
                self.spacing,
                self.spacing,
                self.seed ^ i as u64,
            ));
        }
        if pairs.is_empty() {
            anyhow::bail!("no protocol pairs under {}", root.display());
        }
        Ok(pairs)
    }

    /// The detector `name`; usip on `--matmul` at `--precision`.
    fn detector(&self, name: &str) -> Result<Box<dyn usip::detect::Detector>> {
        use usip::detect::{Int8Calibration, Precision, UsipDetector};
        if name != "usip" {
            return Ok(detector_by_name(name, self.model.as_deref())?);
        }
        let dir = self
            .model
            .clone()
            .unwrap_or_else(usip::model::default_model_dir);
        let mut detector = UsipDetector::load_with(&dir, self.matmul)?;
        eprintln!(
            "usip on {:?}: {} layers on AMX tiles",
            self.matmul,
            detector.tiled_layers()
        );
        if self.precision == Precision::F32 {
            return Ok(Box::new(detector));
        }
        let calibration = match self.precision {
            Precision::Int8 => Int8Calibration::read(&dir)?,
            _ => None,
        };
        let share = detector
            .set_precision(self.precision, calibration.as_ref())
            .map_err(anyhow::Error::msg)?;
        eprintln!(
            "usip at {:?}: {} int16 and {} int8 layers{}",
            self.precision,
            detector.int16_layers(),
            detector.int8_layers(),
            share.map_or(String::new(), |s| format!(
                " (calibration scene: {:.1}% within 2 cm of f32)",
                100.0 * s
            ))
        );
        Ok(Box::new(detector))
    }

    pub fn run(self) -> Result<()> {
        let detectors = self
            .detectors
            .iter()
            .map(|n| self.detector(n.trim()))
            .collect::<Result<Vec<_>>>()?;
        let mut pairs = match (&self.pairs, &self.data) {
            (Some(file), _) => read_pairs_file(file, self.seed)?,
            (None, Some(root)) => self.protocol_pairs(root)?,
            (None, None) => anyhow::bail!("give --pairs FILE or --data KITTI_ROOT"),
        };
        if let Some(m) = self.max_pairs {
            pairs.truncate(m);
        }
        if self.registration {
            return self
                .registration_options
                .run(&pairs, &detectors, self.seed, &self.out);
        }
        let seeds = if self.seeds.is_empty() {
            vec![self.seed]
        } else {
            self.seeds.clone()
        };
        let distance_bins = if self.distance_bins.is_empty() {
            DEFAULT_EDGES.to_vec()
        } else {
            self.distance_bins.clone()
        };
        let config = EvalConfig {
            keypoints: self.keypoints,
            epsilon: self.epsilon,
            noise: self.noise,
            downsample: self.downsample,
            sweep_keypoints: self.sweep_keypoints,
            seed: seeds[0],
            classical: ClassicalConfig::default(),
            timing_clouds: self.timing_clouds,
            distance_bins,
        };
        let bar = ProgressBar::new(
            (seeds.len() * pairs.len() * detectors.len() + detectors.len()) as u64,
        );
        bar.set_style(
            ProgressStyle::with_template(
                "{elapsed_precise} [{bar:40}] {pos}/{len} seed x pair x detector, eta {eta}",
            )
            .context("progress template")?
            .progress_chars("=> "),
        );
        let report = evaluate_seeds(&pairs, &detectors, &config, &seeds, &|| bar.inc(1))?;
        bar.finish_and_clear();
        let mut written = report.write_tables(&self.out)?;
        written.extend(write_seed_plots(&report, &self.out)?);
        print!("{}", report.to_markdown());
        for p in written {
            eprintln!("wrote {}", p.display());
        }
        Ok(())
    }
}
