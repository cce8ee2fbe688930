//! The web viewer at `GET /` in a real browser: headless Chromium, its WebGL in software
//! (SwiftShader), driven over WebDriver (chromedriver, spoken with reqwest) against the real
//! server. It opens a real KITTI scan through the page's file input; the keypoints it draws are
//! the ones a direct API call with the same options returns, the classical detector beside USIP
//! too; the canvas is not blank; the API key and TLS paths work; a second scan registers onto
//! the first with its inlier matches drawn; with two models served, the page offers both and
//! runs the one picked. Skips with the reason where Chromium is missing.

use std::io::{BufRead, BufReader, Read, Write};
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use base64::Engine;
use serde_json::{Value, json};

use super::harness::{ServerProcess, repo};

const KEY: &str = "viewer-k3y";
/// Longest wait for one thing on the page (a detection on a loaded CI machine included).
const PAGE_TIMEOUT: Duration = Duration::from_secs(60);
const ELEMENT: &str = "element-6066-11e4-a52e-4f735466cecf";
/// The page's background, #0e1116.
const BACKGROUND: [u8; 3] = [0x0e, 0x11, 0x16];

/// Chromium and chromedriver, or the reason the tests skip.
fn browser_binaries() -> Result<(PathBuf, PathBuf), String> {
    let find = |env: &str, names: &[&str]| -> Option<PathBuf> {
        if let Some(p) = std::env::var_os(env) {
            return Some(PathBuf::from(p)).filter(|p| p.is_file());
        }
        let path = std::env::var_os("PATH")?;
        std::env::split_paths(&path)
            .flat_map(|dir| names.iter().map(move |n| dir.join(n)))
            .find(|p| p.is_file())
    };
    let chromium = find(
        "USIP_CHROMIUM",
        &["chromium", "chromium-browser", "google-chrome"],
    )
    .ok_or("no chromium (USIP_CHROMIUM or PATH; .ci/run installs Debian's chromium)")?;
    let driver = find("USIP_CHROMEDRIVER", &["chromedriver"])
        .ok_or("no chromedriver (USIP_CHROMEDRIVER or PATH; .ci/run installs chromium-driver)")?;
    Ok((chromium, driver))
}

/// Two consecutive real KITTI scans, or None with the reason printed.
fn scans() -> Option<[PathBuf; 2]> {
    let dir = repo().join("../shared/data/kitti-real");
    let files = ["000000.bin", "000001.bin"].map(|f| dir.join(f));
    if files.iter().all(|f| f.is_file()) {
        Some(files.map(|f| std::fs::canonicalize(f).unwrap()))
    } else {
        println!(
            "skipping the viewer test: {} lacks 000000.bin and 000001.bin",
            dir.display()
        );
        None
    }
}

/// Everything the tests need, or None with the reason printed.
fn prerequisites() -> Option<((PathBuf, PathBuf), [PathBuf; 2])> {
    let binaries = match browser_binaries() {
        Ok(b) => b,
        Err(reason) => {
            println!("skipping the viewer test: {reason}");
            return None;
        }
    };
    Some((binaries, scans()?))
}

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// A chromedriver process and one Chromium session it drives; both end on drop.
struct Browser {
    driver: Child,
    port: u16,
    session: String,
    http: reqwest::Client,
    profile: tempfile::TempDir,
}

