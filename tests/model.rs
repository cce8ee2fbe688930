//! The FPN, its model files and the USIP detector, end to end on the CPU.

use std::path::PathBuf;

use burn::tensor::{Device, Int, Tensor, TensorData};
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64Mcg;
use usip::cloud::{self, PointCloud};
use usip::detect::{
    DetectError, DetectOptions, Detector, Keypoint, ProposalShift, UsipDetector,
    proposal_difference, select_keypoints,
};
use usip::inference::{Matmul, tiles_available};
use usip::model::{Fpn, FpnBatch, FpnConfig, ModelError, ModelFiles, Provenance, segment_max};
use usip::pipeline::{SampledCloud, build_graph, sample_cloud};

fn kitti(name: &str) -> Option<PathBuf> {
    let p = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../shared/data/kitti-real")
        .join(name);
    if p.is_file() {
        Some(p)
    } else {
        usip::require::skip("kitti-real", &format!("{} is absent", p.display()));
        None
    }
}

/// A street-like synthetic scene: ground, two walls and some boxes.
fn scene(n: usize, seed: u64) -> PointCloud {
    let mut rng = Pcg64Mcg::seed_from_u64(seed);
    let pts = (0..n)
        .map(|i| match i % 4 {
            0 => [
                rng.random_range(-20.0..20.0),
                rng.random_range(-8.0..8.0),
                -1.7,
            ],
            1 => [
                rng.random_range(-20.0..20.0),
                8.0,
                rng.random_range(-1.7..4.0),
            ],
            2 => [
                rng.random_range(-20.0..20.0),
                -8.0,
                rng.random_range(-1.7..4.0),
            ],
            _ => {
                let c = [(i % 7) as f32 * 4.0 - 12.0, (i % 3) as f32 * 3.0 - 3.0];
                [
                    c[0] + rng.random_range(-1.0..1.0),
                    c[1] + rng.random_range(-0.8..0.8),
                    rng.random_range(-1.7..0.0),
                ]
            }
        })
        .collect();
    PointCloud::new(pts)
}

fn sampled(config: &FpnConfig, seed: u64) -> SampledCloud {
    let mut rng = Pcg64Mcg::seed_from_u64(seed);
    sample_cloud(
        &scene(4000, seed),
        config.voxel,
        config.points,
        config.normal_neighbors,
        &mut rng,
    )
    .0
}

fn to_vec(t: Tensor<2>) -> Vec<f32> {
    t.into_data().convert::<f32>().try_into_vec().unwrap()
}

#[test]
fn fpn_is_translation_equivariant() {
    let config = FpnConfig::tiny();
    let device = Device::flex();
    device.seed(1);
    let fpn = Fpn::new(&config, &device);
    let base = sampled(&config, 3);
    let t = [13.5f32, -7.25, 2.0];
    let mut moved = base.clone();
    moved
        .points
        .iter_mut()
        .for_each(|p| (0..3).for_each(|d| p[d] += t[d]));

    let (a, _) = build_graph(&base, &config, &mut Pcg64Mcg::seed_from_u64(9), |_| {});
    let (b, _) = build_graph(&moved, &config, &mut Pcg64Mcg::seed_from_u64(9), |_| {});
    assert_eq!(
        a.segment, b.segment,
        "grouping must not depend on the translation"
    );
    let oa = fpn.forward(&FpnBatch::new(&[&a], &device));
    let ob = fpn.forward(&FpnBatch::new(&[&b], &device));
    let (ka, kb) = (to_vec(oa.keypoints), to_vec(ob.keypoints));
    for (i, (x, y)) in ka.iter().zip(&kb).enumerate() {
        assert!(
            (y - x - t[i % 3]).abs() < 2e-3,
            "keypoint coord {i}: {x} + {} != {y}",
            t[i % 3]
        );
    }
    for (x, y) in to_vec(oa.sigmas).iter().zip(to_vec(ob.sigmas)) {
        assert!((x - y).abs() < 1e-4 * x.abs().max(1.0), "sigma {x} vs {y}");
        assert!(*x > 0.0);
    }
}

