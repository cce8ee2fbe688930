//! Synthetic lidar-like scenes for tests: ground, walls, a box and a cylinder with their
//! analytic normals, in a sensor frame whose ground lies 1.7 m below the origin.

use nalgebra::{Matrix4, Rotation3, Translation3, Vector3, Vector4};
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64;

pub struct Scene {
    pub points: Vec<[f32; 3]>,
    pub normals: Vec<[f32; 3]>,
}

const GROUND_Z: f32 = -1.7;

/// `density` points per m², objects placed by `layout` (different layouts are unrelated).
pub fn scene(seed: u64, density: f32, layout: u32) -> Scene {
    let mut rng = Pcg64::seed_from_u64(seed);
    let mut s = Scene {
        points: Vec::new(),
        normals: Vec::new(),
    };
    let patch = |s: &mut Scene,
                 rng: &mut Pcg64,
                 area: f32,
                 f: &dyn Fn(f32, f32) -> ([f32; 3], [f32; 3])| {
        let n = (area * density).round() as usize;
        for _ in 0..n {
            let (p, nrm) = f(rng.random::<f32>(), rng.random::<f32>());
            s.points.push(p);
            s.normals.push(nrm);
        }
    };
    let o = layout as f32;
    // ground 12 m × 12 m
    patch(&mut s, &mut rng, 144.0, &|u, v| {
        ([u * 12.0 - 6.0, v * 12.0 - 6.0, GROUND_Z], [0.0, 0.0, 1.0])
    });
    // a wall at x = 6 (layout 0) or y = 6 (others), 3 m high, facing the sensor
    if layout == 0 {
        patch(&mut s, &mut rng, 36.0, &|u, v| {
            ([6.0, u * 12.0 - 6.0, GROUND_Z + v * 3.0], [-1.0, 0.0, 0.0])
        });
    } else {
        patch(&mut s, &mut rng, 36.0, &|u, v| {
            ([u * 12.0 - 6.0, 6.0, GROUND_Z + v * 3.0], [0.0, -1.0, 0.0])
        });
    }
    // an axis-aligned box 1.6 × 1.2 × 1.4 standing on the ground: five faces, no bottom
    let (bx, by, bz) = (2.5 - 4.0 * o, 2.0 + o, GROUND_Z + 0.7);
    let (hx, hy, hz) = (0.8f32, 0.6f32, 0.7f32);
    for axis in 0..3 {
        for sign in [-1.0f32, 1.0] {
            if axis == 2 && sign < 0.0 {
                continue;
            }
            let h = [hx, hy, hz];
            let (a, b) = ((axis + 1) % 3, (axis + 2) % 3);
            patch(&mut s, &mut rng, 4.0 * h[a] * h[b], &|u, v| {
                let mut p = [0.0f32; 3];
                p[axis] = sign * h[axis];
                p[a] = (2.0 * u - 1.0) * h[a];
                p[b] = (2.0 * v - 1.0) * h[b];
                let mut n = [0.0f32; 3];
                n[axis] = sign;
                ([p[0] + bx, p[1] + by, p[2] + bz], n)
            });
        }
    }
    // a cylinder of radius 0.9 and height 3
    let (cx, cy, r) = (-3.0 + 5.0 * o, -2.5 - o, 0.9f32);
    patch(
        &mut s,
        &mut rng,
        2.0 * std::f32::consts::PI * r * 3.0,
        &|u, v| {
            let a = u * 2.0 * std::f32::consts::PI;
            let (c, sn) = (a.cos(), a.sin());
            ([cx + r * c, cy + r * sn, GROUND_Z + v * 3.0], [c, sn, 0.0])
        },
    );
    s
}

/// A pose from roll, pitch, yaw (rad) and a translation.
pub fn pose(roll: f64, pitch: f64, yaw: f64, t: [f64; 3]) -> Matrix4<f64> {
    let r = Rotation3::from_euler_angles(roll, pitch, yaw);
    Translation3::new(t[0], t[1], t[2]).to_homogeneous() * r.to_homogeneous()
}

pub fn apply(t: &Matrix4<f64>, p: &[f32; 3]) -> [f32; 3] {
    let h = t * Vector4::new(p[0] as f64, p[1] as f64, p[2] as f64, 1.0);
    [h.x as f32, h.y as f32, h.z as f32]
}

pub fn rotate(t: &Matrix4<f64>, n: &[f32; 3]) -> [f32; 3] {
    let r = t.fixed_view::<3, 3>(0, 0) * Vector3::new(n[0] as f64, n[1] as f64, n[2] as f64);
    [r.x as f32, r.y as f32, r.z as f32]
}

/// Adds isotropic Gaussian noise of standard deviation `sigma` (Box-Muller).
pub fn jitter(points: &[[f32; 3]], sigma: f32, seed: u64) -> Vec<[f32; 3]> {
    let mut rng = Pcg64::seed_from_u64(seed);
    let mut g = move || {
        let (u, v): (f32, f32) = (rng.random::<f32>().max(1e-12), rng.random());
        (-2.0 * u.ln()).sqrt() * (2.0 * std::f32::consts::PI * v).cos()
    };
    points
        .iter()
        .map(|p| [p[0] + sigma * g(), p[1] + sigma * g(), p[2] + sigma * g()])
        .collect()
}

/// Rotation angle (deg) and translation distance (m) between two poses.
pub fn pose_error(a: &Matrix4<f64>, b: &Matrix4<f64>) -> (f64, f64) {
    let d = a.try_inverse().expect("rigid") * b;
    let cos = ((d.fixed_view::<3, 3>(0, 0).trace() - 1.0) / 2.0).clamp(-1.0, 1.0);
    (cos.acos().to_degrees(), d.fixed_view::<3, 1>(0, 3).norm())
}

/// One point per occupied voxel (the first seen) with its normal: a stand-in voxel filter.
pub fn voxel(s: &Scene, size: f32) -> Scene {
    let mut seen = std::collections::HashSet::new();
    let mut out = Scene {
        points: Vec::new(),
        normals: Vec::new(),
    };
    for (p, n) in s.points.iter().zip(&s.normals) {
        let key = p.map(|c| (c / size).floor() as i64);
        if seen.insert(key) {
            out.points.push(*p);
            out.normals.push(*n);
        }
    }
    out
}
