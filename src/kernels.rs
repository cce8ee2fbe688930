//! Which hand-written vector kernels may run: the CPU's own features, unless
//! `USIP_KERNELS=portable` forces the portable twins or `USIP_KERNELS=avx2` stops at AVX2 (no
//! AVX-512, no AMX), so that the code an AVX2-only or non-x86 server runs is exercised on any
//! machine. Functions compiled by `multiversion` are the same
//! source built for wider vectors and are not governed here.

use std::sync::OnceLock;

/// The kernel family a process runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Kernels {
    /// The fastest kernels this CPU has.
    Native,
    /// The portable twins only (`USIP_KERNELS=portable`).
    Portable,
    /// The AVX2 kernels where the CPU has them, nothing wider (`USIP_KERNELS=avx2`): what an
    /// AVX2-only server such as an AMD EPYC of Zen 3 runs.
    Avx2,
}

/// A `USIP_KERNELS` value that names no kernel family.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("USIP_KERNELS: `{0}` is not a kernel family (native, avx2 or portable)")]
pub struct UnknownKernels(pub String);

impl std::str::FromStr for Kernels {
    type Err = UnknownKernels;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s.trim() {
            "" | "native" | "auto" => Ok(Kernels::Native),
            "portable" => Ok(Kernels::Portable),
            "avx2" => Ok(Kernels::Avx2),
            other => Err(UnknownKernels(other.to_string())),
        }
    }
}

/// The family `USIP_KERNELS` selects for this process, read once; an unknown value is
/// refused at start-up by [`check_env`], and reads as native here.
pub fn selected() -> Kernels {
    static SELECTED: OnceLock<Kernels> = OnceLock::new();
    *SELECTED.get_or_init(|| {
        std::env::var("USIP_KERNELS")
            .ok()
            .and_then(|v| v.parse().ok())
            .unwrap_or(Kernels::Native)
    })
}

/// Fails on a `USIP_KERNELS` value that names no family (commands call it before work).
pub fn check_env() -> Result<Kernels, UnknownKernels> {
    match std::env::var("USIP_KERNELS") {
        Ok(v) => v.parse(),
        Err(_) => Ok(Kernels::Native),
    }
}

/// Whether only the portable kernels may run on this thread.
pub fn portable_only() -> bool {
    selected() == Kernels::Portable || test_override::get()
}

/// Kernels wider than AVX2 (AVX-512, AMX) may run, where the CPU has them.
pub fn beyond_avx2() -> bool {
    !portable_only() && selected() != Kernels::Avx2
}

/// AVX-512F kernels may run.
pub fn avx512f() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        beyond_avx2() && std::arch::is_x86_feature_detected!("avx512f")
    }
    #[cfg(not(target_arch = "x86_64"))]
    false
}

/// AVX-512F with VNNI (the integer dot products) may run.
pub fn avx512_vnni() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        avx512f() && std::arch::is_x86_feature_detected!("avx512vnni")
    }
    #[cfg(not(target_arch = "x86_64"))]
    false
}

/// AVX2 kernels may run.
pub fn avx2() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        !portable_only() && std::arch::is_x86_feature_detected!("avx2")
    }
    #[cfg(not(target_arch = "x86_64"))]
    false
}

/// Which form the integer products (int8 and int16) run here.
pub fn integer_kernel() -> &'static str {
    if avx512_vnni() {
        "avx512-vnni"
    } else if avx2() {
        "avx2"
    } else {
        "portable"
    }
}

/// AVX-512F with the BF16 conversions may run.
pub fn avx512_bf16() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        avx512f() && std::arch::is_x86_feature_detected!("avx512bf16")
    }
    #[cfg(not(target_arch = "x86_64"))]
    false
}

/// A one-line summary for logs and `usip bench`: the family and the kernels it leaves on.
pub fn describe() -> String {
    let on: Vec<&str> = [("avx512f", avx512f()), ("avx512bf16", avx512_bf16())]
        .into_iter()
        .filter_map(|(name, on)| on.then_some(name))
        .collect();
    match selected() {
        Kernels::Portable => "portable (USIP_KERNELS=portable)".to_string(),
        Kernels::Avx2 => "AVX2 and narrower (USIP_KERNELS=avx2)".to_string(),
        Kernels::Native if on.is_empty() => "native: portable only on this CPU".to_string(),
        Kernels::Native => format!("native: {}", on.join(", ")),
    }
}