#[test]
fn segment_max_values_and_gradient_go_only_to_the_max() {
    let device = Device::flex().autodiff();
    let x = Tensor::<2>::from_data(
        TensorData::new(vec![1.0f32, -2.0, 3.0, 5.0, -1.0, 4.0, 0.5, 0.25], [4, 2]),
        &device,
    )
    .require_grad();
    let seg = Tensor::<1, Int>::from_data(TensorData::new(vec![0i32, 0, 1, 1], [4]), &device);
    let out = segment_max(x.clone(), &seg, 2);
    assert_eq!(to_vec(out.clone()), vec![3.0, 5.0, 0.5, 4.0]);
    let weights = Tensor::<2>::from_data(
        TensorData::new(vec![1.0f32, 10.0, 100.0, 1000.0], [2, 2]),
        &device,
    );
    let grads = (out * weights).sum().backward();
    let g = to_vec(x.grad(&grads).unwrap());
    assert_eq!(g, vec![0.0, 0.0, 1.0, 10.0, 0.0, 1000.0, 100.0, 0.0]);
}

#[test]
fn batch_of_clouds_equals_single_forwards() {
    let config = FpnConfig::tiny();
    let detector = UsipDetector::random(config.clone(), 5);
    let clouds: Vec<PointCloud> = (0..3).map(|s| scene(3000, 20 + s)).collect();
    let opts: Vec<DetectOptions> = (0..3)
        .map(|s| DetectOptions {
            keypoint_count: 32,
            seed: s,
            ..Default::default()
        })
        .collect();
    let refs: Vec<&PointCloud> = clouds.iter().collect();
    let batched = detector.detect_batch(&refs, &opts);
    for ((c, o), b) in clouds.iter().zip(&opts).zip(batched) {
        let single = detector.detect(c, o).unwrap();
        let b = b.unwrap();
        assert_eq!(
            single.points, b.points,
            "batched result differs from single"
        );
        assert_eq!(b.points.len(), 32);
        assert!(b.points.windows(2).all(|w| w[0].sigma <= w[1].sigma));
    }
    // same seed, bitwise same keypoints; another seed, other keypoints
    let again = detector.detect(&clouds[0], &opts[0]).unwrap();
    assert_eq!(
        again.points,
        detector.detect(&clouds[0], &opts[0]).unwrap().points
    );
    let other = detector.detect(&clouds[0], &opts[1]).unwrap();
    assert_ne!(again.points, other.points);
}

#[test]
fn options_and_clouds_are_validated() {
    let detector = UsipDetector::random(FpnConfig::tiny(), 1);
    let cloud = scene(3000, 1);
    let opt = |k, t, r| DetectOptions {
        keypoint_count: k,
        sigma_threshold: t,
        nms_radius: r,
        seed: 0,
        ..Default::default()
    };
    assert!(matches!(
        detector.detect(&cloud, &opt(0, None, 0.0)),
        Err(DetectError::KeypointCount { got: 0, max: 64 })
    ));
    assert!(matches!(
        detector.detect(&cloud, &opt(65, None, 0.0)),
        Err(DetectError::KeypointCount { .. })
    ));
    assert!(matches!(
        detector.detect(&cloud, &opt(8, Some(f32::NAN), 0.0)),
        Err(DetectError::SigmaThreshold { .. })
    ));
    assert!(matches!(
        detector.detect(&cloud, &opt(8, Some(-1.0), 0.0)),
        Err(DetectError::SigmaThreshold { .. })
    ));
    assert!(matches!(
        detector.detect(&cloud, &opt(8, None, -0.5)),
        Err(DetectError::NmsRadius { .. })
    ));
    let few = PointCloud::new(cloud.points[..10].to_vec());
    assert!(matches!(
        detector.detect(&few, &opt(8, None, 0.0)),
        Err(DetectError::Cloud(cloud::CloudError::TooFewPoints {
            got: 10,
            min: 64
        }))
    ));
    let mut bad = cloud.clone();
    bad.points[77][1] = f32::NAN;
    assert!(matches!(
        detector.detect(&bad, &opt(8, None, 0.0)),
        Err(DetectError::Cloud(cloud::CloudError::NonFinite {
            index: 77
        }))
    ));
    // the threshold keeps only sigmas below it; NMS spreads the keypoints out
    let all = detector.detect(&cloud, &opt(64, None, 0.0)).unwrap();
    let t = all.points[20].sigma;
    let below = detector.detect(&cloud, &opt(64, Some(t), 0.0)).unwrap();
    assert!(below.points.iter().all(|k| k.sigma < t) && below.points.len() <= 20);
    assert_eq!(below.proposals, 64);
    let spread = detector.detect(&cloud, &opt(64, None, 3.0)).unwrap();
    for (i, a) in spread.points.iter().enumerate() {
        for b in &spread.points[i + 1..] {
            assert!(usip::geometry::dist2(&a.position, &b.position) >= 9.0);
        }
    }
}

