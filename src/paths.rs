//! Paths as records name them: relative to the folder the command ran in, so a manifest or a
//! report names `data/sim-v1`, never an absolute path of the machine that made it.

use std::path::{Component, Path, PathBuf};

/// `path` relative to `base` (both made absolute against `base` first), with `..` steps where it
/// lies outside; `path` unchanged where no relative form exists (another drive).
pub fn relative_to(path: &Path, base: &Path) -> PathBuf {
    fn absolute(p: &Path) -> Vec<Component<'_>> {
        p.components()
            .filter(|c| !matches!(c, Component::CurDir))
            .collect()
    }
    let joined = base.join(path);
    let (to, from) = (absolute(&joined), absolute(base));
    if to.first() != from.first() {
        return path.to_path_buf();
    }
    let common = to.iter().zip(&from).take_while(|(a, b)| a == b).count();
    let mut out = PathBuf::new();
    for _ in common..from.len() {
        out.push("..");
    }
    for c in &to[common..] {
        out.push(c.as_os_str());
    }
    if out.as_os_str().is_empty() {
        out.push(".");
    }
    out
}

/// [`relative_to`] the current folder.
pub fn relative(path: &Path) -> PathBuf {
    match std::env::current_dir() {
        Ok(cwd) => relative_to(path, &cwd),
        Err(_) => path.to_path_buf(),
    }
}

/// The command line that ran, for a record: the program as its file name, and every absolute
/// path argument (alone or after `--flag=`) relative to the current folder.
pub fn command_line(args: impl IntoIterator<Item = String>) -> String {
    let mut args = args.into_iter();
    let program = args
        .next()
        .map(|p| {
            Path::new(&p)
                .file_name()
                .map(|n| n.to_string_lossy().into_owned())
                .unwrap_or(p)
        })
        .unwrap_or_default();
    let rest = args.map(|a| match a.split_once('=') {
        Some((flag, value)) if flag.starts_with("--") && Path::new(value).is_absolute() => {
            format!("{flag}={}", relative(Path::new(value)).display())
        }
        _ if Path::new(&a).is_absolute() => relative(Path::new(&a)).display().to_string(),
        _ => a,
    });
    std::iter::once(program)
        .chain(rest)
        .collect::<Vec<_>>()
        .join(" ")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paths_inside_beside_and_above_the_base() {
        let base = Path::new("/srv/usip");
        assert_eq!(
            relative_to(Path::new("/srv/usip/data/sim-v1"), base),
            Path::new("data/sim-v1")
        );
        assert_eq!(
            relative_to(Path::new("/srv/shared/data"), base),
            Path::new("../shared/data")
        );
        assert_eq!(relative_to(Path::new("/"), base), Path::new("../.."));
        assert_eq!(relative_to(Path::new("runs/a"), base), Path::new("runs/a"));
        assert_eq!(relative_to(Path::new("/srv/usip"), base), Path::new("."));
    }

    #[test]
    fn a_command_line_names_the_program_and_no_absolute_path() {
        let cwd = std::env::current_dir().unwrap();
        let data = cwd.join("data/sim-v1");
        let line = command_line([
            "/opt/bin/usip".to_string(),
            "train".into(),
            "--data".into(),
            data.display().to_string(),
            format!("--out={}", cwd.join("runs/x").display()),
            "--steps".into(),
            "300".into(),
        ]);
        assert_eq!(
            line,
            "usip train --data data/sim-v1 --out=runs/x --steps 300"
        );
    }
}
