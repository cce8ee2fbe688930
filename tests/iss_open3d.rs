//! Checks the Rust ISS against Open3D's `compute_iss_keypoints` on a real KITTI scan reduced
//! to the network's 16,384 points; both read exactly the same points. Skipped (with the
//! reason printed) when the scan or Open3D is missing. Python: `USIP_PYTHON`, else `python3`.

use std::io::Write as _;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

use rand::SeedableRng;
use rand_pcg::Pcg64Mcg;
use usip::classical::{ClassicalConfig, Iss};

/// Fraction of `a` with a point of `b` within `tol` metres.
fn agreeing(a: &[[f32; 3]], b: &[[f32; 3]], tol: f32) -> f64 {
    if a.is_empty() {
        return 0.0;
    }
    let hits = a
        .iter()
        .filter(|p| {
            b.iter().any(|q| {
                (p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2) + (p[2] - q[2]).powi(2) <= tol * tol
            })
        })
        .count();
    hits as f64 / a.len() as f64
}

#[test]
fn iss_agrees_with_open3d_on_a_real_scan() {
    let scan = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data/kitti-real/000000.bin");
    if !scan.exists() {
        return usip::require::skip("kitti-real", &format!("{} is absent", scan.display()));
    }
    let python = std::env::var("USIP_PYTHON").unwrap_or_else(|_| "python3".into());
    let has_open3d = Command::new(&python)
        .args(["-c", "import open3d"])
        .output()
        .map(|o| o.status.success())
        .unwrap_or(false);
    if !has_open3d {
        return usip::require::skip(
            "open3d",
            &format!(
                "`{python} -c \"import open3d\"` failed (install open3d-cpu or set USIP_PYTHON)"
            ),
        );
    }
    let cloud = usip::cloud::read(&scan).expect("read the scan");
    let points = ClassicalConfig::default().prepare(&cloud, &mut Pcg64Mcg::seed_from_u64(0));
    assert_eq!(points.len(), 16_384);
    let mut file = tempfile::Builder::new()
        .suffix(".xyz")
        .tempfile()
        .expect("temp file");
    for p in &points {
        // f32 Display is the shortest text that reads back as the same f32
        writeln!(file, "{} {} {}", p[0], p[1], p[2]).unwrap();
    }
    file.flush().unwrap();
    // Rust reads the very text Open3D reads.
    let text = std::fs::read_to_string(file.path()).unwrap();
    let shared: Vec<[f32; 3]> = text
        .lines()
        .map(|l| {
            let v: Vec<f32> = l.split_whitespace().map(|t| t.parse().unwrap()).collect();
            [v[0], v[1], v[2]]
        })
        .collect();
    assert_eq!(shared, points);

    let script: PathBuf = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/python/iss_open3d.py");
    // One OpenMP thread: Open3D 0.20 appends keypoints from its parallel loop without a lock,
    // which loses some of them when several threads run.
    let out = Command::new(&python)
        .arg(&script)
        .arg(file.path())
        .env("OMP_NUM_THREADS", "1")
        .output()
        .expect("run python");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let open3d: Vec<[f32; 3]> = String::from_utf8_lossy(&out.stdout)
        .lines()
        .map(|l| {
            let v: Vec<f32> = l.split_whitespace().map(|t| t.parse().unwrap()).collect();
            [v[0], v[1], v[2]]
        })
        .collect();
    let open3d_seconds = String::from_utf8_lossy(&out.stderr)
        .lines()
        .find_map(|l| l.strip_prefix("seconds ").map(str::to_string))
        .unwrap_or_default();

    let t = Instant::now();
    let ours: Vec<[f32; 3]> = Iss::default()
        .candidates(&shared)
        .iter()
        .map(|k| k.position)
        .collect();
    let rust_seconds = t.elapsed().as_secs_f64();
    let single = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .unwrap();
    let t = Instant::now();
    let again: Vec<[f32; 3]> = single.install(|| {
        Iss::default()
            .candidates(&shared)
            .iter()
            .map(|k| k.position)
            .collect()
    });
    let rust_one_thread = t.elapsed().as_secs_f64();
    assert_eq!(again, ours, "ISS must not depend on the thread count");

    let ours_in_open3d = agreeing(&ours, &open3d, 0.1);
    let open3d_in_ours = agreeing(&open3d, &ours, 0.1);
    println!(
        "ISS keypoints: rust {} ({rust_seconds:.3} s all cores, {rust_one_thread:.3} s one thread), \
         open3d {} ({open3d_seconds} s one thread); within 0.1 m: \
         {:.3} of rust's have an Open3D one, {:.3} of Open3D's have a rust one",
        ours.len(),
        open3d.len(),
        ours_in_open3d,
        open3d_in_ours
    );
    assert!(
        ours.len() > 50,
        "too few keypoints to compare: {}",
        ours.len()
    );
    // Measured 0.861 and 0.812 with open3d-cpu 0.20: the rest are ties between points sharing
    // a neighbourhood, which Open3D breaks by rounding and we by index.
    assert!(ours_in_open3d >= 0.75 && open3d_in_ours >= 0.75);
}