#[test]
fn model_files_round_trip_and_refuse_damage() {
    let dir = tempfile::tempdir().unwrap();
    let config = FpnConfig::tiny();
    let device = Device::flex();
    device.seed(4);
    let fpn = Fpn::new(&config, &device);
    let files = ModelFiles::new(dir.path().join("m"));
    let manifest = files
        .save(&fpn, "test", "1.0.0", &config, Provenance::default())
        .unwrap();
    let (loaded, read) = files.load(&device).unwrap();
    assert_eq!(read, manifest);
    let prepared = build_graph(
        &sampled(&config, 2),
        &config,
        &mut Pcg64Mcg::seed_from_u64(1),
        |_| {},
    )
    .0;
    let batch = FpnBatch::new(&[&prepared], &device);
    assert_eq!(
        to_vec(fpn.forward(&batch).keypoints),
        to_vec(loaded.forward(&batch).keypoints)
    );

    let weights = std::fs::read(files.weights_path()).unwrap();
    // truncated
    std::fs::write(files.weights_path(), &weights[..weights.len() / 2]).unwrap();
    assert!(matches!(
        files.load(&device),
        Err(ModelError::Checksum { .. })
    ));
    // corrupt
    let mut flipped = weights.clone();
    flipped[weights.len() / 3] ^= 0x40;
    std::fs::write(files.weights_path(), &flipped).unwrap();
    assert!(matches!(
        files.load(&device),
        Err(ModelError::Checksum { .. })
    ));
    // weights of another configuration, with a consistent checksum
    std::fs::write(files.weights_path(), &weights).unwrap();
    let mut other = manifest.clone();
    other.config = FpnConfig::small();
    std::fs::write(files.manifest_path(), serde_json::to_vec(&other).unwrap()).unwrap();
    let err = files.load(&device).unwrap_err();
    assert!(matches!(err, ModelError::Mismatch { .. }), "{err}");
    // malformed manifest, missing directory
    std::fs::write(files.manifest_path(), b"{ not json").unwrap();
    assert!(matches!(
        files.load(&device),
        Err(ModelError::Manifest { .. })
    ));
    assert!(matches!(
        ModelFiles::new(dir.path().join("absent")).load(&device),
        Err(ModelError::Missing(_))
    ));
}

#[test]
fn paper_configuration_detects_on_a_real_kitti_scan() {
    let Some(path) = kitti("000000.bin") else {
        return;
    };
    let cloud = cloud::read(&path).unwrap();
    let detector = UsipDetector::random(FpnConfig::paper(), 7);
    let kps = detector.detect(&cloud, &DetectOptions::default()).unwrap();
    assert_eq!(kps.points.len(), 128);
    assert_eq!(kps.proposals, 512);
    assert!(
        kps.points
            .iter()
            .all(|k| k.sigma.is_finite() && k.sigma > 0.0)
    );
    let (lo, hi) = cloud.bounds().unwrap();
    for k in &kps.points {
        for d in 0..3 {
            assert!(k.position[d] >= lo[d] - 1.0 && k.position[d] <= hi[d] + 1.0);
        }
    }
}

