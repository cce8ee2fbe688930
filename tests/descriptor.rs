//! The learned descriptor: a training run on simulated pairs writes a model folder the detector
//! loads and serves from; the descriptor does not change under a yaw of the whole cloud; the
//! shipped descriptor puts matched keypoints of a simulated pair nearer than unmatched ones.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;

use usip::descriptor::loss::TripletSettings;
use usip::descriptor::{
    DESCRIPTOR_DIM, DescriptorNet, DescriptorRun, DescriptorSettings, LearnedDescriptor,
    train_descriptor,
};
use usip::detect::{DetectOptions, Detector, UsipDetector};
use usip::geometry::Rigid;
use usip::register::neighbours::CloudTree;
use usip::register::{DescriptorKind, SupportCloud};
use usip::train::LrSchedule;

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn simulate(out: &Path, sequences: u32, frames: u32) {
    let status = Command::new(env!("CARGO_BIN_EXE_usip"))
        .args(["simulate", "--sequences", &sequences.to_string()])
        .args(["--frames", &frames.to_string(), "--seed", "7", "--out"])
        .arg(out)
        .output()
        .unwrap();
    assert!(status.status.success(), "{status:?}");
}

fn run(data: &Path, out: &Path, steps: u64, resume: bool) -> DescriptorRun {
    DescriptorRun {
        settings: DescriptorSettings {
            triplets: TripletSettings {
                rho: 0.5,
                negative_beyond: 1.0,
                margin: 0.2,
                xi: 2.0,
            },
            batch: 2,
            steps,
            lr: LrSchedule {
                initial: 1e-3,
                halve_every: 100,
                min: 1e-5,
            },
            seed: 4,
            pair_distance: (0.5, 12.0),
            stride: 1,
            validate_every: 2,
        },
        data: data.to_path_buf(),
        validation_sequences: vec!["01".into()],
        detector: root().join("models/kitti-hdl64"),
        out: out.to_path_buf(),
        resume,
        checkpoint_every: Duration::from_secs(0),
        command: "test".into(),
    }
}

#[test]
fn a_training_run_writes_a_model_folder_the_detector_serves_from_and_resumes() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    simulate(&data, 2, 6);
    let out = dir.path().join("run");
    let manifest = train_descriptor(&run(&data, &out, 2, false)).unwrap();
    let section = manifest.descriptor.clone().expect("a descriptor section");
    assert_eq!((section.dim, section.radius), (DESCRIPTOR_DIM, 2.0));
    assert_eq!(section.provenance.steps, 2);
    // the detector's weights are copied byte for byte
    let shipped = root().join("models/kitti-hdl64");
    assert_eq!(
        std::fs::read(out.join("weights.bpk")).unwrap(),
        std::fs::read(shipped.join("weights.bpk")).unwrap()
    );
    let log = std::fs::read_to_string(out.join("log.jsonl")).unwrap();
    assert_eq!(log.lines().count(), 2);
    assert!(log.contains("val_inlier_ratio") && out.join("loss.svg").is_file());

    // one more step from the checkpoint
    std::fs::remove_file(out.join("descriptor.bpk")).unwrap();
    train_descriptor(&run(&data, &out, 3, true)).unwrap();
    let log = std::fs::read_to_string(out.join("log.jsonl")).unwrap();
    let steps: Vec<u64> = log
        .lines()
        .map(|l| {
            serde_json::from_str::<serde_json::Value>(l).unwrap()["step"]
                .as_u64()
                .unwrap()
        })
        .collect();
    assert_eq!(steps, [1, 2, 3]);
    // other settings than the checkpoint's are refused on resume
    let mut other = run(&data, &out, 4, true);
    other.settings.triplets.margin = 0.3;
    assert!(train_descriptor(&other).is_err());

    // the folder serves: descriptor "learned" comes back as unit rows of 32
    let detector = UsipDetector::load(&out).unwrap();
    assert!(detector.learned_descriptor().is_some());
    let scan = usip::cloud::read(&data.join("sequences/00/velodyne/000000.bin")).unwrap();
    let found = detector
        .detect(
            &scan,
            &DetectOptions {
                keypoint_count: 64,
                descriptor: Some(DescriptorKind::Learned),
                ..Default::default()
            },
        )
        .unwrap();
    let d = found.descriptors.expect("descriptors");
    assert_eq!((d.len(), d.dim), (64, DESCRIPTOR_DIM));
    for i in 0..d.len() {
        let n: f32 = d.row(i).iter().map(|v| v * v).sum();
        assert!((n - 1.0).abs() < 1e-4);
    }
    // a model without one refuses the request, naming the field
    let plain = UsipDetector::random(usip::model::FpnConfig::tiny(), 1);
    assert!(plain.learned_descriptor().is_none());
    let e = plain
        .detect(
            &scan,
            &DetectOptions {
                keypoint_count: 16,
                descriptor: Some(DescriptorKind::Learned),
                ..Default::default()
            },
        )
        .unwrap_err();
    assert!(e.to_string().contains("descriptor"), "{e}");
}

