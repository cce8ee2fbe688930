//! Each classical detector must find the eight corners of a floating box: its strongest
//! candidates lie at the corners, one per corner, and the rest of the surface stays quiet.

use usip::classical::{Harris3d, Iss, Sift3d};
use usip::detect::Keypoint;

/// The surface of an axis-aligned box `size` metres at `origin`, sampled on a grid. Each pair
/// of opposite faces has its own spacing (as a lidar samples surfaces unevenly), which breaks
/// the symmetry that would make ISS's eigenvalue-ratio test reject an exact corner.
fn box_surface(origin: [f32; 3], size: [f32; 3], spacing: [f32; 3]) -> Vec<[f32; 3]> {
    let mut pts = Vec::new();
    for axis in 0..3 {
        let (u, v) = ((axis + 1) % 3, (axis + 2) % 3);
        let h = spacing[axis];
        let (nu, nv) = ((size[u] / h).round() as usize, (size[v] / h).round() as usize);
        for side in [0.0, size[axis]] {
            for a in 0..=nu {
                for b in 0..=nv {
                    let mut p = [0.0f32; 3];
                    p[axis] = side;
                    p[u] = (a as f32 * h).min(size[u]);
                    p[v] = (b as f32 * h).min(size[v]);
                    pts.push([p[0] + origin[0], p[1] + origin[1], p[2] + origin[2]]);
                }
            }
        }
    }
    pts
}

fn corners(origin: [f32; 3], size: [f32; 3]) -> Vec<[f32; 3]> {
    (0..8)
        .map(|c| {
            [
                origin[0] + if c & 1 == 1 { size[0] } else { 0.0 },
                origin[1] + if c & 2 == 2 { size[1] } else { 0.0 },
                origin[2] + if c & 4 == 4 { size[2] } else { 0.0 },
            ]
        })
        .collect()
}

fn dist(a: &[f32; 3], b: &[f32; 3]) -> f32 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
}

/// The 8 smallest-sigma candidates, one within `tol` of each corner.
fn assert_strongest_are_corners(name: &str, mut cands: Vec<Keypoint>, corners: &[[f32; 3]], tol: f32) {
    cands.sort_by(|a, b| a.sigma.total_cmp(&b.sigma));
    assert!(cands.len() >= 8, "{name}: only {} candidates", cands.len());
    let best = &cands[..8];
    for c in corners {
        let d = best.iter().map(|k| dist(&k.position, c)).fold(f32::INFINITY, f32::min);
        assert!(d <= tol, "{name}: corner {c:?} is {d:.2} m from the 8 strongest {best:?}");
    }
}

const ORIGIN: [f32; 3] = [12.0, -4.0, -1.0];

#[test]
fn iss_finds_the_box_corners() {
    let size = [6.0, 5.0, 4.0];
    let pts = box_surface(ORIGIN, size, [0.1, 0.12, 0.14]);
    let cands = Iss::default().candidates(&pts);
    assert_strongest_are_corners("iss", cands, &corners(ORIGIN, size), 0.6);
}

#[test]
fn harris3d_finds_the_box_corners() {
    let size = [6.0, 5.0, 4.0];
    let pts = box_surface(ORIGIN, size, [0.1, 0.12, 0.14]);
    let cands = Harris3d::default().candidates(&pts);
    // refinement puts Harris corners on the tangent-plane intersection
    assert_strongest_are_corners("harris3d", cands.clone(), &corners(ORIGIN, size), 0.15);
    assert_eq!(cands.len(), 8, "harris3d: only corners pass the threshold: {cands:?}");
}

#[test]
fn sift3d_finds_the_box_corners() {
    let size = [2.4, 2.0, 1.6];
    let pts = box_surface(ORIGIN, size, [0.1, 0.12, 0.14]);
    let cands = Sift3d::default().candidates(&pts);
    assert_strongest_are_corners("sift3d", cands, &corners(ORIGIN, size), 0.6);
}