/// Gives every batch norm of the network non-trivial statistics and affine weights, so folding
/// them into the linear layers is actually exercised.
fn perturb_batch_norms(fpn: &mut Fpn, seed: u64, device: &Device) {
    use burn::module::{Param, RunningState};
    let mut rng = Pcg64Mcg::seed_from_u64(seed);
    let mut random = |n: usize, lo: f32, hi: f32| {
        let v: Vec<f32> = (0..n).map(|_| rng.random_range(lo..hi)).collect();
        Tensor::<1>::from_data(TensorData::new(v, [n]), device)
    };
    for mlp in [
        &mut fpn.pointnet1,
        &mut fpn.pointnet2,
        &mut fpn.knn1,
        &mut fpn.knn2,
        &mut fpn.head,
    ] {
        for bn in &mut mlp.norms {
            let [n] = bn.gamma.dims();
            bn.gamma = Param::from_tensor(random(n, 0.5, 1.5));
            bn.beta = Param::from_tensor(random(n, -0.3, 0.3));
            bn.running_mean = RunningState::new(random(n, -0.5, 0.5));
            bn.running_var = RunningState::new(random(n, 0.2, 2.0));
        }
    }
}

/// The folded path on each of `kernels` against burn's forward, on the same prepared clouds.
fn assert_same_proposals(detector: &mut UsipDetector, clouds: &[PointCloud], kernels: &[Matmul]) {
    let prepared: Vec<_> = clouds
        .iter()
        .enumerate()
        .map(|(i, c)| {
            let options = DetectOptions {
                seed: i as u64,
                keypoint_count: detector.config().nodes,
                ..Default::default()
            };
            detector.prepare(c, &options).unwrap().0
        })
        .collect();
    let refs: Vec<_> = prepared.iter().collect();
    let reference = detector.propose_reference(&refs).unwrap();
    for &matmul in kernels {
        detector.set_matmul(matmul);
        if matmul == Matmul::Tiles && tiles_available() {
            assert!(detector.tiled_layers() > 0, "tiles forced but none used");
        }
        let fast = detector.propose(&refs).unwrap();
        assert_eq!(fast.len(), clouds.len());
        assert!(fast.iter().all(|f| f.len() == detector.config().nodes));
        let worst = proposal_difference(&fast, &reference);
        eprintln!(
            "{matmul:?} ({} tiled layers): worst relative difference {worst:.2e}",
            detector.tiled_layers()
        );
        assert!(
            worst <= 1e-4,
            "folded CPU forward ({matmul:?}) differs from burn's by {worst}"
        );
        // Not vacuous: the proposals moved away from the cluster means and sigmas vary.
        let sig: Vec<f32> = fast[0].iter().map(|k| k.sigma).collect();
        assert!(sig.iter().any(|&s| (s - sig[0]).abs() > 1e-6));
    }
}

#[test]
fn folded_forward_equals_burn_forward_with_trained_batch_norms() {
    let device = Device::default();
    // tiny again after small: the workers' buffers, kept across forwards, are then larger than
    // a block needs, and only their first rows may be read.
    for (config, seed) in [
        (FpnConfig::tiny(), 3),
        (FpnConfig::small(), 4),
        (FpnConfig::tiny(), 5),
    ] {
        device.seed(seed);
        let mut fpn = Fpn::new(&config, &device);
        perturb_batch_norms(&mut fpn, seed, &device);
        let manifest = usip::model::ModelManifest {
            format: usip::model::MANIFEST_FORMAT,
            name: "perturbed".into(),
            version: "0".into(),
            config: config.clone(),
            provenance: Provenance::default(),
            weights_sha256: String::new(),
            descriptor: None,
        };
        let mut detector = UsipDetector::from_parts(fpn, manifest, device.clone());
        // A batch of three clouds, so block boundaries fall between clouds too.
        let clouds: Vec<PointCloud> = (0..3).map(|s| scene(12_000, 40 + s)).collect();
        assert_same_proposals(&mut detector, &clouds, &[Matmul::F32, Matmul::Tiles]);
    }
}

