//! The web viewer at `GET /`: one page that opens a scan, sends it to this server's own API and
//! draws the cloud and its keypoints in 3D. Its script and three.js (0.170.0 from npm, MIT, in
//! `viewer/three/` with its licence) are compiled into the binary, so a fresh build needs no
//! npm and the page fetches nothing from elsewhere: its Content-Security-Policy allows only
//! this origin. The page is public; its API calls carry the key typed into it.

use std::sync::{Arc, LazyLock};

use axum::Router;
use axum::response::{IntoResponse, Response};
use axum::routing::get;
use http::{HeaderValue, header};

use super::state::AppState;

const INDEX_HTML: &str = include_str!("viewer/index.html");
const VIEWER_JS: &str = include_str!("viewer/viewer.js");
const VIEWER_CSS: &str = include_str!("viewer/viewer.css");
const THREE_JS: &str = include_str!("viewer/three/three.module.min.js");
const THREE_LICENSE: &str = include_str!("viewer/three/LICENSE");
const ORBIT_CONTROLS_JS: &str = include_str!("viewer/three/OrbitControls.js");
const PCD_LOADER_JS: &str = include_str!("viewer/three/PCDLoader.js");
const PLY_LOADER_JS: &str = include_str!("viewer/three/PLYLoader.js");

/// Only this origin: no script, style or connection elsewhere, no inline script, no framing.
const CSP: &str = "default-src 'self'; script-src 'self'; style-src 'self'; img-src 'self' data: blob:; \
                   connect-src 'self'; object-src 'none'; base-uri 'none'; form-action 'none'; frame-ancestors 'none'";

/// The three.js addons import the bare name `three`, which only an import map (an inline
/// script the CSP forbids) resolves: they are served importing the embedded file instead,
/// so the vendored copies stay byte for byte as npm ships them.
fn addon(source: &'static str) -> String {
    source.replace("from 'three';", "from './three.module.min.js';")
}

static ADDONS: LazyLock<[String; 3]> = LazyLock::new(|| {
    [
        addon(ORBIT_CONTROLS_JS),
        addon(PCD_LOADER_JS),
        addon(PLY_LOADER_JS),
    ]
});

/// The files under `/viewer/`.
pub const ASSETS: &[&str] = &[
    "viewer.js",
    "viewer.css",
    "three.module.min.js",
    "OrbitControls.js",
    "PCDLoader.js",
    "PLYLoader.js",
    "three-LICENSE.txt",
];

/// An asset under `/viewer/`: its content type and text, or None for an unknown name.
pub fn asset(name: &str) -> Option<(&'static str, &'static str)> {
    const JS: &str = "text/javascript; charset=utf-8";
    Some(match name {
        "viewer.js" => (JS, VIEWER_JS),
        "viewer.css" => ("text/css; charset=utf-8", VIEWER_CSS),
        "three.module.min.js" => (JS, THREE_JS),
        "OrbitControls.js" => (JS, ADDONS[0].as_str()),
        "PCDLoader.js" => (JS, ADDONS[1].as_str()),
        "PLYLoader.js" => (JS, ADDONS[2].as_str()),
        "three-LICENSE.txt" => ("text/plain; charset=utf-8", THREE_LICENSE),
        _ => return None,
    })
}

fn page(content_type: &'static str, body: &'static str) -> Response {
    let mut response = ([(header::CONTENT_TYPE, content_type)], body).into_response();
    let headers = response.headers_mut();
    for (name, value) in [
        (header::CONTENT_SECURITY_POLICY, CSP),
        (header::X_CONTENT_TYPE_OPTIONS, "nosniff"),
        (header::REFERRER_POLICY, "no-referrer"),
        // a new server version's page is picked up at once; the assets are small and local
        (header::CACHE_CONTROL, "no-cache"),
    ] {
        headers.insert(name, HeaderValue::from_static(value));
    }
    response
}

/// `GET /` and one `GET /viewer/NAME` a file, outside the API key (the page's own calls send
/// it); any other name falls to the router's 404.
pub fn routes() -> Router<Arc<AppState>> {
    let mut router = Router::new().route(
        "/",
        get(|| async { page("text/html; charset=utf-8", INDEX_HTML) }),
    );
    for &name in ASSETS {
        let (content_type, body) = asset(name).expect("every listed asset is served");
        router = router.route(
            &format!("/viewer/{name}"),
            get(move || async move { page(content_type, body) }),
        );
    }
    router
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_script_the_page_loads_is_served_and_imports_only_served_files() {
        let mut scripts = vec!["viewer.js".to_string()];
        for line in INDEX_HTML.lines() {
            for attr in ["src=\"/viewer/", "href=\"/viewer/"] {
                if let Some(at) = line.find(attr) {
                    let rest = &line[at + attr.len()..];
                    let name = &rest[..rest.find('"').unwrap()];
                    assert!(asset(name).is_some(), "index.html loads {name}");
                }
            }
        }
        // follow the module imports from viewer.js: every one is a served file, none is bare
        while let Some(name) = scripts.pop() {
            let (_, text) = asset(&name).unwrap_or_else(|| panic!("{name} is not served"));
            for (at, _) in text.match_indices(" from '") {
                let rest = &text[at + 7..];
                let target = &rest[..rest.find('\'').unwrap()];
                let file = target
                    .strip_prefix("./")
                    .unwrap_or_else(|| panic!("{name} imports {target}, not a file beside it"));
                if !scripts.contains(&file.to_string()) && file != "three.module.min.js" {
                    scripts.push(file.to_string());
                }
                assert!(asset(file).is_some(), "{name} imports {file}");
            }
        }
        assert!(asset("../Cargo.toml").is_none());
        for name in ASSETS {
            assert!(asset(name).is_some(), "{name}");
        }
    }

    #[test]
    fn the_page_names_no_other_origin() {
        for (name, text) in [
            ("index.html", INDEX_HTML),
            ("viewer.js", VIEWER_JS),
            ("viewer.css", VIEWER_CSS),
        ] {
            for scheme in ["http://", "https://", "//cdn"] {
                assert!(!text.contains(scheme), "{name} names {scheme}");
            }
        }
        assert!(THREE_LICENSE.contains("MIT License"));
        assert!(THREE_JS.starts_with("/**\n * @license"));
    }
}
