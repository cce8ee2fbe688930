//! schemathesis (`pip install schemathesis`) against the real server: every operation of the
//! served `/openapi.yaml` with `--checks all`, a bounded and seeded run, and any failure fails
//! the test; and the limits the document states are the server's defaults.
//!
//! Left out of `--checks all`, each with its reason ([`EXCLUDED`]): `positive_data_acceptance`.
//! Two rules OpenAPI 3.0 cannot state are applied to the generated requests by
//! `tests/python/schemathesis_hooks.py` (a deadline floor, and no query beside a JSON body),
//! its docstring says why.

use std::process::Command;

use serde_json::Value;
use usip::serve::limits::{DEFAULT_BODY_TIMEOUT_MS, DEFAULT_DEADLINE_MS, Limits};

use super::harness::{ServerProcess, repo};

/// Test cases an operation gets at most, and the seed: the same run each time, about 15 s on
/// two cores.
const MAX_EXAMPLES: u32 = 60;
const SEED: u32 = 23;

/// The checks of `--checks all` left out, and why.
const EXCLUDED: &[(&str, &str)] = &[(
    "positive_data_acceptance",
    // A schema says what a cloud looks like, not what the model can detect in: at least
    // min_points (256) points that still number 256 after the 0.2 m voxel grid, packed records a
    // whole number of 12 or 16 bytes long, float32 options that do not round to 0. Generated
    // bodies (random bytes, random or repeated points) are refused with 400 or 422 naming the
    // field, which the other checks hold to the document; a real scan's acceptance is what the
    // rest of this suite tests.
    "no schema builds a detectable cloud",
)];