#[test]
fn folded_forward_equals_burn_forward_for_the_shipped_model_on_real_scans() {
    let mut detector = UsipDetector::load(&usip::model::default_model_dir()).unwrap();
    let Some(a) = kitti("000000.bin") else { return };
    let Some(b) = kitti("000001.bin") else { return };
    let clouds = vec![cloud::read(&a).unwrap(), cloud::read(&b).unwrap()];
    assert_same_proposals(&mut detector, &clouds, &[Matmul::F32]);
}

/// The proposals of detectors `a` and `b` on the real scan `name` (None without the data),
/// both from one preparation, so only their networks differ.
fn real_proposals(
    name: &str,
    a: &UsipDetector,
    b: &UsipDetector,
    options: &DetectOptions,
) -> Option<(Vec<Keypoint>, Vec<Keypoint>)> {
    let cloud = cloud::read(&kitti(name)?).unwrap();
    let (prepared, _) = b.prepare(&cloud, options).unwrap();
    let propose = |d: &UsipDetector| d.propose(&[&prepared]).unwrap().pop().unwrap();
    Some((propose(a), propose(b)))
}

/// How many of the keypoints `options` picks from proposals `a` are `near` one it picks from `b`.
fn picked_alike(
    a: Vec<Keypoint>,
    b: Vec<Keypoint>,
    options: &DetectOptions,
    near: impl Fn(&[f32; 3], &[f32; 3]) -> bool,
) -> usize {
    let (a, b) = (select_keypoints(a, options), select_keypoints(b, options));
    a.iter()
        .filter(|k| b.iter().any(|q| near(&k.position, &q.position)))
        .count()
}

/// What auto's check promises, on real scans rather than its calibration scene: it keeps the
/// tiles for the shipped model, every proposal of a raw KITTI scan stays within the tile
/// tolerance of f32's, and the 128 keypoints picked are the same ones.
#[test]
fn the_tiles_auto_keeps_move_no_real_proposal_past_the_tolerance() {
    if !tiles_available() {
        return usip::require::skip("amx", "this machine has no usable AMX-BF16 tiles");
    }
    let auto = UsipDetector::load(&usip::model::default_model_dir()).unwrap();
    // What the docs' speed figures rest on: the shipped model passes the check.
    assert!(
        auto.tiled_layers() > 0,
        "auto keeps the shipped model in f32: {:?}",
        auto.tile_shift()
    );
    let mut plain = auto.clone();
    plain.set_matmul(Matmul::F32);
    let options = DetectOptions {
        keypoint_count: 128,
        ..Default::default()
    };
    let mut checked = 0;
    for name in ["000000.bin", "000003.bin"] {
        let Some((tiled, exact)) = real_proposals(name, &auto, &plain, &options) else {
            return;
        };
        let shift = ProposalShift::between(&tiled, &exact);
        eprintln!("{name}: {shift:?}");
        assert!(shift.within_tile_tolerance(), "{name}: {shift:?}");
        assert!(shift.moved > 0.0, "the tiles ran: some rounding differs");
        let near = |p: &[f32; 3], q: &[f32; 3]| (0..3).all(|k| (p[k] - q[k]).abs() < 5e-3);
        let same = picked_alike(tiled, exact, &options, near);
        assert!(same >= 126, "{name}: {same} of 128 keypoints kept");
        checked += 1;
    }
    assert_eq!(checked, 2);
}

