//! A minimal private reader for pairs files such as `kitti-real/relative_poses_icp.txt`.
//! TODO(merge): replace with `crate::kitti::pairs::read_pairs_file` from branch `sim`.

use std::path::{Path, PathBuf};

use super::EvalError;
use crate::geometry::Rigid;
use crate::kitti::ScanPair;

/// Reads `first second fitness rmse r00 r01 r02 tx r10 r11 r12 ty r20 r21 r22 tz` lines
/// (`#` starts a comment); scan paths are relative to the file's folder. T maps points of the
/// first scan into the second's frame. Every pair's yaw is 0; the evaluation draws its own.
pub fn read_pairs_file(path: &Path) -> Result<Vec<ScanPair>, EvalError> {
    let text = std::fs::read_to_string(path).map_err(|e| EvalError::Io {
        path: path.display().to_string(),
        reason: e.to_string(),
    })?;
    parse_pairs(&text, path.parent().unwrap_or(Path::new(".")), path)
}

fn parse_pairs(text: &str, base: &Path, path: &Path) -> Result<Vec<ScanPair>, EvalError> {
    let err = |line: usize, reason: String| EvalError::PairsFile {
        path: path.display().to_string(),
        line,
        reason,
    };
    let mut pairs = Vec::new();
    for (i, raw) in text.lines().enumerate() {
        let line = raw.split('#').next().unwrap_or("").trim();
        if line.is_empty() {
            continue;
        }
        let tokens: Vec<&str> = line.split_whitespace().collect();
        if tokens.len() != 16 {
            return Err(err(
                i + 1,
                format!("expected 16 fields, found {}", tokens.len()),
            ));
        }
        let mut m = [0.0f64; 12];
        for (slot, tok) in m.iter_mut().zip(&tokens[4..]) {
            *slot = tok
                .parse::<f64>()
                .ok()
                .filter(|v| v.is_finite())
                .ok_or_else(|| err(i + 1, format!("not a finite number: {tok:?}")))?;
        }
        let resolve = |name: &str| -> PathBuf {
            let p = Path::new(name);
            if p.is_absolute() {
                p.to_path_buf()
            } else {
                base.join(p)
            }
        };
        pairs.push(ScanPair {
            first: resolve(tokens[0]),
            second: resolve(tokens[1]),
            first_to_second: Rigid::from_3x4(&m),
            yaw: 0.0,
        });
    }
    Ok(pairs)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_lines_and_reports_bad_ones() {
        let text = "# header\n\na.bin b.bin 0.9 0.1 1 0 0 2.5 0 1 0 -1 0 0 1 0.25\n";
        let pairs = parse_pairs(text, Path::new("/data"), Path::new("/data/p.txt")).unwrap();
        assert_eq!(pairs.len(), 1);
        assert_eq!(pairs[0].first, PathBuf::from("/data/a.bin"));
        assert_eq!(pairs[0].second, PathBuf::from("/data/b.bin"));
        let p = pairs[0].first_to_second.apply(&[1.0, 1.0, 1.0]);
        assert_eq!(p, [3.5, 0.0, 1.25]);
        let bad = parse_pairs("a b 1 2 3\n", Path::new("."), Path::new("p.txt")).unwrap_err();
        assert!(bad.to_string().contains("p.txt:1"), "{bad}");
        let nan = "a b 0 0 1 0 0 NaN 0 1 0 0 0 0 1 0\n";
        assert!(parse_pairs(nan, Path::new("."), Path::new("p.txt")).is_err());
    }
}
