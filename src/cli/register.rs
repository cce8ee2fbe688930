use std::io::Write;
use std::path::PathBuf;

use anyhow::{Context, bail};
use clap::{Args, ValueEnum};

use usip::cloud;
use usip::detect::{DetectOptions, Detector, Keypoints, UsipDetector};
use usip::geometry::Rigid;
use usip::inference::Matmul;
use usip::kitti::OdometryRoot;
use usip::model::default_model_dir;
use usip::register::{DescriptorKind, PairSettings, Registration};
use usip::serve::register::{RegisterResponseBody, inlier_points};

/// Register SOURCE into TARGET's frame (keypoints, descriptors, RANSAC, ICP), or chain a KITTI
/// sequence's consecutive scans into poses.
#[derive(Debug, Args)]
pub struct RegisterArgs {
    /// Source and target clouds (.bin, .pcd, .ply); omit with --kitti.
    #[arg(num_args = 0..=2)]
    pub clouds: Vec<PathBuf>,
    /// KITTI odometry root: register each scan of --sequence onto the one before.
    #[arg(long, requires = "sequence", conflicts_with = "clouds")]
    pub kitti: Option<PathBuf>,
    /// Sequence of --kitti, e.g. 00.
    #[arg(long)]
    pub sequence: Option<String>,
    /// Model directory; defaults to the shipped model.
    #[arg(long, env = "USIP_MODEL")]
    pub model: Option<PathBuf>,
    /// Keypoints a scan (1..=M).
    #[arg(long, default_value_t = 256)]
    pub keypoints: usize,
    /// Descriptor at the keypoints [default: learned where the model ships one, else fpfh].
    #[arg(long, value_enum)]
    pub descriptor: Option<DescriptorKind>,
    /// Descriptor support radius in metres [default: the descriptor's own: 1.5 for FPFH and SHOT, 2 learned].
    #[arg(long)]
    pub descriptor_radius: Option<f32>,
    /// Refinement after RANSAC.
    #[arg(long, value_enum, default_value_t = Refine::Icp)]
    pub refine: Refine,
    /// RANSAC trials at most.
    #[arg(long, default_value_t = 10_000)]
    pub max_iterations: usize,
    /// Rotation about z only (ground vehicles; 2-point samples).
    #[arg(long)]
    pub yaw_only: bool,
    /// Output: the whole answer as JSON, or the KITTI 3x4 row.
    #[arg(long, value_enum, default_value_t = PoseFormat::Json)]
    pub format: PoseFormat,
    /// With --kitti: the chained poses in KITTI format (the first scan's frame).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Benchmark: register the pair this many times (clouds in memory, both detections, the
    /// descriptors, RANSAC and the refinement) and print the stage medians.
    #[arg(long)]
    pub repeat: Option<usize>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum Refine {
    None,
    Icp,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum PoseFormat {
    Json,
    Kitti,
}

impl RegisterArgs {
    fn settings(&self) -> PairSettings {
        let mut s = PairSettings {
            refine: self.refine == Refine::Icp,
            ..Default::default()
        };
        s.ransac.max_iterations = self.max_iterations;
        s.ransac.yaw_only = self.yaw_only;
        s
    }

    fn descriptor_of(&self, detector: &UsipDetector) -> DescriptorKind {
        self.descriptor
            .unwrap_or(DescriptorKind::registration_default(
                detector.learned_descriptor().is_some(),
            ))
    }

    fn detect(
        &self,
        detector: &UsipDetector,
        clouds: &[&cloud::PointCloud],
    ) -> anyhow::Result<Vec<Keypoints>> {
        let options = DetectOptions {
            keypoint_count: self.keypoints.min(detector.max_keypoints()),
            descriptor: Some(self.descriptor_of(detector)),
            descriptor_radius: self.descriptor_radius,
            ..Default::default()
        };
        options.validate(detector.max_keypoints())?;
        // Both clouds share one forward pass.
        detector
            .detect_batch(clouds, &vec![options; clouds.len()])
            .into_iter()
            .map(|r| r.map_err(anyhow::Error::from))
            .collect()
    }

    pub fn run(self) -> anyhow::Result<()> {
        let dir = self.model.clone().unwrap_or_else(default_model_dir);
        let detector = UsipDetector::load_with(&dir, Matmul::Auto)
            .with_context(|| format!("loading model {}", dir.display()))?;
        if let Some(root) = &self.kitti {
            return self.run_sequence(&detector, root);
        }
        let [source, target] = self.clouds.as_slice() else {
            bail!("give SOURCE and TARGET clouds, or --kitti ROOT --sequence NN");
        };
        let a = cloud::read(source).with_context(|| source.display().to_string())?;
        let b = cloud::read(target).with_context(|| target.display().to_string())?;
        if let Some(n) = self.repeat {
            return self.bench(&detector, &a, &b, n);
        }
        let started = std::time::Instant::now();
        let found = self.detect(&detector, &[&a, &b])?;
        let detect_seconds = started.elapsed().as_secs_f64();
        let r = register_detections(&found[0], &found[1], &self.settings())?;
        let mut out = std::io::stdout();
        match self.format {
            PoseFormat::Json => {
                // The HTTP API's answer, so one parser reads both.
                let body = RegisterResponseBody {
                    id: None,
                    inlier_points: inlier_points(&r, &found[0], &found[1]),
                    source_keypoints: found[0].points.len(),
                    target_keypoints: found[1].points.len(),
                    detect_seconds,
                    model_version: detector.manifest().version.clone(),
                    registration: r,
                };
                writeln!(out, "{}", serde_json::to_string_pretty(&body)?)?
            }
            PoseFormat::Kitti => writeln!(out, "{}", kitti_row(&r.transform))?,
        }
        Ok(())
    }

    fn bench(
        &self,
        detector: &UsipDetector,
        a: &cloud::PointCloud,
        b: &cloud::PointCloud,
        n: usize,
    ) -> anyhow::Result<()> {
        println!("CPU: {}", usip::bench::cpu::describe());
        let settings = self.settings();
        let mut rows: Vec<[f64; 6]> = Vec::new();
        // One untimed round warms the caches and the compute pool.
        for round in 0..=n {
            let t = std::time::Instant::now();
            let found = self.detect(detector, &[a, b])?;
            let detect = t.elapsed().as_secs_f64();
            let r = register_detections(&found[0], &found[1], &settings)?;
            let total = t.elapsed().as_secs_f64();
            let describe = found[0].timings.describe + found[1].timings.describe;
            if round > 0 {
                rows.push([
                    total,
                    detect - describe,
                    describe,
                    r.timings.matching,
                    r.timings.ransac,
                    r.timings.refine,
                ]);
            }
        }
        let median = |i: usize| {
            let mut v: Vec<f64> = rows.iter().map(|r| r[i]).collect();
            v.sort_by(f64::total_cmp);
            1e3 * v[v.len() / 2]
        };
        println!(
            "pair registration, {} keypoints, {}, refine {:?}, {n} rounds, medians (ms): end to end {:.1}; detection of both (one pass) {:.1}; descriptors {:.1}; matching {:.2}; RANSAC {:.2}; refinement {:.1}",
            self.keypoints,
            self.descriptor_of(detector).name(),
            self.refine,
            median(0),
            median(1),
            median(2),
            median(3),
            median(4),
            median(5)
        );
        Ok(())
    }

    fn run_sequence(&self, detector: &UsipDetector, root: &std::path::Path) -> anyhow::Result<()> {
        let id = self.sequence.as_deref().expect("clap requires --sequence");
        let seq = OdometryRoot::open(root)?.sequence(id)?;
        let settings = self.settings();
        let mut pose = Rigid::identity();
        let mut lines = vec![kitti_row_rigid(&pose)];
        let mut previous: Option<Keypoints> = None;
        let (mut failed, mut sum_seconds) = (0, 0.0);
        for scan in &seq.scans {
            let cloud = cloud::read(scan).with_context(|| scan.display().to_string())?;
            let t = std::time::Instant::now();
            let current = self.detect(detector, &[&cloud])?.remove(0);
            if let Some(prev) = &previous {
                // The current scan registered into the previous one's frame.
                let r = register_detections(&current, prev, &settings)?;
                if !r.converged {
                    failed += 1;
                }
                let step = Rigid::from_3x4(&row_major_3x4(&r.transform));
                pose = pose.compose(&step);
                lines.push(kitti_row_rigid(&pose));
            }
            sum_seconds += t.elapsed().as_secs_f64();
            previous = Some(current);
        }
        let text = lines.join("\n") + "\n";
        match &self.out {
            Some(path) => std::fs::write(path, text).with_context(|| path.display().to_string())?,
            None => print!("{text}"),
        }
        eprintln!(
            "{} scans, {failed} registrations not converged, {:.1} ms a scan",
            seq.scans.len(),
            1e3 * sum_seconds / seq.scans.len().max(1) as f64
        );
        if let Some(poses) = &seq.poses {
            let (rre, rte) = poses[0]
                .inverse()
                .compose(&poses[poses.len() - 1])
                .inverse()
                .compose(&pose)
                .magnitude();
            eprintln!("end-point drift against the sequence's poses: {rte:.2} m, {rre:.2} deg");
        }
        Ok(())
    }
}

/// The service's own registration of two detections, so CLI and server answer alike.
fn register_detections(
    source: &Keypoints,
    target: &Keypoints,
    settings: &PairSettings,
) -> anyhow::Result<Registration> {
    usip::serve::register::register_detections(source, target, settings)
        .map_err(anyhow::Error::from)
}

fn row_major_3x4(t: &[[f64; 4]; 4]) -> [f64; 12] {
    std::array::from_fn(|i| t[i / 4][i % 4])
}

fn kitti_row(t: &[[f64; 4]; 4]) -> String {
    row_major_3x4(t)
        .iter()
        .map(|v| format!("{v:e}"))
        .collect::<Vec<_>>()
        .join(" ")
}

fn kitti_row_rigid(r: &Rigid) -> String {
    r.to_3x4()
        .iter()
        .map(|v| format!("{v:e}"))
        .collect::<Vec<_>>()
        .join(" ")
}

/// `usip eval --registration`: the paper's registration protocol and the service's defaults.
#[derive(Debug, Args)]
pub struct RegistrationEvalArgs {
    /// Descriptors to compare, comma separated.
    #[arg(long, value_enum, value_delimiter = ',', default_value = "fpfh,shot")]
    pub descriptors: Vec<DescriptorKind>,
    /// Keypoints a scan, comma separated (the paper fixes k; M is 256 for the shipped model).
    #[arg(long, value_delimiter = ',', default_value = "128,256")]
    pub registration_keypoints: Vec<usize>,
    /// Descriptor support radius in metres (default: each descriptor's own).
    #[arg(long)]
    pub descriptor_radius: Option<f32>,
    /// RANSAC caps of the failure-rate curve, comma separated.
    #[arg(long, value_delimiter = ',', default_value = "100,300,1000,3000,10000")]
    pub ransac_caps: Vec<usize>,
    /// Also run the service's defaults (mutual matches, ICP, the convergence rule).
    #[arg(long)]
    pub with_defaults: bool,
    /// Bootstrap rounds of the confidence intervals.
    #[arg(long, default_value_t = 1000)]
    pub bootstrap: usize,
    /// Python with open3d: run Open3D's own global registration on the same pairs beside.
    #[arg(long)]
    pub open3d: Option<String>,
    /// Voxel grid of the Open3D peer, in metres.
    #[arg(long, default_value_t = 0.3)]
    pub open3d_voxel: f32,
}

impl RegistrationEvalArgs {
    pub fn run(
        &self,
        pairs: &[usip::kitti::ScanPair],
        detectors: &[Box<dyn Detector>],
        seed: u64,
        out: &std::path::Path,
    ) -> anyhow::Result<()> {
        let paper = PairSettings {
            refine: false,
            ..Default::default()
        };
        let mut settings = vec![("paper".to_string(), paper)];
        if self.with_defaults {
            settings.push(("service".to_string(), PairSettings::default()));
        }
        let config = usip::eval::RegistrationEvalConfig {
            descriptors: self.descriptors.clone(),
            keypoints: self.registration_keypoints.clone(),
            radius: self.descriptor_radius,
            settings,
            caps: self.ransac_caps.clone(),
            seed,
            voxel: 0.2,
            bootstrap: self.bootstrap,
        };
        let bar = indicatif::ProgressBar::new(pairs.len() as u64);
        let mut report =
            usip::eval::evaluate_registration(pairs, detectors, &config, &|| bar.inc(1))?;
        bar.finish_and_clear();
        if let Some(python) = &self.open3d {
            report.cells.push(usip::eval::open3d_peer(
                pairs,
                python,
                self.open3d_voxel,
                self.bootstrap,
                seed,
            )?);
        }
        for p in report.write(out)? {
            eprintln!("wrote {}", p.display());
        }
        print!("{}", report.to_markdown());
        Ok(())
    }
}