#[test]
fn auto_matmul_keeps_the_tiles_only_where_calibration_finds_them_within_tolerance() {
    if !tiles_available() {
        return usip::require::skip("amx", "this machine has no usable AMX-BF16 tiles");
    }
    let random = UsipDetector::random(FpnConfig::paper(), 1);
    let shipped = UsipDetector::load(&usip::model::default_model_dir()).unwrap();
    for (name, detector) in [("random paper", &random), ("shipped", &shipped)] {
        let shift = detector.tile_shift().expect("auto measured the tiles");
        eprintln!(
            "{name}: calibration shift {shift:?}, {} tiled layers",
            detector.tiled_layers()
        );
        assert_eq!(detector.tiled_layers() > 0, shift.within_tile_tolerance());
    }
    // An untrained network does not amplify the tiles' rounding: it keeps them.
    assert!(random.tiled_layers() > 0);
    let mut forced = UsipDetector::random(FpnConfig::paper(), 1);
    forced.set_matmul(Matmul::F32);
    assert_eq!((forced.tiled_layers(), forced.tile_shift()), (0, None));
    forced.set_matmul(Matmul::Tiles);
    assert_eq!(forced.tiled_layers(), random.tiled_layers());
    assert_eq!(forced.tile_shift(), None);
}

/// int8 runs only on a calibration made for these weights, and reports how many of the
/// calibration scene's proposals it keeps within 2 cm of f32's: the shipped model's fall short
/// (8 bits move most of them, docs/performance.md); f32 again gives f32's proposals exactly.
#[test]
fn int8_runs_only_on_a_matching_calibration_and_reports_its_share() {
    use usip::detect::{INT8_FORMAT, Int8Calibration, Precision, calibration_scene};
    let mut detector = UsipDetector::load(&usip::model::default_model_dir()).unwrap();
    let scene = calibration_scene(8192);
    let options = DetectOptions {
        keypoint_count: 256,
        ..Default::default()
    };
    let f32_points = detector.detect(&scene, &options).unwrap().points;
    let ranges = detector
        .calibrate_int8(std::slice::from_ref(&scene))
        .unwrap();
    assert_eq!(ranges.len(), 16, "every layer of the small configuration");
    assert!(ranges.iter().filter(|r| r.is_some()).count() >= 14);
    let calibration = Int8Calibration {
        format: INT8_FORMAT,
        command: "test".into(),
        data: "calibration scene".into(),
        clouds: 1,
        weights_sha256: detector.manifest().weights_sha256.clone(),
        ranges,
    };
    let e = detector.set_precision(Precision::Int8, None).unwrap_err();
    assert!(e.contains("usip quantize"), "{e}");
    let wrong = Int8Calibration {
        weights_sha256: "0".repeat(64),
        ..calibration.clone()
    };
    let e = detector
        .set_precision(Precision::Int8, Some(&wrong))
        .unwrap_err();
    assert!(e.contains("calibrated for weights"), "{e}");
    let short = Int8Calibration {
        ranges: calibration.ranges[..3].to_vec(),
        ..calibration.clone()
    };
    assert!(
        detector
            .set_precision(Precision::Int8, Some(&short))
            .is_err()
    );

    let share = detector
        .set_precision(Precision::Int8, Some(&calibration))
        .unwrap()
        .expect("int8 measured on the calibration scene");
    assert_eq!(detector.int8_layers(), 14, "layers of 16 inputs or more");
    let int8_points = detector.detect(&scene, &options).unwrap().points;
    assert_ne!(int8_points, f32_points, "int8 ran");
    eprintln!("int8 share within 2 cm on the calibration scene: {share:.3}");
    assert!(share < usip::detect::AUTO_SHARE, "int8 got better: {share}");
    detector.set_precision(Precision::F32, None).unwrap();
    assert_eq!(detector.int8_layers(), 0);
    assert_eq!(
        detector.detect(&scene, &options).unwrap().points,
        f32_points
    );
}

