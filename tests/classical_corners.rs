//! The classical detectors must find the corners of synthetic boxes: ISS and Harris-3D the
//! eight corners of a floating box (their eight strongest candidates, one per corner) and
//! Harris-3D those of a box on the ground; SIFT-3D, a detector of height extrema, the four
//! roof corners of a box on the ground.

use usip::classical::{Harris3d, Iss, Sift3d, SiftParams};
use usip::detect::Keypoint;

/// The surface of an axis-aligned box `size` metres at `origin`, sampled on a grid. Each pair
/// of opposite faces has its own spacing (as a lidar samples surfaces unevenly), which breaks
/// the symmetry that would make ISS's eigenvalue-ratio test reject an exact corner.
fn box_surface(origin: [f32; 3], size: [f32; 3], spacing: [f32; 3]) -> Vec<[f32; 3]> {
    let mut pts = Vec::new();
    for axis in 0..3 {
        let (u, v) = ((axis + 1) % 3, (axis + 2) % 3);
        let h = spacing[axis];
        let (nu, nv) = (
            (size[u] / h).round() as usize,
            (size[v] / h).round() as usize,
        );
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
fn assert_strongest_are_corners(
    name: &str,
    mut cands: Vec<Keypoint>,
    corners: &[[f32; 3]],
    tol: f32,
) {
    cands.sort_by(|a, b| a.sigma.total_cmp(&b.sigma));
    assert!(cands.len() >= 8, "{name}: only {} candidates", cands.len());
    let best = &cands[..8];
    for c in corners {
        let d = best
            .iter()
            .map(|k| dist(&k.position, c))
            .fold(f32::INFINITY, f32::min);
        assert!(
            d <= tol,
            "{name}: corner {c:?} is {d:.2} m from the 8 strongest {best:?}"
        );
    }
}

const ORIGIN: [f32; 3] = [12.0, -4.0, -1.0];
const SIZE: [f32; 3] = [6.0, 5.0, 4.0];
const SPACING: [f32; 3] = [0.1, 0.12, 0.14];

#[test]
fn iss_finds_the_box_corners() {
    let pts = box_surface(ORIGIN, SIZE, SPACING);
    let cands = Iss::default().candidates(&pts);
    // With a 2 m salient radius the third eigenvalue peaks about 1 m inside each corner, on a
    // face; 1.2 m is still far less than half the shortest edge, so each corner is found apart.
    assert_strongest_are_corners("iss", cands, &corners(ORIGIN, SIZE), 1.2);
}

#[test]
fn harris3d_finds_the_box_corners() {
    let pts = box_surface(ORIGIN, SIZE, SPACING);
    let cands = Harris3d::default().candidates(&pts);
    // Refinement moves each corner to the tangent-plane intersection; normals blended across
    // edges within the 1 m radius leave it about 0.2 m inside.
    assert_strongest_are_corners("harris3d", cands.clone(), &corners(ORIGIN, SIZE), 0.3);
    assert_eq!(
        cands.len(),
        8,
        "harris3d: only corners pass the threshold: {cands:?}"
    );
}

/// A box standing on a ground plane (no bottom face), the ground sampled every 0.2 m.
fn box_on_ground(size: [f32; 3]) -> Vec<[f32; 3]> {
    let mut pts: Vec<[f32; 3]> = box_surface([0.0; 3], size, SPACING)
        .into_iter()
        .filter(|p| p[2] > 0.01)
        .collect();
    for i in -60..=60 {
        for j in -60..=60 {
            let p = [i as f32 * 0.2, j as f32 * 0.2, 0.0];
            if !(p[0] > 0.0 && p[0] < size[0] && p[1] > 0.0 && p[1] < size[1]) {
                pts.push(p);
            }
        }
    }
    pts
}

#[test]
fn harris3d_finds_the_corners_of_a_box_on_the_ground() {
    // the bottom corners are where two walls meet the ground: three normals again
    let size = [6.0, 5.0, 2.5];
    let cands = Harris3d::default().candidates(&box_on_ground(size));
    assert_strongest_are_corners("harris3d", cands, &corners([0.0; 3], size), 0.3);
}

#[test]
fn sift3d_finds_the_top_corners_of_a_box_on_the_ground() {
    // SIFT-3D smooths height, so it finds height blobs and convex top corners; the bottom
    // corners of a box are no height extrema. At the paper's min contrast 0.1 only the roof's
    // blob passes on a box this small; at 0.05 the four roof corners pass too.
    let size = [6.0, 5.0, 2.5];
    let pts = box_on_ground(size);
    let paper = Sift3d::default().candidates(&pts);
    assert!(!paper.is_empty());
    for k in &paper {
        let p = k.position;
        let on_roof = (p[2] - size[2]).abs() < 0.3
            && (0.0..=size[0]).contains(&p[0])
            && (0.0..=size[1]).contains(&p[1]);
        assert!(on_roof, "sift3d at contrast 0.1 fired off the roof: {p:?}");
    }
    let sift = Sift3d {
        params: SiftParams {
            min_contrast: 0.05,
            ..Default::default()
        },
        ..Default::default()
    };
    let cands = sift.candidates(&pts);
    let top: Vec<[f32; 3]> = corners([0.0; 3], size)
        .into_iter()
        .filter(|c| c[2] > 0.0)
        .collect();
    for c in &top {
        let d = cands
            .iter()
            .map(|k| dist(&k.position, c))
            .fold(f32::INFINITY, f32::min);
        assert!(
            d <= 0.8,
            "sift3d: roof corner {c:?} is {d:.2} m from every keypoint"
        );
    }
    // and the flat ground far from the box stays quiet
    assert!(
        cands
            .iter()
            .all(|k| k.position[0].hypot(k.position[1]) < 12.0)
    );
}
