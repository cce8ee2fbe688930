//! `usip sim-compare`: realism statistics of simulated scans against real KITTI scans, and a
//! side-by-side bird's-eye PNG.

use std::path::{Path, PathBuf};

use anyhow::{Context, bail};
use clap::Args;

use usip::cloud;
use usip::sim::birdseye::write_birdseye;
use usip::sim::stats::{ScanStats, mean_stats, scan_stats};

/// Compare simulated scans with real ones (points, ranges, ground, rings, intensity).
#[derive(Debug, Args)]
pub struct SimCompareArgs {
    /// Folder of real KITTI `.bin` scans.
    #[arg(long, env = "USIP_KITTI_REAL")]
    pub real: PathBuf,
    /// Folder of simulated `.bin` scans (e.g. OUT/sequences/00/velodyne), or a simulate root
    /// (all its sequences are used).
    #[arg(long)]
    pub sim: PathBuf,
    /// At most this many scans from each sequence folder.
    #[arg(long, default_value_t = 50)]
    pub max_scans: usize,
    /// Write the side-by-side bird's-eye PNG here.
    #[arg(long)]
    pub png: Option<PathBuf>,
    /// Write the statistics table (Markdown) here.
    #[arg(long)]
    pub markdown: Option<PathBuf>,
}

fn bins_in(dir: &Path, max: usize) -> anyhow::Result<Vec<PathBuf>> {
    let mut v: Vec<PathBuf> = std::fs::read_dir(dir)
        .with_context(|| format!("reading {}", dir.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().and_then(|e| e.to_str()) == Some("bin"))
        .collect();
    v.sort();
    // Spread the picks over the whole folder.
    if v.len() > max && max > 0 {
        let step = v.len() as f64 / max as f64;
        v = (0..max)
            .map(|i| v[(i as f64 * step) as usize].clone())
            .collect();
    }
    Ok(v)
}

fn sim_scans(root: &Path, max: usize) -> anyhow::Result<Vec<PathBuf>> {
    let seqs = root.join("sequences");
    if !seqs.is_dir() {
        return bins_in(root, max);
    }
    let mut dirs: Vec<PathBuf> = std::fs::read_dir(&seqs)?
        .filter_map(|e| e.ok().map(|e| e.path().join("velodyne")))
        .filter(|p| p.is_dir())
        .collect();
    dirs.sort();
    let mut out = Vec::new();
    for d in dirs {
        out.extend(bins_in(&d, max)?);
    }
    Ok(out)
}

fn stats_of(paths: &[PathBuf]) -> anyhow::Result<ScanStats> {
    let all: anyhow::Result<Vec<ScanStats>> = paths
        .iter()
        .map(|p| {
            Ok(scan_stats(
                &cloud::read(p).with_context(|| format!("reading {}", p.display()))?,
            ))
        })
        .collect();
    Ok(mean_stats(&all?))
}

/// The Markdown report: headline figures, range and intensity histograms, points per ring.
pub fn report(real: &ScanStats, sim: &ScanStats, n_real: usize, n_sim: usize) -> String {
    let pct = |a: f64, b: f64| 100.0 * (b - a) / a.max(1e-12);
    let mut s = format!(
        "| statistic | real ({n_real} scans) | simulated ({n_sim} scans) | difference |\n|---|---|---|---|\n"
    );
    for (name, a, b) in [
        ("points per scan", real.points, sim.points),
        ("median range (m)", real.median_range, sim.median_range),
        ("90th percentile range (m)", real.p90_range, sim.p90_range),
        (
            "ground fraction (z < -1.4 m)",
            real.ground_fraction,
            sim.ground_fraction,
        ),
        (
            "zero-intensity fraction",
            real.zero_intensity,
            sim.zero_intensity,
        ),
        (
            "rings found",
            real.ring_counts.len() as f64,
            sim.ring_counts.len() as f64,
        ),
    ] {
        s.push_str(&format!(
            "| {name} | {a:.3} | {b:.3} | {:+.1}% |\n",
            pct(a, b)
        ));
    }
    s.push_str("\n| range bin (m) | real | simulated |\n|---|---|---|\n");
    for (i, (a, b)) in real.range_hist.iter().zip(&sim.range_hist).enumerate() {
        s.push_str(&format!(
            "| {}-{} | {a:.3} | {b:.3} |\n",
            i * 10,
            i * 10 + 10
        ));
    }
    s.push_str("\n| intensity bin | real | simulated |\n|---|---|---|\n");
    for (i, (a, b)) in real
        .intensity_hist
        .iter()
        .zip(&sim.intensity_hist)
        .enumerate()
    {
        s.push_str(&format!(
            "| {:.1}-{:.1} | {a:.3} | {b:.3} |\n",
            i as f64 / 10.0,
            (i + 1) as f64 / 10.0
        ));
    }
    s.push_str("\n| ring (top first) | real points | simulated points |\n|---|---|---|\n");
    let rings = real.ring_counts.len().max(sim.ring_counts.len());
    for r in 0..rings {
        let a = real.ring_counts.get(r).copied().unwrap_or(0.0);
        let b = sim.ring_counts.get(r).copied().unwrap_or(0.0);
        s.push_str(&format!("| {r} | {a:.0} | {b:.0} |\n"));
    }
    s
}

impl SimCompareArgs {
    pub fn run(self) -> anyhow::Result<()> {
        let real = bins_in(&self.real, self.max_scans)?;
        let sim = sim_scans(&self.sim, self.max_scans)?;
        if real.is_empty() || sim.is_empty() {
            bail!(
                "need .bin scans in both folders (real: {}, simulated: {})",
                real.len(),
                sim.len()
            );
        }
        let (rs, ss) = (stats_of(&real)?, stats_of(&sim)?);
        let table = report(&rs, &ss, real.len(), sim.len());
        println!("{table}");
        if let Some(md) = &self.markdown {
            std::fs::write(md, &table).with_context(|| format!("writing {}", md.display()))?;
        }
        if let Some(png) = &self.png {
            let a = cloud::read(&real[0])?;
            let b = cloud::read(&sim[0])?;
            write_birdseye(png, &[("real KITTI", &a), ("simulated", &b)], 40.0, 800)?;
            println!("wrote {}", png.display());
        }
        Ok(())
    }
}