/// The proof the issue asks of a quantised network, on real scans: int16 keeps at least 95% of
/// the shipped model's proposals within 2 cm of f32's, matched by proposal (the same node's),
/// and picks nearly the same 128 keypoints.
#[test]
fn int16_keeps_the_shipped_models_real_proposals_within_2_cm() {
    use usip::detect::{AUTO_DISTANCE, Precision, share_within};
    let mut plain =
        UsipDetector::load_with(&usip::model::default_model_dir(), Matmul::F32).unwrap();
    let mut int16 = plain.clone();
    let calibration_share = int16
        .set_precision(Precision::Int16, None)
        .unwrap()
        .expect("int16 measured on the calibration scene");
    assert_eq!(int16.int16_layers(), 14, "layers of 16 inputs or more");
    assert!(
        calibration_share >= usip::detect::AUTO_SHARE,
        "{calibration_share}"
    );
    let options = DetectOptions {
        keypoint_count: 128,
        ..Default::default()
    };
    let mut checked = 0;
    for name in ["000000.bin", "000003.bin"] {
        let Some((quantised, exact)) = real_proposals(name, &int16, &plain, &options) else {
            return;
        };
        assert_ne!(quantised, exact, "int16 ran");
        let share = share_within(&quantised, &exact, AUTO_DISTANCE);
        let near =
            |p: &[f32; 3], q: &[f32; 3]| usip::geometry::dist2(p, q) <= AUTO_DISTANCE.powi(2);
        let same = picked_alike(quantised, exact, &options, near);
        eprintln!("{name}: {share:.4} of the proposals within 2 cm, {same} of 128 keypoints");
        assert!(share >= 0.95, "{name}: {share}");
        assert!(same >= 120, "{name}: {same} of 128 keypoints kept");
        checked += 1;
    }
    assert_eq!(checked, 2);
    // f32 again is f32 exactly
    int16.set_precision(Precision::F32, None).unwrap();
    assert_eq!(int16.int16_layers(), 0);
    plain.set_precision(Precision::F32, None).unwrap();
    let scene = usip::detect::calibration_scene(8192);
    assert_eq!(
        int16.detect(&scene, &options).unwrap().points,
        plain.detect(&scene, &options).unwrap().points
    );
}

/// auto runs int16 where f32 FMA would run the network and its check holds, and leaves AMX
/// tiles in place where they run it (they are faster there).
#[test]
fn auto_precision_runs_int16_only_where_no_tiles_run() {
    use usip::detect::Precision;
    let mut f32_fma =
        UsipDetector::load_with(&usip::model::default_model_dir(), Matmul::F32).unwrap();
    let share = f32_fma
        .set_precision(Precision::Auto, None)
        .unwrap()
        .expect("auto measured int16");
    assert!(share >= usip::detect::AUTO_SHARE, "{share}");
    assert_eq!((f32_fma.int16_layers(), f32_fma.tiled_layers()), (14, 0));
    if !tiles_available() {
        return usip::require::skip("amx", "this machine has no usable AMX-BF16 tiles");
    }
    let mut tiled = UsipDetector::load(&usip::model::default_model_dir()).unwrap();
    let layers = tiled.tiled_layers();
    assert!(layers > 0);
    assert_eq!(tiled.set_precision(Precision::Auto, None).unwrap(), None);
    assert_eq!((tiled.int16_layers(), tiled.tiled_layers()), (0, layers));
    // int16 asked for outright replaces the tiles, and f32 brings them back
    tiled.set_precision(Precision::Int16, None).unwrap();
    assert_eq!((tiled.int16_layers(), tiled.tiled_layers()), (14, 0));
    tiled.set_precision(Precision::F32, None).unwrap();
    assert_eq!((tiled.int16_layers(), tiled.tiled_layers()), (0, layers));
}

#[test]
fn the_detector_tests_pass_with_only_the_portable_kernels() {
    usip::kernels::rerun_tests_portable(
        &[
            "folded_forward_equals_burn_forward",
            "paper_configuration_detects_on_a_real_kitti_scan",
            "int16_keeps_the_shipped_models_real_proposals_within_2_cm",
            "batch_of_clouds_equals_single_forwards",
        ],
        &["portable_kernels"],
    );
}
