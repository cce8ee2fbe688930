//! `cargo deny` over the dependency tree (deny.toml): licences, banned sources and wildcard
//! versions must pass; duplicate versions are listed; advisories are checked wherever the RustSec
//! database can be fetched. Skips with a printed reason where cargo-deny is not installed
//! (`.ci/run` installs it: `cargo install --locked cargo-deny`).

use std::process::{Command, Output};

fn cargo_deny(args: &[&str]) -> Option<Output> {
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    let probe = Command::new(&cargo)
        .args(["deny", "--version"])
        .output()
        .ok()?;
    if !probe.status.success() {
        return None;
    }
    Some(
        Command::new(&cargo)
            .current_dir(env!("CARGO_MANIFEST_DIR"))
            .arg("deny")
            .args(args)
            .output()
            .expect("run cargo deny"),
    )
}

fn text(o: &Output) -> String {
    format!(
        "{}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    )
}

#[test]
fn licences_sources_and_bans_pass_cargo_deny() {
    let Some(out) = cargo_deny(&["check", "licenses", "bans", "sources"]) else {
        return usip::require::skip(
            "cargo-deny",
            "cargo-deny is not installed (cargo install --locked cargo-deny)",
        );
    };
    let log = text(&out);
    assert!(out.status.success(), "cargo deny failed:\n{log}");
    let duplicates = log.matches("warning[duplicate]").count();
    println!("cargo deny: licenses ok, bans ok, sources ok; {duplicates} crates in two versions");
}

#[test]
fn no_known_advisory_where_the_database_is_reachable() {
    let Some(out) = cargo_deny(&["check", "advisories"]) else {
        return usip::require::skip(
            "cargo-deny",
            "cargo-deny is not installed (cargo install --locked cargo-deny)",
        );
    };
    let log = text(&out);
    if !out.status.success() && log.contains("failed to fetch advisory database") {
        println!("skipped: the RustSec advisory database cannot be fetched from here");
        return;
    }
    assert!(out.status.success(), "cargo deny advisories:\n{log}");
}
