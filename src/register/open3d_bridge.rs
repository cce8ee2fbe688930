//! Runs `tests/python/open3d_fpfh.py` under `$USIP_PYTHON` for reference values; `None` (with the
//! reason printed) when that interpreter is unset or cannot import open3d.

use std::io::Write;
use std::path::PathBuf;
use std::process::Command;

/// `USIP_PYTHON` (else `python3`) when it imports open3d and numpy; else the skip is printed
/// (or fails, where `USIP_REQUIRE` names open3d).
pub fn python() -> Option<String> {
    let py = std::env::var("USIP_PYTHON").unwrap_or_else(|_| "python3".into());
    let why = match Command::new(&py)
        .args(["-c", "import open3d, numpy"])
        .output()
    {
        Ok(o) if o.status.success() => return Some(py),
        Ok(o) => format!(
            "{py} cannot import open3d: {}",
            String::from_utf8_lossy(&o.stderr)
                .lines()
                .last()
                .unwrap_or("")
        ),
        Err(e) => format!("cannot run {py}: {e}"),
    };
    crate::require::skip("open3d", &why);
    None
}

/// A fresh path in the temp dir, unique per process and name.
pub fn temp(name: &str) -> PathBuf {
    std::env::temp_dir().join(format!("register-{}-{name}", std::process::id()))
}

/// Writes rows of numbers, f32 in shortest round-trip form so python reads back the same f32.
pub fn write_rows(path: &PathBuf, rows: impl Iterator<Item = Vec<f32>>) {
    let mut f = std::io::BufWriter::new(std::fs::File::create(path).expect("temp file"));
    for r in rows {
        let line: Vec<String> = r.iter().map(|x| format!("{x:e}")).collect();
        writeln!(f, "{}", line.join(" ")).expect("write");
    }
}

pub fn read_rows(path: &PathBuf) -> Vec<Vec<f64>> {
    std::fs::read_to_string(path)
        .expect("reference output")
        .lines()
        .map(|l| {
            l.split_whitespace()
                .map(|x| x.parse().expect("number"))
                .collect()
        })
        .collect()
}

/// Runs the script with `args`, panicking with its stderr when it fails.
pub fn run(py: &str, args: &[String]) {
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/python/open3d_fpfh.py");
    let o = Command::new(py)
        .arg(script)
        .args(args)
        .output()
        .expect("run python");
    assert!(
        o.status.success(),
        "open3d script failed: {}",
        String::from_utf8_lossy(&o.stderr)
    );
}
