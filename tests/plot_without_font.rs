//! Plots and renderings drawn without any registered font (this test binary never registers
//! one) must come out without text instead of failing.

use usip::eval::{Curve, CurvePoint, EvalReport, Panel, render_birdseye, write_plots_with};

#[test]
fn plots_without_text_do_not_fail() {
    let curve = |d: &str| Curve {
        detector: d.into(),
        points: [4.0, 8.0, 16.0]
            .iter()
            .map(|&x| CurvePoint {
                x,
                repeatability: 0.1 * x.log2(),
                symmetric: 0.1,
                proposals: 10.0,
            })
            .collect(),
    };
    let report = EvalReport {
        pairs: 1,
        epsilon: 0.5,
        seed: 0,
        sweep_keypoints: 128,
        n_points: 16384,
        by_keypoints: vec![curve("iss"), curve("random")],
        by_noise: vec![curve("iss")],
        by_downsample: vec![],
        timing: vec![],
    };
    let dir = tempfile::tempdir().unwrap();
    let files = write_plots_with(&report, dir.path(), false).unwrap();
    assert_eq!(files.len(), 4, "an empty sweep is not plotted: {files:?}");
    assert!(
        files
            .iter()
            .all(|f| std::fs::metadata(f).unwrap().len() > 100)
    );
}

#[test]
fn birdseye_renders_panels_and_refuses_nonsense() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("bev.png");
    let points: Vec<[f32; 3]> = (0..2000)
        .map(|i| [(i % 50) as f32 - 25.0, (i / 50) as f32 - 20.0, -1.7])
        .collect();
    let panels = vec![
        Panel {
            title: "a".into(),
            keypoints: vec![[0.0, 0.0, 0.0], [100.0, 0.0, 0.0]],
        };
        4
    ];
    render_birdseye(&path, &points, &panels, 30.0, 200).unwrap();
    let img = std::fs::read(&path).unwrap();
    assert_eq!(&img[..4], b"\x89PNG");
    assert!(render_birdseye(&path, &points, &[], 30.0, 200).is_err());
    assert!(render_birdseye(&path, &points, &panels, f32::NAN, 200).is_err());
}
