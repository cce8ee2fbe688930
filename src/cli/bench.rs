use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

use anyhow::Context;
use clap::Args;
use rand::SeedableRng;
use rand_pcg::Pcg64Mcg;

use usip::affinity::Pinning;
use usip::bench::sgemm_gflops;
use usip::bench::tile_peak_gflops;
use usip::classical::ClassicalConfig;
use usip::cloud::{self, PointCloud};
use usip::detect::{
    DetectOptions, Detector, Precision, StageTimings, UsipDetector, select_keypoints,
};
use usip::eval::{detector_by_name, median};
use usip::inference::{Matmul, tiles_available};
use usip::model::FpnConfig;

use super::proc_stats::rss_mib;
use super::wire::bin_files;

/// Time each detection stage on real scans beside this machine's measured SGEMM throughput, the
/// classical detectors and Open3D's ISS, all in one run on the same scans.
#[derive(Debug, Args)]
pub struct BenchArgs {
    /// Point clouds to detect on (default: the real KITTI scans in ../shared/data/kitti-real).
    #[arg(long = "cloud")]
    pub clouds: Vec<PathBuf>,
    /// Model directory; without it a randomly initialised network of --config is timed.
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// Built-in configuration (paper, small, tiny) when no --model is given.
    #[arg(long, default_value = "paper")]
    pub config: String,
    /// Timed repetitions a scan (after one warm-up).
    #[arg(long, default_value_t = 5)]
    pub repeat: usize,
    /// Also time a batch of this many clouds against as many single calls (0 = skip).
    #[arg(long, default_value_t = 8)]
    pub batch: usize,
    /// Keypoints to select.
    #[arg(long, default_value_t = 128)]
    pub keypoints: usize,
    /// Python with open3d for the Open3D ISS comparison (tests/python/setup-open3d.sh makes one).
    #[arg(long, env = "USIP_PYTHON")]
    pub python: Option<PathBuf>,
    /// Skip the classical detectors and Open3D.
    #[arg(long)]
    pub network_only: bool,
    /// Matrix-product kernel of the timed detector (auto, f32, tiles); with tiles in use, the
    /// network is also timed in f32 on the same weights.
    #[arg(long, env = "USIP_MATMUL", value_enum, default_value_t = Matmul::Auto)]
    pub matmul: Matmul,
    /// Network precision of the timed detector, as `usip serve --precision` (int8 reads the
    /// model folder's int8.json); int16 is also timed beside f32 on the raw scans whatever this is.
    #[arg(long, env = "USIP_PRECISION", value_enum, default_value_t = Precision::F32)]
    pub precision: Precision,
    /// Pin the compute threads to distinct CPUs, as `usip serve --pin-compute-threads` (auto:
    /// where there is a thread for every allowed CPU, as in this bench's pool).
    #[arg(long, env = "USIP_PIN_COMPUTE_THREADS", value_enum, default_value_t = Pinning::Auto)]
    pub pin_compute_threads: Pinning,
}

/// Median seconds of each USIP stage over all scans and repetitions.
#[derive(Debug, Default)]
struct StageSamples {
    preprocess: Vec<f64>,
    normals: Vec<f64>,
    fps: Vec<f64>,
    grouping: Vec<f64>,
    network: Vec<f64>,
    network_f32: Vec<f64>,
    reference: Vec<f64>,
    select: Vec<f64>,
    total: Vec<f64>,
}

impl StageSamples {
    /// The stages before the network, as one detection timed them.
    fn push_preparation(&mut self, timings: &StageTimings) {
        self.preprocess.push(timings.preprocess);
        self.normals.push(timings.normals);
        self.fps.push(timings.sampling);
        self.grouping.push(timings.grouping);
    }

    fn extend(&mut self, other: StageSamples) {
        self.preprocess.extend(other.preprocess);
        self.normals.extend(other.normals);
        self.fps.extend(other.fps);
        self.grouping.extend(other.grouping);
        self.network.extend(other.network);
        self.network_f32.extend(other.network_f32);
        self.reference.extend(other.reference);
        self.select.extend(other.select);
        self.total.extend(other.total);
    }
}