impl Browser {
    async fn start(chromium: &Path, chromedriver: &Path, extra: &[&str]) -> Self {
        let port = free_port();
        let driver = Command::new(chromedriver)
            .arg(format!("--port={port}"))
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .expect("chromedriver starts");
        let profile = tempfile::tempdir().unwrap();
        let http = reqwest::Client::new();
        let mut browser = Self {
            driver,
            port,
            session: String::new(),
            http,
            profile,
        };
        let started = Instant::now();
        loop {
            let ready = browser
                .http
                .get(browser.url("/status"))
                .send()
                .await
                .ok()
                .map(|r| r.status().is_success());
            if ready == Some(true) {
                break;
            }
            assert!(
                started.elapsed() < Duration::from_secs(30),
                "chromedriver did not answer on port {port}"
            );
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
        let mut args = vec![
            "--headless=new".to_string(),
            "--no-sandbox".into(),
            // no GPU here: WebGL in software
            "--enable-unsafe-swiftshader".into(),
            "--use-angle=swiftshader".into(),
            "--disable-dev-shm-usage".into(),
            "--window-size=1280,860".into(),
            "--force-device-scale-factor=1".into(),
            format!("--user-data-dir={}", browser.profile.path().display()),
        ];
        args.extend(extra.iter().map(|a| a.to_string()));
        let caps = json!({"capabilities": {"alwaysMatch": {
            "browserName": "chrome",
            "goog:chromeOptions": {"binary": chromium, "args": args},
        }}});
        let session = browser.command("POST", "/session", Some(caps)).await;
        browser.session = session["sessionId"]
            .as_str()
            .expect("a session id")
            .to_string();
        browser
    }

    fn url(&self, path: &str) -> String {
        format!("http://127.0.0.1:{}{path}", self.port)
    }

    /// One WebDriver command; its `value`, or a panic naming the WebDriver error.
    async fn command(&self, method: &str, path: &str, body: Option<Value>) -> Value {
        let method = reqwest::Method::from_bytes(method.as_bytes()).unwrap();
        let r = self
            .http
            .request(method.clone(), self.url(path))
            .json(&body.unwrap_or_else(|| json!({})))
            .send()
            .await
            .unwrap_or_else(|e| panic!("WebDriver {method} {path}: {e}"));
        let status = r.status();
        let v: Value = r.json().await.expect("WebDriver answers JSON");
        assert!(
            status.is_success(),
            "WebDriver {method} {path}: {status} {}",
            v["value"]
        );
        v["value"].clone()
    }

    fn at(&self, rest: &str) -> String {
        format!("/session/{}{rest}", self.session)
    }

    async fn goto(&self, url: &str) {
        self.command("POST", &self.at("/url"), Some(json!({ "url": url })))
            .await;
    }

    /// Runs `script` (a function body) in the page.
    async fn js(&self, script: &str) -> Value {
        self.command(
            "POST",
            &self.at("/execute/sync"),
            Some(json!({"script": script, "args": []})),
        )
        .await
    }

    /// Polls `expression` until it is truthy; returns `window.usipViewer` then.
    async fn wait_for(&self, what: &str, expression: &str) -> Value {
        let started = Instant::now();
        loop {
            let v = self
                .js(&format!(
                    "const s = window.usipViewer; return s && ({expression}) ? s : null;"
                ))
                .await;
            if !v.is_null() {
                return v;
            }
            let state = self.js("return window.usipViewer || null;").await;
            assert!(
                started.elapsed() < PAGE_TIMEOUT,
                "the page did not get to {what} within {PAGE_TIMEOUT:?}; its state: {state}"
            );
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
    }

    async fn element(&self, css: &str) -> String {
        let v = self
            .command(
                "POST",
                &self.at("/element"),
                Some(json!({"using": "css selector", "value": css})),
            )
            .await;
        v[ELEMENT]
            .as_str()
            .unwrap_or_else(|| panic!("no element {css}: {v}"))
            .to_string()
    }

    /// Types `text` into the element (for a file input: the file's path, as a user picks it).
    async fn type_into(&self, css: &str, text: &str) {
        let id = self.element(css).await;
        self.command(
            "POST",
            &self.at(&format!("/element/{id}/value")),
            Some(json!({ "text": text })),
        )
        .await;
    }

    async fn clear(&self, css: &str) {
        let id = self.element(css).await;
        self.command("POST", &self.at(&format!("/element/{id}/clear")), None)
            .await;
    }

    async fn click(&self, css: &str) {
        let id = self.element(css).await;
        self.command("POST", &self.at(&format!("/element/{id}/click")), None)
            .await;
    }

    async fn screenshot(&self) -> Vec<u8> {
        let v = self.command("GET", &self.at("/screenshot"), None).await;
        base64::engine::general_purpose::STANDARD
            .decode(v.as_str().expect("base64 PNG"))
            .expect("valid base64")
    }
}

impl Drop for Browser {
    fn drop(&mut self) {
        // End the session (which closes Chromium) with a plain request, since drop cannot await.
        if !self.session.is_empty()
            && let Ok(mut s) = std::net::TcpStream::connect(("127.0.0.1", self.port))
        {
            let _ = s.set_read_timeout(Some(Duration::from_secs(10)));
            let _ = write!(
                s,
                "DELETE /session/{} HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Length: 0\r\nConnection: close\r\n\r\n",
                self.session
            );
            let _ = s.read_to_end(&mut Vec::new());
        }
        let _ = self.driver.kill();
        let _ = self.driver.wait();
    }
}

/// A screenshot's pixels as RGB rows.
struct Image {
    width: usize,
    height: usize,
    rgb: Vec<u8>,
}

fn decode_png(bytes: &[u8]) -> Image {
    let mut decoder = png::Decoder::new(bytes);
    decoder.set_transformations(png::Transformations::EXPAND | png::Transformations::STRIP_16);
    let mut reader = decoder.read_info().expect("a PNG");
    let mut buf = vec![0; reader.output_buffer_size()];
    let info = reader.next_frame(&mut buf).expect("one frame");
    let channels = info.color_type.samples();
    assert!(
        channels >= 3,
        "a colour screenshot, got {:?}",
        info.color_type
    );
    let rgb = buf[..info.buffer_size()]
        .chunks_exact(channels)
        .flat_map(|p| [p[0], p[1], p[2]])
        .collect();
    Image {
        width: info.width as usize,
        height: info.height as usize,
        rgb,
    }
}

/// What is on the canvas region of a screenshot.
#[derive(Debug)]
struct CanvasStats {
    pixels: usize,
    /// Share of pixels that differ from the background.
    drawn: f64,
    /// Distinct colours at 5 bits a channel.
    colours: usize,
    /// Pixels of the keypoint ramp's warm colours (yellow to red: much more red than blue).
    warm: usize,
    /// Pixels of the registered second scan's lavender (#b48cff).
    lavender: usize,
}

fn canvas_stats(image: &Image, rect: [usize; 4]) -> CanvasStats {
    let [x0, y0, w, h] = rect;
    let mut drawn = 0;
    let mut warm = 0;
    let mut lavender = 0;
    let mut colours = std::collections::HashSet::new();
    let mut pixels = 0;
    for y in y0..(y0 + h).min(image.height) {
        for x in x0..(x0 + w).min(image.width) {
            let o = 3 * (y * image.width + x);
            let [r, g, b] = [image.rgb[o], image.rgb[o + 1], image.rgb[o + 2]];
            pixels += 1;
            let far = [r, g, b]
                .iter()
                .zip(BACKGROUND)
                .any(|(c, bg)| c.abs_diff(bg) > 12);
            drawn += usize::from(far);
            colours.insert((r >> 3, g >> 3, b >> 3));
            warm += usize::from(r > 170 && b < 110 && r as i32 - b as i32 > 110);
            lavender += usize::from(
                (140..=215).contains(&r) && (105..=175).contains(&g) && b > 215 && b > g + 50,
            );
        }
    }
    CanvasStats {
        pixels,
        drawn: drawn as f64 / pixels.max(1) as f64,
        colours: colours.len(),
        warm,
        lavender,
    }
}

/// The canvas's rectangle in screenshot pixels.
async fn canvas_rect(browser: &Browser, css: &str) -> [usize; 4] {
    let r = browser
        .js(&format!(
            "const r = document.querySelector('{css}').getBoundingClientRect(); const d = window.devicePixelRatio;
             return [r.x * d, r.y * d, r.width * d, r.height * d].map(Math.round);"
        ))
        .await;
    let v: Vec<usize> = serde_json::from_value(r).unwrap();
    [v[0], v[1], v[2], v[3]]
}

fn save(name: &str, png: &[u8]) -> PathBuf {
    let dir = repo().join("target/viewer");
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join(name);
    std::fs::write(&path, png).unwrap();
    println!("screenshot: {}", path.display());
    path
}

/// The keypoints a direct `POST /v1/detect` of `scan` returns.
async fn direct_detect(
    http: &reqwest::Client,
    base: &str,
    query: &str,
    scan: &Path,
    key: Option<&str>,
) -> Value {
    let mut r = http
        .post(format!("{base}/v1/detect?{query}"))
        .header("content-type", "application/octet-stream")
        .body(std::fs::read(scan).unwrap());
    if let Some(key) = key {
        r = r.header("authorization", format!("Bearer {key}"));
    }
    let r = r.send().await.unwrap();
    assert_eq!(r.status(), 200, "direct detect ?{query}");
    r.json().await.unwrap()
}

/// A KITTI scan's x, y, z as float32 records, as the page sends a cloud to register.
fn xyz_records(scan: &Path) -> Vec<u8> {
    std::fs::read(scan)
        .unwrap()
        .chunks_exact(16)
        .flat_map(|r| r[..12].to_vec())
        .collect()
}

/// `POST /v1/register` of `source` onto `target` as the page sends it: xyz parts, the options.
async fn direct_register(
    http: &reqwest::Client,
    base: &str,
    source: &Path,
    target: &Path,
    options: &str,
) -> Value {
    let boundary = "usip-viewer-test-boundary";
    let mut body = Vec::new();
    let mut part = |name: &str, data: &[u8]| {
        write!(
            body,
            "--{boundary}\r\nContent-Disposition: form-data; name=\"{name}\"\r\n\r\n"
        )
        .unwrap();
        body.extend_from_slice(data);
        body.extend_from_slice(b"\r\n");
    };
    part("source", &xyz_records(source));
    part("target", &xyz_records(target));
    part("layout", b"xyz");
    part("options", options.as_bytes());
    write!(body, "--{boundary}--\r\n").unwrap();
    let r = http
        .post(format!("{base}/v1/register"))
        .header(
            "content-type",
            format!("multipart/form-data; boundary={boundary}"),
        )
        .header("authorization", format!("Bearer {KEY}"))
        .body(body)
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 200, "direct register");
    r.json().await.unwrap()
}

fn count(v: &Value) -> usize {
    v["keypoints"].as_array().expect("keypoints").len()
}

fn assert_first_keypoint(page: &Value, direct: &Value, what: &str) {
    let got: Vec<f64> = serde_json::from_value(page["first"].clone()).unwrap();
    let want: Vec<f64> =
        serde_json::from_value(direct["keypoints"][0]["position"].clone()).unwrap();
    for (g, w) in got.iter().zip(&want) {
        assert!(
            (g - w).abs() < 1e-4,
            "{what}: first keypoint {got:?} vs {want:?}"
        );
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_viewer_draws_a_real_scans_keypoints_behind_the_api_key() {
    let Some(((chromium, chromedriver), [scan, next])) = prerequisites() else {
        return;
    };
    let server = ServerProcess::start(&["--api-key", KEY]).await;
    let base = format!("http://{}", server.http_addr);
    let http = reqwest::Client::new();

    // The page is public and names nothing outside; the API behind it is not.
    let page = http.get(format!("{base}/")).send().await.unwrap();
    assert_eq!(page.status(), 200);
    let csp = page.headers()["content-security-policy"].to_str().unwrap();
    assert!(csp.starts_with("default-src 'self'"), "{csp}");
    assert!(page.text().await.unwrap().contains("/viewer/viewer.js"));
    let model = http.get(format!("{base}/v1/model")).send().await.unwrap();
    assert_eq!(model.status(), 401);

    let browser = Browser::start(&chromium, &chromedriver, &[]).await;
    browser.goto(&format!("{base}/")).await;
    let state = browser.wait_for("ready", "s.ready").await;
    let context = browser
        .js("const c = document.createElement('canvas'); return !!c.getContext('webgl2');")
        .await;
    assert_eq!(
        context,
        json!(true),
        "Chromium has a (software) WebGL2 context"
    );
    assert_eq!(state["renderer"], "webgl", "{state}");
    assert_eq!(state["webgl"], json!(true), "{state}");
    // one model served: no choice to offer
    let hidden = browser
        .js("return document.getElementById('model-field').hidden;")
        .await;
    assert_eq!(hidden, json!(true), "the model selector with one model");

    // Without the key: the scan opens, and the page shows the server's 401.
    browser.type_into("#file", &scan.to_string_lossy()).await;
    let state = browser
        .wait_for(
            "the detection's 401",
            "s.lastError && s.lastError.call === 'detect'",
        )
        .await;
    assert_eq!(state["lastError"]["status"], 401, "{state}");
    assert_eq!(state["lastError"]["error_type"], "unauthenticated");
    assert_eq!(state["keypointsDrawn"], 0);
    assert!(state["points"].as_u64().unwrap() > 100_000, "{state}");
    let shown = browser
        .js("return document.getElementById('status').textContent;")
        .await;
    assert!(
        shown.as_str().unwrap().contains("HTTP 401 unauthenticated"),
        "{shown}"
    );

    // With the key, other options and ISS beside USIP.
    browser.type_into("#api-key", KEY).await;
    browser.clear("#keypoints").await;
    browser.type_into("#keypoints", "96").await;
    browser.clear("#nms").await;
    browser.type_into("#nms", "1").await;
    browser
        .js("const c = document.getElementById('compare'); c.value = 'iss'; c.dispatchEvent(new Event('change'));")
        .await;
    browser.click("#run").await;
    let state = browser
        .wait_for(
            "the keypoints drawn",
            "!s.busy && s.keypointsDrawn > 0 && s.comparisonDrawn > 0",
        )
        .await;
    let query = "keypoints=96&nms_radius=1";
    let usip = direct_detect(&http, &base, query, &scan, Some(KEY)).await;
    let iss = direct_detect(
        &http,
        &base,
        &format!("{query}&detector=iss"),
        &scan,
        Some(KEY),
    )
    .await;
    assert!(
        count(&usip) > 0 && count(&usip) <= 96,
        "{} keypoints",
        count(&usip)
    );
    assert_eq!(state["keypointsDrawn"], count(&usip), "{state}");
    assert_first_keypoint(&state["usip"], &usip, "USIP");
    assert_eq!(iss["detector"], "iss");
    assert_eq!(state["comparisonDetector"], "iss");
    assert_eq!(state["comparisonDrawn"], count(&iss), "{state}");
    assert_first_keypoint(&state["comparison"], &iss, "ISS");
    assert_eq!(state["usip"]["modelVersion"], usip["model_version"]);
    let model_line = browser
        .js("return document.getElementById('model-line').textContent;")
        .await;
    assert!(
        model_line
            .as_str()
            .unwrap()
            .contains(usip["model_version"].as_str().unwrap()),
        "{model_line}"
    );
    assert!(state["lastError"].is_null(), "{state}");

    // The canvas shows the cloud and the spheres.
    let png = browser.screenshot().await;
    save("viewer.png", &png);
    let rect = canvas_rect(&browser, "#gl").await;
    let stats = canvas_stats(&decode_png(&png), rect);
    println!("canvas {rect:?}: {stats:?}");
    assert!(stats.pixels > 100_000, "{stats:?}");
    assert!(stats.drawn > 0.05, "the canvas is almost blank: {stats:?}");
    assert!(stats.colours > 100, "too few colours: {stats:?}");
    assert!(stats.warm > 500, "no keypoint spheres to see: {stats:?}");

    // The bird's-eye view draws the same scene from above.
    let frames = state["frames"].as_u64().unwrap();
    browser.click("#view-toggle").await;
    browser
        .wait_for(
            "the bird's-eye view",
            &format!("s.view === 'bird' && s.frames > {frames}"),
        )
        .await;
    let png = browser.screenshot().await;
    save("viewer-birdseye.png", &png);
    let above = canvas_stats(&decode_png(&png), rect);
    println!("bird's-eye: {above:?}");
    assert!(
        above.drawn > 0.03 && above.warm > 300,
        "bird's-eye: {above:?}"
    );
    browser.click("#view-toggle").await;
    browser
        .wait_for("the 3D view again", "s.view === '3d'")
        .await;

    // A second scan registered onto the first, shown aligned with its matches.
    browser.type_into("#file2", &next.to_string_lossy()).await;
    let state = browser
        .wait_for(
            "the registration drawn",
            "!s.busy && (s.registration || s.lastError)",
        )
        .await;
    let reg = &state["registration"];
    // the page sends the NMS radius typed above with the registration too
    let direct = direct_register(&http, &base, &next, &scan, r#"{"nms_radius":1}"#).await;
    assert!(reg["pairs"].as_u64().unwrap() > 0, "{state}");
    assert_eq!(
        reg["pairs"],
        direct["inlier_points"].as_array().unwrap().len()
    );
    assert_eq!(reg["linesDrawn"], reg["pairs"], "{state}");
    assert_eq!(reg["inliers"], direct["inliers"]);
    assert_eq!(reg["converged"], direct["converged"]);
    assert_eq!(direct["converged"], json!(true), "{direct}");
    let png = browser.screenshot().await;
    save("viewer-registered.png", &png);
    let stats = canvas_stats(&decode_png(&png), rect);
    println!("registered: {stats:?}");
    assert!(
        stats.lavender > 500,
        "the second scan is not drawn: {stats:?}"
    );

    assert_eq!(
        state["problems"],
        json!([]),
        "script errors or CSP refusals"
    );

    // Where WebGL is missing, the 2D bird's-eye fallback draws the same keypoints.
    browser.goto(&format!("{base}/?renderer=2d")).await;
    let state = browser.wait_for("ready in 2D", "s.ready").await;
    assert_eq!(state["renderer"], "2d");
    assert_eq!(state["webgl"], json!(false));
    browser.type_into("#file", &scan.to_string_lossy()).await;
    let state = browser
        .wait_for(
            "the keypoints drawn in 2D",
            "!s.busy && s.keypointsDrawn > 0",
        )
        .await;
    // the key came back from the tab's session storage; the options are the page's defaults
    let default = direct_detect(&http, &base, "keypoints=128&nms_radius=0", &scan, Some(KEY)).await;
    assert_eq!(state["keypointsDrawn"], count(&default), "{state}");
    let png = browser.screenshot().await;
    save("viewer-2d.png", &png);
    let stats = canvas_stats(&decode_png(&png), canvas_rect(&browser, "#flat").await);
    assert!(stats.drawn > 0.03 && stats.warm > 300, "2D: {stats:?}");
    assert_eq!(
        state["problems"],
        json!([]),
        "script errors or CSP refusals"
    );
}

/// A `usip serve` with TLS on both listeners; the harness waits on plain gRPC health, so this
/// one waits on its own HTTPS readiness.
struct TlsServer {
    child: Child,
    http_addr: SocketAddr,
}

impl Drop for TlsServer {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

async fn tls_server(cert: &Path, key: &Path, ca: &str) -> TlsServer {
    let mut child = Command::new(env!("CARGO_BIN_EXE_usip"))
        .current_dir(repo())
        .args(["serve", "--model", "models/default", "--log-format", "json"])
        .args(["--grpc-addr", "127.0.0.1:0", "--http-addr", "127.0.0.1:0"])
        .arg("--tls-cert")
        .arg(cert)
        .arg("--tls-key")
        .arg(key)
        .env("RUST_LOG", "info")
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .expect("spawn usip serve");
    let out = child.stdout.take().unwrap();
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        for line in BufReader::new(out).lines().map_while(Result::ok) {
            let Ok(v) = serde_json::from_str::<Value>(&line) else {
                continue;
            };
            if v["fields"]["message"] == "listening"
                && let Some(addr) = v["fields"]["http_addr"].as_str()
            {
                let _ = tx.send(addr.parse::<SocketAddr>().unwrap());
            }
        }
    });
    let http_addr = tokio::task::block_in_place(|| rx.recv_timeout(Duration::from_secs(90)))
        .expect("the TLS server reports its addresses");
    let server = TlsServer { child, http_addr };
    let client = reqwest::Client::builder()
        .add_root_certificate(reqwest::Certificate::from_pem(ca.as_bytes()).unwrap())
        .build()
        .unwrap();
    let started = Instant::now();
    loop {
        let url = format!("https://localhost:{}/health/ready", http_addr.port());
        if client
            .get(url)
            .send()
            .await
            .is_ok_and(|r| r.status() == 200)
        {
            break;
        }
        assert!(
            started.elapsed() < Duration::from_secs(90),
            "not ready over TLS"
        );
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    server
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_viewer_works_over_tls() {
    let Some(((chromium, chromedriver), [scan, _])) = prerequisites() else {
        return;
    };
    let ca_key = rcgen::KeyPair::generate().unwrap();
    let mut ca_params = rcgen::CertificateParams::new(Vec::<String>::new()).unwrap();
    ca_params.is_ca = rcgen::IsCa::Ca(rcgen::BasicConstraints::Unconstrained);
    let ca = ca_params.self_signed(&ca_key).unwrap();
    let leaf_key = rcgen::KeyPair::generate().unwrap();
    let leaf = rcgen::CertificateParams::new(vec!["localhost".into(), "127.0.0.1".into()])
        .unwrap()
        .signed_by(&leaf_key, &ca, &ca_key)
        .unwrap();
    let dir = tempfile::tempdir().unwrap();
    let (cert, key) = (dir.path().join("server.pem"), dir.path().join("server.key"));
    std::fs::write(&cert, leaf.pem()).unwrap();
    std::fs::write(&key, leaf_key.serialize_pem()).unwrap();
    let server = tls_server(&cert, &key, &ca.pem()).await;
    let base = format!("https://localhost:{}", server.http_addr.port());

    // the certificate is the test's own CA's, which Chromium does not know
    let browser = Browser::start(&chromium, &chromedriver, &["--ignore-certificate-errors"]).await;
    browser.goto(&format!("{base}/")).await;
    let state = browser.wait_for("ready over TLS", "s.ready").await;
    assert_eq!(state["webgl"], json!(true));
    let protocol = browser.js("return location.protocol;").await;
    assert_eq!(protocol, "https:");
    assert!(state["model"]["version"].is_string(), "{state}");
    browser.type_into("#file", &scan.to_string_lossy()).await;
    let state = browser
        .wait_for(
            "the keypoints drawn over TLS",
            "!s.busy && s.keypointsDrawn > 0",
        )
        .await;
    let http = reqwest::Client::builder()
        .add_root_certificate(reqwest::Certificate::from_pem(ca.pem().as_bytes()).unwrap())
        .build()
        .unwrap();
    let direct = direct_detect(&http, &base, "keypoints=128&nms_radius=0", &scan, None).await;
    assert_eq!(state["keypointsDrawn"], count(&direct), "{state}");
    assert_first_keypoint(&state["usip"], &direct, "USIP over TLS");
    assert_eq!(
        state["problems"],
        json!([]),
        "script errors or CSP refusals"
    );
}

/// The scan as an ASCII PCD file (x y z; `{}` prints each float32 so it parses back exactly).
fn ascii_pcd(scan: &Path) -> String {
    let bytes = std::fs::read(scan).unwrap();
    let f = |b: &[u8]| f32::from_le_bytes([b[0], b[1], b[2], b[3]]);
    let n = bytes.len() / 16;
    let mut s = format!(
        "VERSION .7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH {n}\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {n}\nDATA ascii\n"
    );
    for r in bytes.chunks_exact(16) {
        s.push_str(&format!("{} {} {}\n", f(&r[0..]), f(&r[4..]), f(&r[8..])));
    }
    s
}

/// Two models served (`--models` with a tiny network beside the shipped `--model`): the page
/// offers both in the server's order with the default chosen, and its detections and
/// registrations run on the model picked (the answers' model_version, and the keypoints a
/// direct call naming that model returns).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_viewer_offers_the_served_models_and_runs_the_chosen_one() {
    let Some(((chromium, chromedriver), [scan, next])) = prerequisites() else {
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    super::models::tiny_model(dir.path());
    let server = ServerProcess::start(&["--models", dir.path().to_str().unwrap()]).await;
    let base = format!("http://{}", server.http_addr);
    let http = reqwest::Client::new();
    let served: Value = http
        .get(format!("{base}/v1/models"))
        .send()
        .await
        .unwrap()
        .json()
        .await
        .unwrap();
    let names: Vec<&str> = served["models"]
        .as_array()
        .unwrap()
        .iter()
        .map(|m| m["name"].as_str().unwrap())
        .collect();
    assert_eq!(names, ["tiny", "usip-kitti-sim"]);
    let shipped = served["models"][1]["version"].as_str().unwrap().to_string();

    let browser = Browser::start(&chromium, &chromedriver, &[]).await;
    browser.goto(&format!("{base}/")).await;
    browser.wait_for("ready", "s.ready").await;
    let selector = browser
        .js("const s = document.getElementById('model');
             return { hidden: document.getElementById('model-field').hidden, chosen: s.value,
                      options: [...s.options].map((o) => o.value) };")
        .await;
    assert_eq!(
        selector,
        json!({"hidden": false, "chosen": "usip-kitti-sim", "options": ["tiny", "usip-kitti-sim"]}),
        "the selector offers both, the default chosen"
    );
    let line = browser
        .js("return document.getElementById('model-line').textContent;")
        .await;
    assert!(
        line.as_str().unwrap().contains("descriptors fpfh, shot"),
        "{line}"
    );

    // tiny picked, then a scan opened: its detection runs on tiny, within tiny's M of 64
    browser
        .js("const s = document.getElementById('model'); s.value = 'tiny'; s.dispatchEvent(new Event('change'));")
        .await;
    let line = browser
        .js("return document.getElementById('model-line').textContent;")
        .await;
    assert!(
        line.as_str()
            .unwrap()
            .contains("descriptors fpfh, shot, learned"),
        "{line}"
    );
    browser.type_into("#file", &scan.to_string_lossy()).await;
    let state = browser
        .wait_for("tiny's keypoints", "!s.busy && s.keypointsDrawn > 0")
        .await;
    assert!(state["lastError"].is_null(), "{state}");
    assert_eq!(state["usip"]["modelVersion"], super::models::TINY_VERSION);
    let direct = direct_detect(
        &http,
        &base,
        "keypoints=64&nms_radius=0&model=tiny",
        &scan,
        None,
    )
    .await;
    assert_eq!(state["keypointsDrawn"], count(&direct), "{state}");
    assert_first_keypoint(&state["usip"], &direct, "tiny");

    // a second scan registers on tiny too
    browser.type_into("#file2", &next.to_string_lossy()).await;
    let state = browser
        .wait_for(
            "the registration on tiny",
            "!s.busy && (s.registration || s.lastError)",
        )
        .await;
    assert!(state["lastError"].is_null(), "{state}");
    assert_eq!(
        state["registration"]["modelVersion"],
        super::models::TINY_VERSION
    );

    // back to the default: the next detection runs on it
    browser
        .js("const s = document.getElementById('model'); s.value = 'usip-kitti-sim'; s.dispatchEvent(new Event('change'));")
        .await;
    browser.click("#run").await;
    let state = browser
        .wait_for(
            "the default model's keypoints",
            &format!("!s.busy && s.usip && s.usip.modelVersion === {shipped:?}"),
        )
        .await;
    let direct = direct_detect(&http, &base, "keypoints=64&nms_radius=0", &scan, None).await;
    assert_first_keypoint(&state["usip"], &direct, "the default model");
    assert_eq!(
        state["problems"],
        json!([]),
        "script errors or CSP refusals"
    );
}

/// `detector=` (no browser needed): each classical detector answers exactly k keypoints on a
/// real scan, sorted, with sigma in (0, 1], named in the answer, the same from a PCD body of
/// the same points; usip is the model's own answer; a bad name and a descriptor are refused.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn detector_puts_a_classical_baseline_in_the_models_place() {
    let Some([scan, _]) = scans() else {
        return;
    };
    let server = ServerProcess::start(&[]).await;
    let base = format!("http://{}", server.http_addr);
    let http = reqwest::Client::new();
    let sigmas = |v: &Value| -> Vec<f64> {
        v["keypoints"]
            .as_array()
            .unwrap()
            .iter()
            .map(|k| k["sigma"].as_f64().unwrap())
            .collect()
    };
    let pcd = ascii_pcd(&scan);
    for name in ["iss", "harris3d", "sift3d"] {
        let v = direct_detect(
            &http,
            &base,
            &format!("keypoints=40&detector={name}"),
            &scan,
            None,
        )
        .await;
        assert_eq!(v["detector"], name);
        assert_eq!(count(&v), 40, "{name}: exactly k");
        let s = sigmas(&v);
        assert!(s.windows(2).all(|w| w[0] <= w[1]), "{name}: sorted {s:?}");
        assert!(s.iter().all(|&x| x > 0.0 && x <= 1.0), "{name}: {s:?}");
        assert!(
            v["proposals"].as_u64().unwrap() > 0,
            "{name} finds candidates"
        );
        let from_pcd: Value = http
            .post(format!("{base}/v1/detect?keypoints=40&detector={name}"))
            .header("content-type", "application/x-pcd")
            .body(pcd.clone())
            .send()
            .await
            .unwrap()
            .json()
            .await
            .unwrap();
        assert_eq!(from_pcd["keypoints"], v["keypoints"], "{name}: PCD body");
    }
    let usip = direct_detect(&http, &base, "keypoints=40&detector=usip", &scan, None).await;
    let plain = direct_detect(&http, &base, "keypoints=40", &scan, None).await;
    assert!(usip.get("detector").is_none(), "{usip}");
    assert_eq!(usip["keypoints"], plain["keypoints"]);
    for (query, field) in [
        ("detector=sift", "detector"),
        ("detector=iss&descriptor=fpfh", "descriptor"),
    ] {
        let r = http
            .post(format!("{base}/v1/detect?{query}"))
            .header("content-type", "application/octet-stream")
            .body(std::fs::read(&scan).unwrap())
            .send()
            .await
            .unwrap();
        assert_eq!(r.status(), 400, "{query}");
        let e: Value = r.json().await.unwrap();
        assert_eq!(e["error_type"], "malformed");
        assert!(e["error"].as_str().unwrap().contains(field), "{query}: {e}");
    }
}
