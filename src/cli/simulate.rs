//! `usip simulate`: writes simulated KITTI-style sequences, or times the simulator.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, bail};
use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};

use usip::sim::sensor::SensorModel;
use usip::sim::writer::{DatasetSpec, write_dataset};
use usip::sim::{SimSequence, sequence_seed};

/// Simulate HDL-64E scans of seeded streets in KITTI's odometry layout.
#[derive(Debug, Args)]
pub struct SimulateArgs {
    /// Output root (gets sequences/NN/..., poses/NN.txt and README.md).
    #[arg(long, env = "USIP_SIM_OUT")]
    pub out: Option<PathBuf>,
    /// Number of sequences.
    #[arg(long, default_value_t = 4)]
    pub sequences: usize,
    /// Frames per sequence (about 1 m apart).
    #[arg(long, default_value_t = 200)]
    pub frames: usize,
    /// Seed: the same seed writes the same bytes.
    #[arg(long, default_value_t = 0, env = "USIP_SIM_SEED")]
    pub seed: u64,
    /// Laser firings per revolution (KITTI: about 2160).
    #[arg(long, default_value_t = 2160)]
    pub azimuths: usize,
    /// Time world generation and single-threaded scans instead of writing data.
    #[arg(long)]
    pub bench: bool,
    /// Scans to time with --bench.
    #[arg(long, default_value_t = 10)]
    pub bench_scans: usize,
}

impl SimulateArgs {
    pub fn run(self) -> anyhow::Result<()> {
        let sensor = SensorModel::hdl64e().with_azimuths(self.azimuths);
        if self.bench {
            return bench(&sensor, self.seed, self.bench_scans.max(1));
        }
        let Some(out) = self.out else {
            bail!("--out is required (or use --bench)");
        };
        if self.sequences == 0 || self.frames == 0 {
            bail!("--sequences and --frames must be at least 1");
        }
        let bar = ProgressBar::new((self.sequences * self.frames) as u64);
        bar.set_style(
            ProgressStyle::with_template("{bar:40} {pos}/{len} scans {elapsed} eta {eta}")
                .context("progress template")?,
        );
        let spec = DatasetSpec {
            sequences: self.sequences,
            frames: self.frames,
            seed: self.seed,
        };
        let t = Instant::now();
        let summary = write_dataset(&out, &spec, &sensor, &|| bar.inc(1))?;
        bar.finish();
        let points: usize = summary.iter().map(|s| s.points).sum();
        println!(
            "wrote {} sequences, {} scans, {:.0} points a scan on average, to {} in {:.1} s",
            summary.len(),
            self.sequences * self.frames,
            points as f64 / (self.sequences * self.frames) as f64,
            out.display(),
            t.elapsed().as_secs_f64()
        );
        Ok(())
    }
}

fn bench(sensor: &SensorModel, seed: u64, scans: usize) -> anyhow::Result<()> {
    let t = Instant::now();
    let seq = SimSequence::plan(sequence_seed(seed, 0), scans.max(2));
    let plan_s = t.elapsed().as_secs_f64();
    let mut times = Vec::new();
    let mut points = 0;
    for k in 0..scans {
        let t = Instant::now();
        let scan = seq.scan(sensor, k);
        times.push(t.elapsed().as_secs_f64());
        points += scan.cloud.len();
    }
    times.sort_by(f64::total_cmp);
    println!(
        "world: {} primitives, {} BVH nodes, generated in {:.2} s",
        seq.world.scene.primitives.len(),
        seq.world.scene.bvh_nodes(),
        plan_s
    );
    println!(
        "scan ({} rays, one thread): median {:.3} s, max {:.3} s over {} scans, {:.0} points a scan",
        sensor.rays(),
        times[times.len() / 2],
        times[times.len() - 1],
        scans,
        points as f64 / scans as f64
    );
    Ok(())
}
