//! Skips that say why, and the machines that must not skip: a test that cannot run for a
//! missing CPU feature, tool or data set calls [`skip`]; `USIP_REQUIRE=avx512,amx,open3d,...`
//! (or `all`) turns the named skips into failures on a machine that should have them.

/// The names `USIP_REQUIRE` lists (comma or space separated, lower case).
pub fn required() -> Vec<String> {
    std::env::var("USIP_REQUIRE")
        .unwrap_or_default()
        .split([',', ' '])
        .map(|s| s.trim().to_ascii_lowercase())
        .filter(|s| !s.is_empty())
        .collect()
}

/// Whether `USIP_REQUIRE` names `what` (or `all`).
pub fn is_required(what: &str) -> bool {
    required().iter().any(|r| r == what || r == "all")
}

/// Prints why the calling test skips, naming the requirement `what`; panics instead where
/// `USIP_REQUIRE` names it.
pub fn skip(what: &str, why: &str) {
    if is_required(what) {
        panic!("USIP_REQUIRE names `{what}`, but this machine lacks it: {why}");
    }
    println!("skipped ({what}): {why}");
}

#[cfg(test)]
mod tests {
    // Environment variables are process-wide; only this test touches USIP_REQUIRE.
    #[test]
    fn a_required_skip_fails_and_an_unrequired_one_prints() {
        // SAFETY: no other test of this binary reads or writes USIP_REQUIRE.
        unsafe { std::env::set_var("USIP_REQUIRE", "open3d, AMX") };
        assert!(super::is_required("amx") && super::is_required("open3d"));
        assert!(!super::is_required("chromium"));
        let refused = std::panic::catch_unwind(|| super::skip("amx", "no tiles"));
        assert!(refused.is_err());
        super::skip("chromium", "not installed");
        // SAFETY: as above.
        unsafe { std::env::remove_var("USIP_REQUIRE") };
        assert!(!super::is_required("amx"));
    }
}