/// `USIP_PYTHON` or `python3`, when it imports `modules`.
fn python_with(modules: &str) -> Result<String, String> {
    let python = std::env::var("USIP_PYTHON").unwrap_or_else(|_| "python3".into());
    let probe = Command::new(&python)
        .args(["-c", &format!("import {modules}")])
        .output()
        .map_err(|e| format!("{python} does not run: {e}"))?;
    if probe.status.success() {
        Ok(python)
    } else {
        Err(format!(
            "{python} cannot import {modules} (pip install -r .ci/requirements.txt): {}",
            String::from_utf8_lossy(&probe.stderr)
                .lines()
                .last()
                .unwrap_or("")
        ))
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn schemathesis_finds_nothing_with_every_check_on_the_served_document() {
    let python = match python_with("schemathesis") {
        Ok(p) => p,
        Err(why) => return usip::require::skip("schemathesis", &why),
    };
    let server = ServerProcess::start(&[]).await;
    let dir = tempfile::tempdir().unwrap();
    let excluded: Vec<&str> = EXCLUDED.iter().map(|(check, _)| *check).collect();
    let out = Command::new(&python)
        .args(["-m", "schemathesis.cli", "--no-color", "run"])
        .arg(server.http_url("/openapi.yaml"))
        .args(["--checks", "all", "--exclude-checks", &excluded.join(",")])
        .args(["--max-examples", &MAX_EXAMPLES.to_string()])
        .args(["--seed", &SEED.to_string()])
        // one worker and no example database: the same cases in the same order each run
        .args(["--workers", "1", "--generation-database", "none"])
        .args(["--continue-on-failure", "--request-timeout", "60"])
        .env(
            "SCHEMATHESIS_HOOKS",
            repo().join("tests/python/schemathesis_hooks.py"),
        )
        .current_dir(dir.path())
        .output()
        .expect("schemathesis runs");
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "schemathesis found failures (excluded: {EXCLUDED:?}):\n{stdout}\nstderr:\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    // it tested every operation, and reports what it generated
    let summary = |key: &str| {
        stdout
            .lines()
            .find(|l| l.trim_start().starts_with(key))
            .unwrap_or_else(|| panic!("no {key:?} line in:\n{stdout}"))
            .trim()
            .to_string()
    };
    let tested = summary("Tested:");
    let selected = summary("Selected:");
    assert_eq!(
        tested.trim_start_matches("Tested:").trim(),
        selected
            .trim_start_matches("Selected:")
            .trim()
            .split('/')
            .next()
            .unwrap(),
        "{stdout}"
    );
    // "N generated, N passed": every case passed every check
    let generated = stdout
        .lines()
        .find(|l| l.contains(" generated, "))
        .unwrap_or_else(|| panic!("no case count in:\n{stdout}"))
        .trim();
    let counts: Vec<&str> = generated.split(", ").collect();
    assert_eq!(
        counts
            .iter()
            .map(|c| c.split(' ').nth(1))
            .collect::<Vec<_>>(),
        [Some("generated"), Some("passed")],
        "{stdout}"
    );
    assert_eq!(
        counts[0].split(' ').next(),
        counts[1].split(' ').next(),
        "{stdout}"
    );
    println!(
        "schemathesis: {tested} operations, {generated}, seed {SEED}, at most {MAX_EXAMPLES} examples an operation, excluded {excluded:?}"
    );
}

/// openapi.yaml as JSON (PyYAML comes with schemathesis).
fn document(python: &str) -> Value {
    let out = Command::new(python)
        .args([
            "-c",
            "import json, sys, yaml; json.dump(yaml.safe_load(open(sys.argv[1])), sys.stdout)",
        ])
        .arg(repo().join("openapi.yaml"))
        .output()
        .expect("python runs");
    assert!(
        out.status.success(),
        "openapi.yaml does not load: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("JSON")
}

fn at<'a>(doc: &'a Value, pointer: &str) -> &'a Value {
    doc.pointer(pointer)
        .unwrap_or_else(|| panic!("openapi.yaml has no {pointer}"))
}

fn detect_parameter<'a>(doc: &'a Value, name: &str) -> &'a Value {
    at(doc, "/paths/~1v1~1detect/post/parameters")
        .as_array()
        .unwrap()
        .iter()
        .find(|p| p["name"] == name)
        .unwrap_or_else(|| panic!("POST /v1/detect has no parameter {name}"))
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_document_states_the_limits_of_a_server_on_its_defaults() {
    let python = match python_with("yaml") {
        Ok(p) => p,
        Err(why) => return usip::require::skip("schemathesis", &why),
    };
    let doc = document(&python);
    let server = ServerProcess::start(&[]).await;
    let served: Value = reqwest::get(server.http_url("/v1/model"))
        .await
        .unwrap()
        .json()
        .await
        .unwrap();
    let limits = &served["limits"];
    let defaults = Limits::default();
    let schemas = "/components/schemas";
    let n = |v: u64| Value::from(v);
    for (pointer, want) in [
        (format!("{schemas}/Points/minItems"), &limits["min_points"]),
        (format!("{schemas}/Points/maxItems"), &limits["max_points"]),
        (
            format!("{schemas}/DetectBatchRequest/properties/requests/maxItems"),
            &limits["max_batch"],
        ),
        (
            format!("{schemas}/DetectOptions/properties/keypoint_count/maximum"),
            &limits["max_keypoints"],
        ),
        (
            format!("{schemas}/RegisterOptions/properties/keypoints/maximum"),
            &limits["max_keypoints"],
        ),
        (
            "/paths/~1v1~1detect/post/requestBody/content/application~1octet-stream/schema/maxLength"
                .into(),
            &limits["max_body_bytes"],
        ),
    ] {
        assert_eq!(at(&doc, &pointer), want, "{pointer} vs GET /v1/model");
    }
    assert_eq!(limits["max_points"], n(defaults.max_points as u64));
    assert_eq!(limits["max_batch"], n(defaults.max_batch as u64));
    assert_eq!(limits["max_body_bytes"], n(defaults.max_body_bytes as u64));
    assert_eq!(
        detect_parameter(&doc, "keypoints")["schema"]["maximum"],
        limits["max_keypoints"]
    );
    let radius = usip::register::describe::MAX_RADIUS as f64;
    for schema in [
        &detect_parameter(&doc, "descriptor_radius")["schema"],
        at(
            &doc,
            &format!("{schemas}/DetectOptions/properties/descriptor_radius"),
        ),
        at(
            &doc,
            &format!("{schemas}/RegisterOptions/properties/descriptor_radius"),
        ),
    ] {
        assert_eq!(schema["maximum"].as_f64(), Some(radius), "{schema}");
        assert_eq!(schema["minimum"].as_f64(), Some(0.0), "{schema}");
        assert_eq!(schema["exclusiveMinimum"], true, "{schema}");
    }
    assert_eq!(
        at(
            &doc,
            &format!("{schemas}/RegisterOptions/properties/max_iterations/maximum")
        ),
        &n(defaults.max_ransac_iterations as u64)
    );
    let deadline = at(&doc, "/components/parameters/RequestTimeout");
    assert_eq!(deadline["schema"]["minimum"], 1);
    let says = deadline["description"].as_str().unwrap();
    assert!(
        says.contains("--default-deadline-ms") && says.contains(&DEFAULT_DEADLINE_MS.to_string()),
        "{says}"
    );
    let body = at(&doc, "/paths/~1v1~1detect/post/requestBody/description")
        .as_str()
        .unwrap();
    for option in [
        format!("--max-body-bytes ({}", defaults.max_body_bytes),
        format!("--body-timeout-ms ({DEFAULT_BODY_TIMEOUT_MS}"),
    ] {
        let flat = |s: &str| s.split_whitespace().collect::<Vec<_>>().join(" ");
        assert!(
            flat(body).contains(&flat(&option)),
            "{option:?} in {body:?}"
        );
    }
}