/// SGEMM GFLOPS at 2048^3 and at the FPN's two main layer shapes.
fn sgemm_roof(config: &FpnConfig) -> [f64; 3] {
    [
        sgemm_gflops(2048, 2048, 2048, 3),
        sgemm_gflops(config.points, 128, 128, 5),
        sgemm_gflops(config.nodes * config.knn, 256, 256, 5),
    ]
}

impl BenchArgs {
    pub fn run(self) -> anyhow::Result<()> {
        let cpus = usip::affinity::allowed_cpus();
        let threads = std::thread::available_parallelism().map_or(1, |n| n.get());
        let pinned = self.pin_compute_threads.pins(threads, &cpus);
        if pinned {
            rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .start_handler(move |i| {
                    if let Err(e) = usip::affinity::pin_current_thread(&cpus, i) {
                        eprintln!("cannot pin compute thread {i}: {e}");
                    }
                })
                .build_global()
                .context("the compute pool had already started")?;
        }
        let paths = if self.clouds.is_empty() {
            real_scans()?
        } else {
            self.clouds.clone()
        };
        let raw: Vec<PointCloud> = paths
            .iter()
            .map(|p| cloud::read(p).with_context(|| format!("reading {}", p.display())))
            .collect::<anyhow::Result<_>>()?;
        // Every detector gets the same input: each scan reduced as the paper does (0.2 m voxel
        // grid, then 16,384 points).
        let reduction = ClassicalConfig::default();
        let reduced: Vec<PointCloud> = raw
            .iter()
            .enumerate()
            .map(|(i, c)| {
                PointCloud::new(reduction.prepare(c, &mut Pcg64Mcg::seed_from_u64(i as u64)))
            })
            .collect();
        let mut detector = match &self.model {
            Some(dir) => UsipDetector::load_with(dir, self.matmul)?,
            None => UsipDetector::random_with(
                FpnConfig::by_name(&self.config)
                    .with_context(|| format!("unknown config {}", self.config))?,
                1,
                self.matmul,
            ),
        };
        let calibration = match (&self.model, self.precision) {
            (Some(dir), Precision::Int8) => usip::detect::Int8Calibration::read(dir)?,
            _ => None,
        };
        let share = detector
            .set_precision(self.precision, calibration.as_ref())
            .map_err(anyhow::Error::msg)?;
        if self.precision != Precision::F32 {
            println!(
                "precision {:?}: {} int16 and {} int8 layers{}",
                self.precision,
                detector.int16_layers(),
                detector.int8_layers(),
                share.map_or(String::new(), |s| format!(
                    " (calibration scene: {:.1}% of the proposals within 2 cm of f32's)",
                    100.0 * s
                ))
            );
        }
        // The same weights in f32, to time the network both ways.
        let f32_twin = (detector.tiled_layers() > 0).then(|| {
            let mut twin = detector.clone();
            twin.set_matmul(Matmul::F32);
            twin
        });
        let config = detector.config().clone();
        let options = DetectOptions {
            keypoint_count: self.keypoints.min(config.nodes),
            ..Default::default()
        };
        println!("CPU: {}", usip::bench::cpu::describe());
        println!(
            "{} scans reduced to {} points (0.2 m voxel + subsample); network config {} ({} points, {} nodes, K {}); {} threads{}",
            raw.len(),
            reduction.n_points,
            config.name,
            config.points,
            config.nodes,
            config.knn,
            rayon::current_num_threads(),
            if pinned {
                ", each pinned to its own CPU"
            } else {
                ", unpinned"
            }
        );

        // The machine's own limit, measured before each scan (a virtual machine's speed drifts over seconds):
        // the best of the square and the FPN's shapes. Each scan is held to its own bound.
        let med = |v: &[f64]| median(v).unwrap_or(f64::NAN);
        let mut s = StageSamples::default();
        let (mut roofs, mut best, mut ratios) = (Vec::new(), Vec::new(), Vec::new());
        let flops = 2.0 * config.dense_macs() as f64;
        let work = 2.0 * config.macs() as f64;
        for cloud in &reduced {
            let roof = sgemm_roof(&config);
            let scan = self.time_usip(
                &detector,
                f32_twin.as_ref(),
                std::slice::from_ref(cloud),
                &options,
            )?;
            let top = roof.iter().cloned().fold(0.0, f64::max);
            let bound = flops / (top * 1e9);
            ratios.push([med(&scan.total) / bound, med(&scan.network) / bound]);
            roofs.push(roof);
            best.push(top);
            s.extend(scan);
        }
        let raw_s = self.time_raw(&detector, &raw, &options)?;
        let roof = med(&best);
        // Median over scans of ratio `i` (0 end to end, 1 network), scaled to another FLOP count.
        let ratio =
            |i: usize, scale: f64| med(&ratios.iter().map(|r| r[i] * scale).collect::<Vec<_>>());
        let bound = flops / (roof * 1e9);
        println!("\n| stage | median ms |\n|---|---|");
        for (name, v) in [
            ("preprocess (voxel + subsample)", &s.preprocess),
            ("normals (beside FPS and grouping)", &s.normals),
            ("FPS", &s.fps),
            ("grouping + kNN + features", &s.grouping),
            ("network (folded CPU path)", &s.network),
            ("network, f32 FMA (same weights)", &s.network_f32),
            ("selection", &s.select),
            ("end to end", &s.total),
            ("network, burn reference forward", &s.reference),
        ] {
            if !v.is_empty() {
                println!("| {name} | {:.2} |", med(v) * 1e3);
            }
        }
        println!(
            "\nmatrix products: {}",
            describe_matmul(&detector, self.matmul, work, med(&s.network))
        );
        println!(
            "\nnetwork: {:.2} GFLOP a cloud as the paper's network computes it ({:.2} GFLOP after the exact per-node factoring, the work this path does); {:.1} GFLOPS folded path, {:.1} GFLOPS burn forward (paper FLOPs / time)",
            flops / 1e9,
            work / 1e9,
            flops / med(&s.network) / 1e9,
            flops / med(&s.reference) / 1e9
        );
        let column = |i: usize| med(&roofs.iter().map(|r| r[i]).collect::<Vec<_>>());
        println!(
            "SGEMM (gemm crate, all threads, measured before each scan, median): {:.1} GFLOPS at 2048^3, {:.1} at {}x128x128, {:.1} at {}x256x256; best shape {:.1} (range {:.1}-{:.1})",
            column(0),
            column(1),
            config.points,
            column(2),
            config.nodes * config.knn,
            roof,
            best.iter().cloned().fold(f64::INFINITY, f64::min),
            best.iter().cloned().fold(0.0, f64::max),
        );
        println!(
            "bound (network FLOPs / SGEMM): {:.1} ms; end to end / bound = {:.2}x (goal 1.5x); network / bound = {:.2}x; each scan against its own SGEMM, median over scans",
            bound * 1e3,
            ratio(0, 1.0),
            ratio(1, 1.0),
        );
        println!(
            "against the factored work ({:.2} GFLOP): end to end / bound = {:.2}x; network / bound = {:.2}x",
            work / 1e9,
            ratio(0, flops / work),
            ratio(1, flops / work),
        );
        println!(
            "end to end on the raw scans ({:.0} points on average): {:.2} ms (voxel + subsample {:.2}, normals {:.2} beside FPS {:.2} and grouping {:.2}, network {:.2})",
            raw.iter().map(|c| c.len()).sum::<usize>() as f64 / raw.len() as f64,
            med(&raw_s.total) * 1e3,
            med(&raw_s.preprocess) * 1e3,
            med(&raw_s.normals) * 1e3,
            med(&raw_s.fps) * 1e3,
            med(&raw_s.grouping) * 1e3,
            med(&raw_s.network) * 1e3,
        );

        if let Some(learned) = detector.learned_descriptor() {
            time_descriptors(&detector, learned, &raw, self.repeat)?;
        }
        time_quantised(&detector, Precision::Int16, None, &raw, self.repeat, work)?;
        if let Some(dir) = &self.model
            && let Some(calibration) = usip::detect::Int8Calibration::read(dir)?
        {
            time_quantised(
                &detector,
                Precision::Int8,
                Some(&calibration),
                &raw,
                self.repeat,
                work,
            )?;
        }
        if !self.network_only {
            self.compare(&detector, &reduced, &options, med(&s.total))?;
        }
        if self.batch > 1 {
            self.time_batch(&detector, &raw, &options)?;
        }
        Ok(())
    }

