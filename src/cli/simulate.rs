//! `usip simulate`: writes simulated KITTI-style sequences for one sensor profile, or times
//! the simulator.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, bail};
use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};

use usip::sim::profile::SensorProfile;
use usip::sim::pushbroom::{Pushbroom, PushbroomSequence};
use usip::sim::sensor::SensorModel;
use usip::sim::writer::{DatasetSpec, write_dataset, write_pushbroom_dataset};
use usip::sim::{SimSequence, sequence_seed};

/// Simulate lidar scans of seeded streets in KITTI's odometry layout (HDL-64E by default).
#[derive(Debug, Args)]
pub struct SimulateArgs {
    /// Output root (gets sequences/NN/..., poses/NN.txt and README.md).
    #[arg(long, env = "USIP_SIM_OUT")]
    pub out: Option<PathBuf>,
    /// Sensor profile: hdl64e (KITTI), hdl32e, vlp16, os1-64, os1-128 (one scan a frame), or
    /// pushbroom (Oxford RobotCar's LMS-151, one 3DFeat-Net submap a frame).
    #[arg(long, env = "USIP_SIM_SENSOR", value_enum, default_value_t = SensorProfile::Hdl64e)]
    pub sensor: SensorProfile,
    /// Number of sequences.
    #[arg(long, default_value_t = 4)]
    pub sequences: usize,
    /// Frames per sequence: scans about 1 m apart, or with --sensor pushbroom submaps 10 m
    /// apart (each over 60 m of travel).
    #[arg(long, default_value_t = 200)]
    pub frames: usize,
    /// Seed: the same seed writes the same bytes.
    #[arg(long, default_value_t = 0, env = "USIP_SIM_SEED")]
    pub seed: u64,
    /// Laser firings per revolution [default: the profile's: HDL-64E 2160, HDL-32E 2170,
    /// VLP-16 1808, OS1 1024]; not used by the pushbroom.
    #[arg(long)]
    pub azimuths: Option<usize>,
    /// Time world generation and single-threaded scans instead of writing data.
    #[arg(long)]
    pub bench: bool,
    /// Scans to time with --bench (submaps with --sensor pushbroom).
    #[arg(long, default_value_t = 10)]
    pub bench_scans: usize,
}

impl SimulateArgs {
    pub fn run(self) -> anyhow::Result<()> {
        let spinning = self.sensor.spinning().map(|s| match self.azimuths {
            Some(a) => s.with_azimuths(a),
            None => s,
        });
        if spinning.is_none() && self.azimuths.is_some() {
            bail!("--azimuths applies to spinning sensors, not --sensor pushbroom");
        }
        if self.bench {
            let scans = self.bench_scans.max(1);
            return match &spinning {
                Some(sensor) => bench(sensor, self.seed, scans),
                None => bench_pushbroom(&Pushbroom::lms151(), self.seed, scans),
            };
        }
        let Some(out) = self.out else {
            bail!("--out is required (or use --bench)");
        };
        if self.sequences == 0 || self.frames == 0 {
            bail!("--sequences and --frames must be at least 1");
        }
        let what = if spinning.is_some() {
            "scans"
        } else {
            "submaps"
        };
        let bar = ProgressBar::new((self.sequences * self.frames) as u64);
        bar.set_style(
            ProgressStyle::with_template(&format!(
                "{{bar:40}} {{pos}}/{{len}} {what} {{elapsed}} eta {{eta}}"
            ))
            .context("progress template")?,
        );
        let spec = DatasetSpec {
            sequences: self.sequences,
            frames: self.frames,
            seed: self.seed,
        };
        let t = Instant::now();
        let summary = match &spinning {
            Some(sensor) => write_dataset(&out, &spec, sensor, &|| bar.inc(1))?,
            None => write_pushbroom_dataset(&out, &spec, &Pushbroom::lms151(), &|| bar.inc(1))?,
        };
        bar.finish();
        let points: usize = summary.iter().map(|s| s.points).sum();
        println!(
            "wrote {} sequences, {} {what}, {:.0} points a {} on average, to {} in {:.1} s",
            summary.len(),
            self.sequences * self.frames,
            points as f64 / (self.sequences * self.frames) as f64,
            &what[..what.len() - 1],
            out.display(),
            t.elapsed().as_secs_f64()
        );
        Ok(())
    }
}

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn bench(sensor: &SensorModel, seed: u64, scans: usize) -> anyhow::Result<()> {
    let t = Instant::now();
    let seq = SimSequence::plan(sequence_seed(seed, 0), scans.max(2));
    let plan_s = t.elapsed().as_secs_f64();
    let mut times = Vec::new();
    let mut points = Vec::new();
    for k in 0..scans {
        let t = Instant::now();
        let scan = seq.scan(sensor, k);
        times.push(t.elapsed().as_secs_f64());
        points.push(scan.cloud.len() as f64);
    }
    let mean = points.iter().sum::<f64>() / scans as f64;
    let max = times.iter().copied().fold(0.0, f64::max);
    println!(
        "world: {} primitives, {} BVH nodes, generated in {:.2} s",
        seq.world.scene.primitives.len(),
        seq.world.scene.bvh_nodes(),
        plan_s
    );
    println!(
        "{} scan ({} rays, one thread): median {:.3} s, max {:.3} s over {} scans, {:.0} points \
         a scan (median {:.0}), {:.3} of the rays return",
        sensor.profile.label(),
        sensor.rays(),
        median(&mut times),
        max,
        scans,
        mean,
        median(&mut points),
        mean / sensor.rays().max(1) as f64
    );
    Ok(())
}

/// Times a pushbroom drive of `submaps` submaps (lines scanned on every rayon thread).
fn bench_pushbroom(pb: &Pushbroom, seed: u64, submaps: usize) -> anyhow::Result<()> {
    let t = Instant::now();
    let seq = PushbroomSequence::plan(sequence_seed(seed, 0), submaps, pb);
    let plan_s = t.elapsed().as_secs_f64();
    let (mut points, mut raw, mut returned) = (Vec::new(), Vec::new(), Vec::new());
    let t = Instant::now();
    seq.for_each_submap(pb, |k, s, _| {
        points.push(s.cloud.len() as f64);
        raw.push(s.raw_points as f64);
        let rays = seq.submap_lines(&pb.submap, k).len() * pb.angles.len();
        returned.push(s.raw_points as f64 / rays.max(1) as f64);
        Ok::<(), anyhow::Error>(())
    })?;
    let build_s = t.elapsed().as_secs_f64();
    let lines = seq.submap_lines(&pb.submap, submaps - 1).end;
    println!(
        "world: {} primitives, drive of {:.0} m and {} line scans planned in {:.2} s",
        seq.drive.world.scene.primitives.len(),
        seq.lines.last().map_or(0.0, |l| l.travel),
        seq.lines.len(),
        plan_s
    );
    println!(
        "{} submaps in {:.2} s ({} lines of {} rays, {:.3} of the rays return): median {:.0} \
         points a submap after the {} m grid, {:.0} accumulated",
        submaps,
        build_s,
        lines,
        pb.angles.len(),
        median(&mut returned),
        median(&mut points),
        pb.submap.voxel,
        median(&mut raw)
    );
    Ok(())
}
