use std::path::PathBuf;
use std::time::Instant;

use anyhow::Context;
use clap::Args;

use usip::bench::sgemm_gflops;
use usip::cloud::{self, PointCloud};
use usip::detect::{DetectOptions, Detector, UsipDetector, select_keypoints};
use usip::eval::median;
use usip::model::FpnConfig;

/// Time each detection stage on a real scan, beside this machine's measured SGEMM throughput.
#[derive(Debug, Args)]
pub struct BenchArgs {
    /// Point cloud to detect on (default: the first real KITTI scan in ../shared).
    #[arg(long)]
    pub cloud: Option<PathBuf>,
    /// Model directory; without it a randomly initialised network of --config is timed.
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// Built-in configuration (paper, small, tiny) when no --model is given.
    #[arg(long, default_value = "paper")]
    pub config: String,
    /// Timed repetitions (after one warm-up).
    #[arg(long, default_value_t = 10)]
    pub repeat: usize,
    /// Also time a batch of this many clouds against as many single calls (0 = skip).
    #[arg(long, default_value_t = 8)]
    pub batch: usize,
    /// Keypoints to select.
    #[arg(long, default_value_t = 128)]
    pub keypoints: usize,
}

impl BenchArgs {
    pub fn run(self) -> anyhow::Result<()> {
        let path = self.cloud.clone().unwrap_or_else(|| {
            PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../shared/data/kitti-real/000000.bin")
        });
        let scan = cloud::read(&path).with_context(|| format!("reading {}", path.display()))?;
        let detector = match &self.model {
            Some(dir) => UsipDetector::load(dir)?,
            None => UsipDetector::random(
                FpnConfig::by_name(&self.config)
                    .with_context(|| format!("unknown config {}", self.config))?,
                1,
            ),
        };
        let config = detector.config().clone();
        let options = DetectOptions {
            keypoint_count: self.keypoints.min(config.nodes),
            ..Default::default()
        };
        println!(
            "cloud {} ({} points) -> {} points, {} nodes, K {}, config {}, {} threads",
            path.display(),
            scan.len(),
            config.points,
            config.nodes,
            config.knn,
            config.name,
            rayon::current_num_threads()
        );

        let mut stages: [Vec<f64>; 7] = Default::default();
        for i in 0..=self.repeat {
            let t = Instant::now();
            let (prepared, timings) = detector.prepare(
                &scan,
                &DetectOptions {
                    seed: i as u64,
                    ..options
                },
            )?;
            let t_net = Instant::now();
            let proposals = detector.propose(&[&prepared])?.pop().unwrap();
            let network = t_net.elapsed().as_secs_f64();
            let t_sel = Instant::now();
            let kps = select_keypoints(proposals, &options);
            let select = t_sel.elapsed().as_secs_f64();
            let total = t.elapsed().as_secs_f64();
            assert_eq!(kps.len(), options.keypoint_count);
            if i > 0 {
                let v = [
                    timings.preprocess,
                    timings.normals,
                    timings.sampling,
                    timings.grouping,
                    network,
                    select,
                    total,
                ];
                for (s, x) in stages.iter_mut().zip(v) {
                    s.push(x);
                }
            }
        }
        let med: Vec<f64> = stages
            .iter()
            .map(|s| median(s).unwrap_or(f64::NAN))
            .collect();
        let flops = 2.0 * config.macs() as f64;
        let sgemm = sgemm_gflops(2048, 2048, 2048, 3);
        let sgemm_layer = sgemm_gflops(config.points, 128, 128, 5);
        let bound = flops / (sgemm * 1e9);
        println!("\n| stage | median ms |\n|---|---|");
        for (name, v) in [
            "preprocess (voxel + subsample)",
            "normals",
            "FPS",
            "grouping + kNN",
            "network",
            "selection",
            "end to end",
        ]
        .iter()
        .zip(&med)
        {
            println!("| {name} | {:.2} |", v * 1e3);
        }
        println!(
            "\nnetwork: {:.2} GFLOP a cloud, {:.1} GFLOPS achieved\nSGEMM (gemm crate, all threads): {:.1} GFLOPS at 2048^3, {:.1} GFLOPS at {}x128x128",
            flops / 1e9,
            flops / med[4] / 1e9,
            sgemm,
            sgemm_layer,
            config.points
        );
        println!(
            "bound (network FLOPs / SGEMM): {:.1} ms; end to end / bound = {:.2}x (goal 1.5x)",
            bound * 1e3,
            med[6] / bound
        );

        if self.batch > 1 {
            let clouds: Vec<PointCloud> = vec![scan.clone(); self.batch];
            let refs: Vec<&PointCloud> = clouds.iter().collect();
            let opts: Vec<DetectOptions> = (0..self.batch)
                .map(|i| DetectOptions {
                    seed: i as u64,
                    ..options
                })
                .collect();
            detector.detect_batch(&refs, &opts);
            let (mut single, mut batched) = (Vec::new(), Vec::new());
            for _ in 0..3 {
                let t = Instant::now();
                for (c, o) in refs.iter().zip(&opts) {
                    detector.detect(c, o)?;
                }
                single.push(t.elapsed().as_secs_f64());
                let t = Instant::now();
                for r in detector.detect_batch(&refs, &opts) {
                    r?;
                }
                batched.push(t.elapsed().as_secs_f64());
            }
            let (s, b) = (
                median(&single).unwrap_or(f64::NAN),
                median(&batched).unwrap_or(f64::NAN),
            );
            println!(
                "\nbatch of {}: {:.1} clouds/s batched vs {:.1} clouds/s as single calls ({:.2}x)",
                self.batch,
                self.batch as f64 / b,
                self.batch as f64 / s,
                s / b
            );
        }
        if let Some(mb) = peak_rss_mb() {
            println!("peak RSS: {mb:.0} MB");
        }
        Ok(())
    }
}

/// Peak resident memory of this process in MB, from /proc (Linux).
pub fn peak_rss_mb() -> Option<f64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kb: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb / 1024.0)
}