    fn time_usip(
        &self,
        detector: &UsipDetector,
        f32_twin: Option<&UsipDetector>,
        clouds: &[PointCloud],
        options: &DetectOptions,
    ) -> anyhow::Result<StageSamples> {
        let mut s = StageSamples::default();
        for cloud in clouds {
            for i in 0..=self.repeat {
                let o = DetectOptions {
                    seed: i as u64,
                    ..*options
                };
                let t = Instant::now();
                let (prepared, timings) = detector.prepare(cloud, &o)?;
                let t_net = Instant::now();
                let proposals = detector.propose(&[&prepared])?.pop().unwrap();
                let network = t_net.elapsed().as_secs_f64();
                let t_sel = Instant::now();
                let kps = select_keypoints(proposals, &o);
                let select = t_sel.elapsed().as_secs_f64();
                let total = t.elapsed().as_secs_f64();
                anyhow::ensure!(kps.len() == o.keypoint_count, "too few keypoints");
                if i == 0 {
                    continue;
                }
                if let Some(twin) = f32_twin {
                    let t = Instant::now();
                    twin.propose(&[&prepared])?;
                    s.network_f32.push(t.elapsed().as_secs_f64());
                }
                // The reference forward every other repetition: it is slow and only a comparison.
                if i % 2 == 1 {
                    let t_ref = Instant::now();
                    detector.propose_reference(&[&prepared])?;
                    s.reference.push(t_ref.elapsed().as_secs_f64());
                }
                s.push_preparation(&timings);
                s.network.push(network);
                s.select.push(select);
                s.total.push(total);
            }
        }
        Ok(s)
    }