/// Runs the calling test binary again under `USIP_KERNELS=portable` on the tests `filters`
/// select (less those named in `skip`), and panics unless they all pass and there are some;
/// inside that run it does nothing. So the suite runs its kernel and detector tests once on the
/// portable twins, the code a non-x86 server runs.
pub fn rerun_tests_portable(filters: &[&str], skip: &[&str]) {
    rerun_tests_under("portable", filters, skip);
}

/// [`rerun_tests_portable`] under `USIP_KERNELS=family` (inside a rerun of any family it does
/// nothing): `avx2` runs the kernels an AVX2-only server runs.
pub fn rerun_tests_under(family: &str, filters: &[&str], skip: &[&str]) {
    if selected() != Kernels::Native {
        return;
    }
    let exe = std::env::current_exe().expect("the test binary's path");
    let mut command = std::process::Command::new(exe);
    // Skips for a missing CPU feature are expected there, so no requirement turns them fatal.
    command
        .env("USIP_KERNELS", family)
        .env_remove("USIP_REQUIRE")
        .args(filters);
    for s in skip {
        command.args(["--skip", s]);
    }
    let out = command.output().expect("the test binary runs again");
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(out.status.success(), "under USIP_KERNELS={family}:\n{text}");
    let passed: usize = text
        .lines()
        .filter_map(|l| l.strip_prefix("test result: ok. "))
        .filter_map(|l| l.split(' ').next()?.parse::<usize>().ok())
        .sum();
    assert!(
        passed > 0,
        "no test ran under USIP_KERNELS={family}:\n{text}"
    );
    println!("under USIP_KERNELS={family}: {passed} tests passed ({filters:?})");
}

/// Unit tests compare the two forms on one thread at a time by forcing the portable one.
#[cfg(test)]
pub(crate) mod test_override {
    thread_local! {
        static PORTABLE: std::cell::Cell<bool> = const { std::cell::Cell::new(false) };
    }

    pub(crate) fn get() -> bool {
        PORTABLE.get()
    }

    /// Runs `f` with only the portable kernels on this thread.
    pub(crate) fn portable<R>(f: impl FnOnce() -> R) -> R {
        PORTABLE.set(true);
        let out = f();
        PORTABLE.set(false);
        out
    }
}

#[cfg(not(test))]
mod test_override {
    pub(super) fn get() -> bool {
        false
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_the_families_and_names_an_unknown_one() {
        assert_eq!("portable".parse::<Kernels>(), Ok(Kernels::Portable));
        assert_eq!("native".parse::<Kernels>(), Ok(Kernels::Native));
        assert_eq!("avx2".parse::<Kernels>(), Ok(Kernels::Avx2));
        let err = "avx9".parse::<Kernels>().unwrap_err();
        assert!(err.to_string().contains("USIP_KERNELS"), "{err}");
        assert!(err.to_string().contains("avx9"), "{err}");
    }

    #[test]
    fn kernel_tests_pass_with_only_the_portable_kernels() {
        rerun_tests_portable(
            &[
                "geometry::",
                "preprocess::",
                "inference::",
                "pipeline::",
                "detect::",
            ],
            &["kernels::"],
        );
    }

    /// The integer products' AVX2 form, and every kernel an AVX2-only server runs, against the
    /// same tests (this CPU's wider kernels are off in that run).
    #[test]
    fn kernel_tests_pass_with_only_the_avx2_kernels() {
        if selected() == Kernels::Avx2 {
            assert!(!avx512f() && !avx512_vnni() && !crate::inference::tiles_available());
            return;
        }
        rerun_tests_under(
            "avx2",
            &[
                "kernels::tests::kernel_tests_pass_with_only_the_avx2_kernels",
                "inference::",
                "preprocess::",
                "geometry::",
            ],
            &["kernels::tests::kernel_tests_pass_with_only_the_portable"],
        );
    }

    #[test]
    fn the_override_turns_the_vector_kernels_off_on_this_thread_only() {
        test_override::portable(|| {
            assert!(!avx512f() && !avx512_bf16());
            let other = std::thread::spawn(portable_only).join().unwrap();
            assert_eq!(other, selected() == Kernels::Portable);
        });
    }
}
