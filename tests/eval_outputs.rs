//! An end-to-end evaluation on synthetic pairs: the report's values are sane and its Markdown,
//! JSON and plots are written and parse back.

use std::path::Path;

use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64Mcg;
use usip::cloud::{PointCloud, write};
use usip::eval::{EvalConfig, EvalReport, detector_by_name, evaluate, write_plots};
use usip::geometry::Rigid;

/// A small street-like scene: ground, a few boxes and poles, as (x, y, z) samples.
fn scene(rng: &mut impl Rng) -> Vec<[f32; 3]> {
    let mut pts = Vec::new();
    for _ in 0..6000 {
        pts.push([
            rng.random_range(-20.0..20.0),
            rng.random_range(-20.0..20.0),
            -1.7,
        ]);
    }
    for c in [[5.0f32, 4.0], [-8.0, 6.0], [3.0, -9.0], [-6.0, -5.0]] {
        for _ in 0..1200 {
            let (u, v, w) = (
                rng.random_range(0.0..3.0f32),
                rng.random_range(0.0..2.0f32),
                rng.random_range(-1.7..0.3f32),
            );
            // on the box walls
            match rng.random_range(0..4) {
                0 => pts.push([c[0] + u, c[1], w]),
                1 => pts.push([c[0] + u, c[1] + 2.0, w]),
                2 => pts.push([c[0], c[1] + v, w]),
                _ => pts.push([c[0] + 3.0, c[1] + v, w]),
            }
        }
    }
    pts
}

#[test]
fn evaluation_writes_parseable_tables_and_plots() {
    let dir = tempfile::tempdir().unwrap();
    let mut rng = Pcg64Mcg::seed_from_u64(9);
    let world = scene(&mut rng);
    let t = Rigid::from_yaw(0.2, [1.5, -0.5, 0.0]);
    write(&PointCloud::new(world.clone()), &dir.path().join("a.bin")).unwrap();
    write(
        &PointCloud::new(t.apply_all(&world)),
        &dir.path().join("b.bin"),
    )
    .unwrap();
    let m = t.to_3x4();
    let line: Vec<String> = m.iter().map(|v| format!("{v}")).collect();
    std::fs::write(
        dir.path().join("pairs.txt"),
        format!("a.bin b.bin 1 0 {}\n", line.join(" ")),
    )
    .unwrap();

    let pairs = usip::kitti::read_pairs_file(&dir.path().join("pairs.txt"), 0).unwrap();
    let detectors: Vec<_> = ["random", "random-raw", "harris3d"]
        .iter()
        .map(|n| detector_by_name(n, None).unwrap())
        .collect();
    let config = EvalConfig {
        keypoints: vec![8, 64],
        noise: vec![0.0, 0.3],
        downsample: vec![1, 4],
        sweep_keypoints: 32,
        timing_clouds: 2,
        ..Default::default()
    };
    let report = evaluate(&pairs, &detectors, &config, &|| {}).unwrap();
    assert_eq!(report.pairs, 1);
    assert_eq!(report.by_keypoints.len(), 3);
    for curve in report
        .by_keypoints
        .iter()
        .chain(&report.by_noise)
        .chain(&report.by_downsample)
    {
        for p in &curve.points {
            assert!(
                (0.0..=1.0).contains(&p.repeatability) && (0.0..=1.0).contains(&p.symmetric),
                "{p:?}"
            );
        }
    }
    // random samples of the 10,800 points rarely land within 0.5 m of each other, while
    // Harris finds the same box corners in both clouds
    let (random, harris) = (&report.by_keypoints[0], &report.by_keypoints[2]);
    assert!(random.points[0].repeatability < 0.3, "{random:?}");
    assert!(
        harris.points[0].repeatability > random.points[0].repeatability + 0.2,
        "{harris:?}"
    );
    assert_eq!(report.timing.len(), 3);
    assert!(
        report
            .timing
            .iter()
            .all(|t| t.clouds == 2 && t.median_seconds.is_some())
    );

    let out = dir.path().join("out");
    let files = report.write_tables(&out).unwrap();
    let json = std::fs::read_to_string(out.join("repeatability.json")).unwrap();
    let back: EvalReport = serde_json::from_str(&json).unwrap();
    // serde_json may read a float back one ulp off, so compare numbers with a tolerance
    let close = |a: f64, b: f64| (a - b).abs() <= 1e-12 * a.abs().max(b.abs()).max(1.0);
    assert_eq!(
        (back.pairs, back.sweep_keypoints, back.seed),
        (report.pairs, report.sweep_keypoints, report.seed)
    );
    let sweeps = |r: &EvalReport| {
        [
            r.by_keypoints.clone(),
            r.by_noise.clone(),
            r.by_downsample.clone(),
        ]
        .concat()
    };
    for (a, b) in sweeps(&back).iter().zip(&sweeps(&report)) {
        assert_eq!(a.detector, b.detector);
        assert_eq!(a.points.len(), b.points.len());
        for (p, q) in a.points.iter().zip(&b.points) {
            assert!(
                close(p.x, q.x)
                    && close(p.repeatability, q.repeatability)
                    && close(p.symmetric, q.symmetric)
            );
            assert!(close(p.proposals, q.proposals));
        }
    }
    for (a, b) in back.timing.iter().zip(&report.timing) {
        assert_eq!((&a.detector, a.clouds), (&b.detector, b.clouds));
        assert!(close(a.median_seconds.unwrap(), b.median_seconds.unwrap()));
    }
    let md = std::fs::read_to_string(out.join("repeatability.md")).unwrap();
    assert!(md.contains("| detector | 8 | 64 |"), "{md}");
    assert!(md.contains("| detector | 0 | 0.3 |"), "{md}");
    assert!(md.contains("| harris3d |"));
    assert_eq!(files.len(), 2);

    let plots = write_plots(&report, &out).unwrap();
    assert_eq!(
        usip::plot::ensure_font(),
        Path::new(usip::plot::FONT_PATH).exists()
    );
    assert_eq!(plots.len(), 6);
    for p in &plots {
        let bytes = std::fs::read(p).unwrap();
        if p.extension().unwrap() == "png" {
            assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n");
        } else {
            let text = String::from_utf8(bytes).unwrap();
            assert!(text.starts_with("<svg") && text.trim_end().ends_with("</svg>"));
        }
    }
}