    /// Whole detections of the raw scans, as the server runs them, with their stages.
    fn time_raw(
        &self,
        detector: &UsipDetector,
        clouds: &[PointCloud],
        options: &DetectOptions,
    ) -> anyhow::Result<StageSamples> {
        let mut s = StageSamples::default();
        for cloud in clouds {
            detector.detect(cloud, options)?;
            for _ in 0..self.repeat.div_ceil(2) {
                let t = Instant::now();
                let timings = detector.detect(cloud, options)?.timings;
                s.total.push(t.elapsed().as_secs_f64());
                s.push_preparation(&timings);
                s.network.push(timings.network);
                s.select.push(timings.select);
            }
        }
        Ok(s)
    }

    /// Our classical detectors and Open3D's ISS on the same reduced scans.
    fn compare(
        &self,
        detector: &UsipDetector,
        reduced: &[PointCloud],
        options: &DetectOptions,
        usip_total: f64,
    ) -> anyhow::Result<()> {
        println!(
            "\n| detector (same reduced scans) | median ms a scan | USIP speed-up |\n|---|---|---|"
        );
        println!("| usip (end to end) | {:.1} | 1.00x |", usip_total * 1e3);
        for name in ["iss", "harris3d", "sift3d"] {
            let d = detector_by_name(name, None)?;
            let options = DetectOptions {
                keypoint_count: self.keypoints,
                ..Default::default()
            };
            let mut times = Vec::new();
            for c in reduced {
                d.detect(c, &options)?;
                for _ in 0..self.repeat.div_ceil(2) {
                    let t = Instant::now();
                    d.detect(c, &options)?;
                    times.push(t.elapsed().as_secs_f64());
                }
            }
            let m = median(&times).unwrap_or(f64::NAN);
            println!(
                "| {name} (ours) | {:.1} | {:.2}x |",
                m * 1e3,
                m / usip_total
            );
        }
        match self.paired_open3d(detector, reduced, options) {
            Ok(p) => {
                println!(
                    "| Open3D ISS (compute_iss_keypoints, detection only) | {:.1} | {:.2}x (goal 3x) |",
                    p.open3d * 1e3,
                    p.ratio
                );
                println!(
                    "\nOpen3D paired: {} rounds over the scans, each scan's usip end to end then its Open3D ISS; \
                     usip {:.1} ms, Open3D {:.1} ms (medians); Open3D / usip per pair: median {:.2}x, range {:.2}-{:.2}x (goal 3x)",
                    p.rounds,
                    p.usip * 1e3,
                    p.open3d * 1e3,
                    p.ratio,
                    p.ratio_range[0],
                    p.ratio_range[1]
                );
                let [pre, normals, nodes, network] = p.stages.map(|s| s * 1e3);
                println!(
                    "usip's stages in the pairs (medians, after Open3D): preprocess {pre:.2} ms, normals {normals:.2}, \
                     FPS + grouping {nodes:.2}, network {network:.2}"
                );
                print_idle_memory();
            }
            Err(e) => println!("| Open3D ISS | unavailable: {e:#} | |"),
        }
        Ok(())
    }