/// A real scan and its keypoints turned by a yaw about the sensor: every descriptor stays, within
/// 1e-3 in the median row and 0.05 (L2, of at most 2) in 95% of rows; rows may differ more where
/// f32 rounding swaps two points at nearly one distance in a neighbourhood's order.
#[test]
fn the_descriptor_does_not_change_under_a_yaw_of_the_whole_cloud() {
    let detector = UsipDetector::load(&root().join("models/kitti-hdl64")).unwrap();
    let learned = match detector.learned_descriptor() {
        Some(d) => d.clone(),
        None => {
            let device = burn::tensor::Device::default();
            device.seed(5);
            LearnedDescriptor::from_net(&DescriptorNet::new(&device), 2.0)
        }
    };
    let scan = usip::cloud::read(&root().join("../shared/data/kitti-real/000000.bin")).unwrap();
    let voxels = usip::preprocess::voxel_downsample(&scan, 0.2).points;
    let found = detector
        .detect(
            &scan,
            &DetectOptions {
                keypoint_count: 128,
                ..Default::default()
            },
        )
        .unwrap();
    let at: Vec<[f32; 3]> = found.points.iter().map(|k| k.position).collect();
    let yaw = Rigid::from_yaw(2.1, [0.0; 3]);
    let support = SupportCloud::new(voxels.clone(), [0.0; 3]);
    let turned = SupportCloud::new(yaw.apply_all(&voxels), [0.0; 3]);
    // the served path computes only the normals its clusters read: the same descriptors
    let lazy = SupportCloud::new(voxels.clone(), [0.0; 3]);
    let served = learned.describe_with(
        &CloudTree::new(&lazy.points),
        |members| std::borrow::Cow::Owned(lazy.normals_covering(members)),
        &at,
    );
    let a = learned.describe(&CloudTree::new(&support.points), support.normals(), &at);
    assert_eq!(served, a, "lazily computed normals changed a descriptor");
    let b = learned.describe(
        &CloudTree::new(&turned.points),
        turned.normals(),
        &yaw.apply_all(&at),
    );
    let mut change: Vec<f32> = a
        .chunks(DESCRIPTOR_DIM)
        .zip(b.chunks(DESCRIPTOR_DIM))
        .map(|(x, y)| {
            x.iter()
                .zip(y)
                .map(|(u, v)| (u - v).powi(2))
                .sum::<f32>()
                .sqrt()
        })
        .collect();
    change.sort_by(f32::total_cmp);
    let median = change[change.len() / 2];
    let p95 = change[change.len() * 95 / 100];
    assert!(median < 1e-3, "median change {median}");
    assert!(p95 < 0.05, "95th percentile change {p95}");
}

/// The shipped descriptor on a simulated pair 3-5 m apart (a drive it never saw): keypoints that
/// lie within 0.5 m of each other under the true pose have nearer descriptors, on average, than
/// keypoints over 2 m apart.
#[test]
fn matched_keypoints_of_a_simulated_pair_have_nearer_descriptors() {
    let detector = UsipDetector::load(&root().join("models/kitti-hdl64")).unwrap();
    assert!(
        detector.learned_descriptor().is_some(),
        "the shipped model ships its descriptor"
    );
    let dir = tempfile::tempdir().unwrap();
    simulate(dir.path(), 1, 6);
    let seq = usip::kitti::OdometryRoot::open(dir.path())
        .unwrap()
        .sequence("00")
        .unwrap();
    let poses = seq.poses.clone().unwrap();
    let options = DetectOptions {
        keypoint_count: 128,
        descriptor: Some(DescriptorKind::Learned),
        ..Default::default()
    };
    let (i, j) = (0, 4);
    let detect = |k: usize| detector.detect(&seq.scan(k).unwrap(), &options).unwrap();
    let (a_full, b_full) = (detect(i), detect(j));
    let (a, b) = (&a_full, &b_full);
    let a_to_b = poses[j].inverse().compose(&poses[i]);
    let (da, db) = (
        a.descriptors.as_ref().unwrap(),
        b.descriptors.as_ref().unwrap(),
    );
    let (mut matched, mut unmatched) = (Vec::new(), Vec::new());
    for (p, ka) in a.points.iter().enumerate() {
        let q = a_to_b.apply(&ka.position);
        for (r, kb) in b.points.iter().enumerate() {
            let d = usip::geometry::dist2(&q, &kb.position).sqrt();
            let f: f32 = da
                .row(p)
                .iter()
                .zip(db.row(r))
                .map(|(x, y)| (x - y).powi(2))
                .sum::<f32>()
                .sqrt();
            if d < 0.5 {
                matched.push(f);
            } else if d > 2.0 {
                unmatched.push(f);
            }
        }
    }
    let mean = |v: &[f32]| v.iter().sum::<f32>() / v.len() as f32;
    assert!(matched.len() >= 10, "{} matched keypoints", matched.len());
    let (m, u) = (mean(&matched), mean(&unmatched));
    assert!(m < 0.7 * u, "matched {m:.3} against unmatched {u:.3}");

    // and the pair registers onto its true pose from them, with the service's defaults
    let r = usip::serve::register::register_detections(
        &a_full,
        &b_full,
        &usip::register::PairSettings::default(),
    )
    .unwrap();
    let t = r.transform;
    let truth = a_to_b;
    let dt = (0..3)
        .map(|i| (t[i][3] - truth.translation[i]).powi(2))
        .sum::<f64>()
        .sqrt();
    assert!(r.converged, "{}", r.reason);
    assert!(dt < 0.3, "translation off by {dt:.2} m");
}
