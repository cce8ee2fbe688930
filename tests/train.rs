//! Training: a resumed run continues exactly where the interrupted one stopped.

use std::path::Path;
use std::time::Duration;

use burn::tensor::Device;
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64Mcg;
use usip::cloud::{self, CloudFormat, PointCloud};
use usip::model::{Fpn, FpnConfig, ModelFiles};
use usip::train::{Augment, LrSchedule, TrainRun, TrainSettings, train};

/// burn's device RNG is process-wide: tests that seed it and initialise a network take turns.
static SEEDED_INIT: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn write_dataset(root: &Path) {
    for seq in ["00", "01"] {
        let dir = root.join("sequences").join(seq).join("velodyne");
        std::fs::create_dir_all(&dir).unwrap();
        for f in 0..3 {
            let mut rng = Pcg64Mcg::seed_from_u64(f * 7 + seq.len() as u64);
            let pts: Vec<[f32; 3]> = (0..2500)
                .map(|i| match i % 3 {
                    0 => [
                        rng.random_range(-15.0..15.0),
                        rng.random_range(-6.0..6.0),
                        -1.7,
                    ],
                    1 => [
                        rng.random_range(-15.0..15.0),
                        6.0,
                        rng.random_range(-1.7..3.0),
                    ],
                    _ => [
                        (i % 5) as f32 * 4.0 - 8.0 + rng.random_range(-0.5..0.5),
                        rng.random_range(-1.0..1.0),
                        rng.random_range(-1.7..0.5),
                    ],
                })
                .collect();
            std::fs::write(
                dir.join(format!("{f:06}.bin")),
                cloud::to_bytes(&PointCloud::new(pts), CloudFormat::KittiBin),
            )
            .unwrap();
        }
    }
}

fn run(data: &Path, out: &Path, steps: u64, resume: bool) -> TrainRun {
    TrainRun {
        settings: TrainSettings {
            fpn: FpnConfig::tiny(),
            batch: 2,
            steps,
            lr: LrSchedule {
                initial: 1e-3,
                halve_every: 2,
                min: 1e-5,
            },
            lambda: 0.01,
            augment: Augment::default(),
            seed: 5,
            validate_every: 0,
            validate_keypoints: 16,
            validate_epsilon: 0.5,
        },
        data: vec![data.to_path_buf()],
        validation_sequences: vec!["01".into()],
        out: out.to_path_buf(),
        resume,
        init: None,
        checkpoint_every: Duration::ZERO,
        command: "test".into(),
        model_name: "tiny-test".into(),
    }
}

fn weights(dir: &Path) -> Vec<f32> {
    let (fpn, _): (Fpn, _) = ModelFiles::new(dir).load(&Device::flex()).unwrap();
    let mut v = Vec::new();
    for l in fpn.head.linears.iter().chain(&fpn.pointnet1.linears) {
        v.extend(
            l.weight
                .val()
                .into_data()
                .convert::<f32>()
                .try_into_vec::<f32>()
                .unwrap(),
        );
    }
    v
}

#[test]
fn resume_continues_exactly_and_the_model_is_written() {
    let _turn = SEEDED_INIT.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    write_dataset(&data);
    let straight = dir.path().join("straight");
    let manifest = train(&run(&data, &straight, 4, false)).unwrap();
    assert_eq!(manifest.provenance.steps, 4);
    assert!(manifest.provenance.metrics["validation_repeatability"].is_number());
    let log = std::fs::read_to_string(straight.join("log.jsonl")).unwrap();
    assert_eq!(log.lines().count(), 4);

    let split = dir.path().join("split");
    train(&run(&data, &split, 2, false)).unwrap();
    // a second start without --resume refuses to overwrite the checkpoint
    assert!(train(&run(&data, &split, 4, false)).is_err());
    train(&run(&data, &split, 4, true)).unwrap();
    assert_eq!(
        weights(&straight),
        weights(&split),
        "resumed run diverged from the straight run"
    );
    let log = std::fs::read_to_string(split.join("log.jsonl")).unwrap();
    let steps: Vec<u64> = log
        .lines()
        .map(|l| {
            serde_json::from_str::<serde_json::Value>(l).unwrap()["step"]
                .as_u64()
                .unwrap()
        })
        .collect();
    assert_eq!(steps, vec![1, 2, 3, 4]);
    // --steps equal to the checkpoint's exports it unchanged; fewer steps are refused
    let before = weights(&split);
    train(&run(&data, &split, 4, true)).unwrap();
    assert_eq!(weights(&split), before);
    assert!(train(&run(&data, &split, 3, true)).is_err());

    // --init starts from a model's weights: zero steps export them unchanged, more steps move
    // them, and a model of another configuration is refused.
    let warm = |out: &str, steps: u64| TrainRun {
        init: Some(split.clone()),
        ..run(&data, &dir.path().join(out), steps, false)
    };
    train(&warm("zero", 0)).unwrap();
    assert_eq!(weights(&dir.path().join("zero")), before);
    train(&warm("tuned", 2)).unwrap();
    assert_ne!(weights(&dir.path().join("tuned")), before);
    let mut other = warm("other", 1);
    other.settings.fpn.head = vec![8];
    let e = train(&other).unwrap_err().to_string();
    assert!(e.contains("--init"), "{e}");
}

/// The paper's configuration stays trainable: one forward/backward/Adam step on one pair.
#[test]
fn paper_configuration_takes_a_training_step() {
    let _turn = SEEDED_INIT.lock().unwrap_or_else(|e| e.into_inner());
    use burn::optim::AdamConfig;
    use usip::train::{make_pair, train_step};
    let mut rng = Pcg64Mcg::seed_from_u64(3);
    let pts: Vec<[f32; 3]> = (0..40_000)
        .map(|i| match i % 3 {
            0 => [
                rng.random_range(-30.0..30.0),
                rng.random_range(-10.0..10.0),
                -1.7,
            ],
            1 => [
                rng.random_range(-30.0..30.0),
                10.0,
                rng.random_range(-1.7..5.0),
            ],
            _ => [
                rng.random_range(-30.0..30.0),
                rng.random_range(-10.0..10.0),
                rng.random_range(-1.7..1.0),
            ],
        })
        .collect();
    let config = FpnConfig::paper();
    let pair = make_pair(
        &PointCloud::new(pts),
        &config,
        &Augment::default(),
        &mut rng,
    );
    let device = Device::flex().autodiff();
    device.seed(1);
    let fpn = Fpn::new(&config, &device);
    let mut optim = AdamConfig::new().init();
    let before: Vec<f32> = fpn.head.linears[0]
        .weight
        .val()
        .into_data()
        .convert::<f32>()
        .try_into_vec()
        .unwrap();
    let (fpn, stats) = train_step(fpn, &mut optim, &[pair], 1e-3, 0.01, &device);
    assert!(
        stats.loss.is_finite() && stats.mean_sigma > 0.0,
        "{stats:?}"
    );
    let after: Vec<f32> = fpn.head.linears[0]
        .weight
        .val()
        .into_data()
        .convert::<f32>()
        .try_into_vec()
        .unwrap();
    assert_ne!(before, after, "Adam did not update the weights");
}