    /// usip and Open3D's ISS alternating scan by scan, so a drift of the machine's speed (20-50%
    /// within a minute) reaches both sides of each pair's ratio alike.
    fn paired_open3d(
        &self,
        detector: &UsipDetector,
        reduced: &[PointCloud],
        options: &DetectOptions,
    ) -> anyhow::Result<Paired> {
        let mut open3d = Open3dTimer::start(self.python.as_deref(), reduced)?;
        let rounds = self.repeat.max(3);
        let (mut usip_all, mut open3d_all, mut ratios) = (Vec::new(), Vec::new(), Vec::new());
        let mut stages: [Vec<f64>; 4] = Default::default();
        for _ in 0..rounds {
            for (i, cloud) in reduced.iter().enumerate() {
                std::thread::sleep(SETTLE);
                let t = Instant::now();
                let timings = detector.detect(cloud, options)?.timings;
                let usip = t.elapsed().as_secs_f64();
                for (all, v) in stages.iter_mut().zip([
                    timings.preprocess,
                    timings.normals,
                    timings.sampling + timings.grouping,
                    timings.network,
                ]) {
                    all.push(v);
                }
                std::thread::sleep(SETTLE);
                let theirs = open3d.time(i)?;
                ratios.push(theirs / usip);
                usip_all.push(usip);
                open3d_all.push(theirs);
            }
        }
        let lo = ratios.iter().copied().fold(f64::INFINITY, f64::min);
        let hi = ratios.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        Ok(Paired {
            rounds,
            usip: median(&usip_all).unwrap_or(f64::NAN),
            open3d: median(&open3d_all).unwrap_or(f64::NAN),
            ratio: median(&ratios).unwrap_or(f64::NAN),
            ratio_range: [lo, hi],
            stages: stages.map(|v| median(&v).unwrap_or(f64::NAN)),
        })
    }

    fn time_batch(
        &self,
        detector: &UsipDetector,
        raw: &[PointCloud],
        options: &DetectOptions,
    ) -> anyhow::Result<()> {
        let clouds: Vec<&PointCloud> = (0..self.batch).map(|i| &raw[i % raw.len()]).collect();
        let opts: Vec<DetectOptions> = (0..self.batch)
            .map(|i| DetectOptions {
                seed: i as u64,
                ..*options
            })
            .collect();
        detector.detect_batch(&clouds, &opts);
        let (mut single, mut batched) = (Vec::new(), Vec::new());
        let baseline_rss = reset_peak_rss();
        // Batches and runs of single calls alternate, so the machine's drift reaches both alike.
        for _ in 0..5 {
            let t = Instant::now();
            for r in detector.detect_batch(&clouds, &opts) {
                r?;
            }
            batched.push(t.elapsed().as_secs_f64());
            let t = Instant::now();
            for (c, o) in clouds.iter().zip(&opts) {
                detector.detect(c, o)?;
            }
            single.push(t.elapsed().as_secs_f64());
        }
        // The kernel's high-water mark since the reset: a batch's, as single calls hold less.
        let peak = peak_rss_mb();
        let (s, b) = (
            median(&single).unwrap_or(f64::NAN),
            median(&batched).unwrap_or(f64::NAN),
        );
        let ratios: Vec<f64> = single.iter().zip(&batched).map(|(s, b)| s / b).collect();
        let lo = ratios.iter().copied().fold(f64::INFINITY, f64::min);
        println!(
            "\nbatch of {} raw scans: {:.1} clouds/s batched vs {:.1} clouds/s as single calls ({:.2}x; \
             per alternation median {:.2}x, lowest {lo:.2}x)",
            self.batch,
            self.batch as f64 / b,
            self.batch as f64 / s,
            s / b,
            median(&ratios).unwrap_or(f64::NAN)
        );
        if let (Some(before), Some(peak)) = (baseline_rss, peak) {
            println!(
                "peak RSS while detecting batches of {}: {peak:.0} MB (before: {before:.0} MB; goal < 500 MB)",
                self.batch
            );
        }
        Ok(())
    }
}

/// Which kernel the timed network used and, for AMX tiles, their measured peak beside the
/// network's achieved rate.
fn describe_matmul(detector: &UsipDetector, matmul: Matmul, work: f64, network: f64) -> String {
    let check = match detector.tile_shift() {
        Some(s) => format!(
            "on the calibration scene the tiles move proposals at most {:.2} mm and sigmas {:.1e} from f32's, tolerance {:.0} mm and {:.0e}",
            s.moved * 1e3,
            s.sigma,
            usip::detect::TILE_MOVE * 1e3,
            usip::detect::TILE_SIGMA
        ),
        None if !tiles_available() => "no AMX tiles on this CPU".into(),
        None if matmul == Matmul::F32 => "forced by --matmul f32".into(),
        None if detector.tiled_layers() > 0 => "forced by --matmul tiles, unchecked".into(),
        None => "no layer is wide enough for the tiles".into(),
    };
    if detector.tiled_layers() == 0 {
        return format!("f32 FMA (gemm crate) on every layer ({check})");
    }
    let peak = tile_peak_gflops();
    format!(
        "AMX tiles on {} layers, three bf16 products per f32 product ({check}); tile peak {:.0} bf16 GFLOPS on all threads, so {:.0} f32-equivalent; the network's factored work runs at {:.0} ({:.0}% of that)",
        detector.tiled_layers(),
        peak,
        peak / 3.0,
        work / network / 1e9,
        100.0 * work / network / 1e9 / (peak / 3.0)
    )
}

/// The real KITTI scans beside the repository, in name order.
fn real_scans() -> anyhow::Result<Vec<PathBuf>> {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data/kitti-real");
    bin_files(&dir).context("no --cloud given")
}

/// Pause before each side of a pair: worker threads spin a while after their work (OpenMP's
/// and TBB's in Open3D, rayon's here), and would otherwise slow the other side's timing.
const SETTLE: std::time::Duration = std::time::Duration::from_millis(300);

/// What the pairs' pause does to this machine's memory, measured in the same run: the pairs
/// time usip after it, the warm table without.
fn print_idle_memory() {
    let [small, large] =
        [2usize << 20, 64 << 20].map(|bytes| usip::bench::idle_memory(bytes, SETTLE, 8));
    let us = |s: f64| s * 1e6;
    println!(
        "memory after the pairs' {} ms pause (medians of 8, alternated): reading a 2 MiB buffer read just before took {:.0} us \
         against {:.0} us without the pause ({:.1}x); 64 MiB {:.0} against {:.0} us ({:.1}x)",
        SETTLE.as_millis(),
        us(small.after_pause),
        us(small.warm),
        small.after_pause / small.warm,
        us(large.after_pause),
        us(large.warm),
        large.after_pause / large.warm
    );
}

/// The paired timings' medians and per-pair ratios.
struct Paired {
    rounds: usize,
    usip: f64,
    open3d: f64,
    /// Median over the pairs (a scan's usip time, then its Open3D time) of their ratio.
    ratio: f64,
    ratio_range: [f64; 2],
    /// Medians of usip's stages in the pairs (preprocess, normals, FPS and grouping, network):
    /// each call comes after Open3D has had the caches.
    stages: [f64; 4],
}

/// tests/python/iss_open3d_timing.py: the scans loaded and warmed up once, then one timed
/// detection of a scan on each request.
struct Open3dTimer {
    child: std::process::Child,
    lines: std::io::Lines<std::io::BufReader<std::process::ChildStdout>>,
    /// Keeps the scans' files until the script has read them.
    _dir: tempfile::TempDir,
}

impl Open3dTimer {
    fn start(python: Option<&Path>, clouds: &[PointCloud]) -> anyhow::Result<Self> {
        use std::io::BufRead;
        let python = python.map_or_else(default_python, Path::to_path_buf);
        let dir = tempfile::tempdir()?;
        let mut files = Vec::new();
        for (i, c) in clouds.iter().enumerate() {
            let path = dir.path().join(format!("{i}.xyz"));
            let text: String = c
                .points
                .iter()
                .map(|p| format!("{} {} {}\n", p[0], p[1], p[2]))
                .collect();
            std::fs::write(&path, text)?;
            files.push(path);
        }
        let script =
            Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/python/iss_open3d_timing.py");
        let mut child = Command::new(&python)
            .arg(&script)
            .args(&files)
            .stdin(std::process::Stdio::piped())
            .stdout(std::process::Stdio::piped())
            .stderr(std::process::Stdio::piped())
            .spawn()
            .with_context(|| format!("running {}", python.display()))?;
        let stdout = child.stdout.take().context("the script's stdout")?;
        let mut lines = std::io::BufReader::new(stdout).lines();
        match lines.next() {
            Some(Ok(l)) if l == "ready" => Ok(Self {
                child,
                lines,
                _dir: dir,
            }),
            _ => {
                let out = child.wait_with_output()?;
                anyhow::bail!(
                    "{} {}: {} (tests/python/setup-open3d.sh sets Open3D up)",
                    python.display(),
                    script.display(),
                    String::from_utf8_lossy(&out.stderr)
                        .lines()
                        .last()
                        .unwrap_or("no output")
                )
            }
        }
    }

    /// Seconds of one Open3D detection of scan `i`.
    fn time(&mut self, i: usize) -> anyhow::Result<f64> {
        use std::io::Write;
        let stdin = self.child.stdin.as_mut().context("the script's stdin")?;
        writeln!(stdin, "{i}")?;
        stdin.flush()?;
        let line = self
            .lines
            .next()
            .context("the Open3D script ended early")??;
        line.trim()
            .parse::<f64>()
            .with_context(|| format!("unexpected line {line:?}"))
    }
}

impl Drop for Open3dTimer {
    fn drop(&mut self) {
        // Closing stdin ends the script's loop.
        drop(self.child.stdin.take());
        self.child.wait().ok();
    }
}

/// .ci/venv's Python when .ci/run (or setup-open3d.sh) made it, else python3.
fn default_python() -> PathBuf {
    let venv = Path::new(env!("CARGO_MANIFEST_DIR")).join(".ci/venv/bin/python");
    if venv.is_file() {
        venv
    } else {
        PathBuf::from("python3")
    }
}

/// Peak resident memory of this process in MiB, from /proc (Linux).
fn peak_rss_mb() -> Option<f64> {
    rss_mib(std::process::id()).map(|(_, peak)| peak)
}

/// Resets the kernel's peak-RSS mark to the current RSS, which it returns in MiB.
fn reset_peak_rss() -> Option<f64> {
    std::fs::write("/proc/self/clear_refs", "5").ok()?;
    peak_rss_mb()
}

/// The model at `precision` (int16, or int8 on its folder's `calibration`) beside f32 on the
/// raw scans: the network's time, alternated forward by forward, and how far the proposals
/// moved from f32's, matched by proposal (the same node's); for int16, the factored `work`'s
/// rate against the CPU's int16 peak, measured after the forwards.
fn time_quantised(
    detector: &UsipDetector,
    precision: Precision,
    calibration: Option<&usip::detect::Int8Calibration>,
    raw: &[PointCloud],
    repeat: usize,
    work: f64,
) -> anyhow::Result<()> {
    let mut plain = detector.clone();
    plain.set_matmul(Matmul::F32);
    let mut quantised = plain.clone();
    quantised
        .set_precision(precision, calibration)
        .map_err(anyhow::Error::msg)?;
    let options = DetectOptions {
        keypoint_count: detector.config().nodes,
        ..Default::default()
    };
    let (mut t_f32, mut t_q, mut moved) = (Vec::new(), Vec::new(), Vec::new());
    for cloud in raw {
        let (prepared, _, _) = detector.prepare_keeping_voxels(cloud, &options)?;
        let mut f32_out = Vec::new();
        let mut q_out = Vec::new();
        for round in 0..=repeat.div_ceil(2) {
            let t = Instant::now();
            f32_out = plain.propose(&[&prepared])?;
            let a = t.elapsed().as_secs_f64();
            let t = Instant::now();
            q_out = quantised.propose(&[&prepared])?;
            if round > 0 {
                t_f32.push(a);
                t_q.push(t.elapsed().as_secs_f64());
            }
        }
        moved.extend(
            q_out[0]
                .iter()
                .zip(&f32_out[0])
                .map(|(q, f)| f64::from(usip::geometry::dist2(&q.position, &f.position)).sqrt()),
        );
    }
    let med = |v: &[f64]| median(v).unwrap_or(f64::NAN) * 1e3;
    let within = moved
        .iter()
        .filter(|&&d| d <= f64::from(usip::detect::AUTO_DISTANCE))
        .count();
    let (layers, kernel, made) = match calibration {
        None => (
            quantised.int16_layers(),
            usip::inference::int16::kernel_name(),
            String::new(),
        ),
        Some(c) => (
            quantised.int8_layers(),
            usip::inference::int8::kernel_name(),
            format!("; calibrated on {} scans of {}", c.clouds, c.data),
        ),
    };
    println!(
        "
{precision:?} ({layers} of the network's layers, {kernel} kernel{made}): network {:.2} ms against f32 FMA {:.2} ms, alternated; {:.1}% of the proposals within 2 cm of f32's, median {:.2} mm (by proposal, {} raw scans)",
        med(&t_q),
        med(&t_f32),
        100.0 * within as f64 / moved.len().max(1) as f64,
        med(&moved),
        raw.len()
    );
    if precision == Precision::Int16
        && let Some((peak, instruction)) = usip::bench::int16_peak_gops()
    {
        let rate = work / (med(&t_q) / 1e3) / 1e9;
        println!(
            "int16 peak ({instruction}, registers only, all threads): {peak:.0} GOPS; the network's factored work runs at {rate:.0} under int16 ({:.0}% of that)",
            100.0 * rate / peak
        );
    }
    Ok(())
}

/// Descriptors of 256 keypoints a raw scan: the learned descriptor on a fresh voxel cloud (the
/// normals its clusters read computed on the way), every voxel point's normal (what ICP's
/// target and FPFH read), then FPFH on them; medians over scans.
fn time_descriptors(
    detector: &UsipDetector,
    learned: &usip::descriptor::LearnedDescriptor,
    raw: &[PointCloud],
    repeat: usize,
) -> anyhow::Result<()> {
    use usip::register::describe::{DescriptorKind, describe};
    let options = DetectOptions {
        keypoint_count: 256.min(detector.max_keypoints()),
        ..Default::default()
    };
    let (mut normals, mut net, mut fpfh) = (Vec::new(), Vec::new(), Vec::new());
    for cloud in raw {
        let (prepared, _, voxels) = detector.prepare_keeping_voxels(cloud, &options)?;
        let proposals = detector.propose(&[&prepared])?.pop().expect("one cloud");
        let at: Vec<[f32; 3]> = select_keypoints(proposals, &options)
            .iter()
            .map(|k| k.position)
            .collect();
        for round in 0..=repeat.div_ceil(2) {
            let t = Instant::now();
            let support = usip::register::SupportCloud::new(voxels.clone(), [0.0; 3]);
            describe(
                &support,
                &at,
                DescriptorKind::Learned,
                learned.radius,
                Some(learned),
            )?;
            let t_net = t.elapsed().as_secs_f64();
            let t = Instant::now();
            let support = usip::register::SupportCloud::new(voxels.clone(), [0.0; 3]);
            support.normals();
            let t_normals = t.elapsed().as_secs_f64();
            let t = Instant::now();
            describe(
                &support,
                &at,
                DescriptorKind::Fpfh,
                DescriptorKind::Fpfh.default_radius(),
                None,
            )?;
            // round 0 warms the caches and the pool
            if round > 0 {
                normals.push(t_normals);
                net.push(t_net);
                fpfh.push(t.elapsed().as_secs_f64());
            }
        }
    }
    let med = |v: &[f64]| median(v).unwrap_or(f64::NAN) * 1e3;
    println!(
        "\ndescriptors of {} keypoints a raw scan, medians: learned {:.2} ms (the normals its clusters read included); every voxel point's normal {:.2} ms (ICP's target and FPFH read them all); FPFH {:.2} ms after them",
        options.keypoint_count,
        med(&net),
        med(&normals),
        med(&fpfh)
    );
    Ok(())
}
