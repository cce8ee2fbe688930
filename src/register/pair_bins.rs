//! FPFH's pair features of one point against its neighbours, binned, lane-wise: Open3D's
//! `ComputePairFeatures` in the same f64 arithmetic, branch-free so it runs on AVX-512 or
//! AVX2 lanes (SPFH is 70% of a registration's descriptor time, and scalar code spent half of
//! it in atan2 and floor). Theta's bin comes from comparing with the bin edges' cosines, which
//! agrees with atan2 except within rounding of an edge.

/// Neighbours a pass holds: two AVX-512 vectors of f64.
pub const LANES: usize = 16;

/// cos of the theta bin edges in (0, pi): pi/11, 3pi/11, ..., 9pi/11. Edge k of 11 equal bins
/// over (-pi, pi] sits at -pi + 2pi k / 11, so the edges below 0 mirror these.
const COS_EDGES: [f64; 5] = [
    0.959_492_973_614_497_4,
    0.654_860_733_945_285_1,
    0.142_314_838_273_285_14,
    -0.415_415_013_001_886_4,
    -0.841_253_532_831_181_1,
];

/// One pass of up to [`LANES`] neighbours, as columns.
#[derive(Default)]
pub struct Lanes {
    pub p: [[f64; LANES]; 3],
    pub n: [[f64; LANES]; 3],
}

/// Bin of a value already scaled to 0..11, as Open3D's floor then clamp to 0..=10: for values
/// clamped into [0, 10] truncation is floor, and NaN clamps to 0 as its floor casts to 0.
#[inline(always)]
#[allow(clippy::manual_clamp)] // clamp keeps NaN, and NaN must land in bin 0
fn clamped(v: f64) -> f64 {
    v.max(0.0).min(10.0)
}

#[inline(always)]
fn pick(c: bool, a: f64, b: f64) -> f64 {
    if c { a } else { b }
}

/// The (theta, alpha, phi) bins of the pairs (centre `c` with normal `cn`, neighbour l), each
/// as an f64 to truncate; a degenerate pair gets Open3D's zero features (bin 5 each). A lane
/// whose theta needs atan2's special cases (x = y = 0, or not finite) gets theta bin -1.
#[multiversion::multiversion(targets("x86_64+avx512f+avx512vl+avx2+fma", "x86_64+avx2+fma"))]
pub fn pair_bins(c: [f64; 3], cn: [f64; 3], nb: &Lanes, bins: &mut [[f64; LANES]; 3]) {
    let [theta_bins, alpha_bins, phi_bins] = bins;
    for l in 0..LANES {
        let (dx, dy, dz) = (nb.p[0][l] - c[0], nb.p[1][l] - c[1], nb.p[2][l] - c[2]);
        let (nx, ny, nz) = (nb.n[0][l], nb.n[1][l], nb.n[2][l]);
        let d = (dx * dx + dy * dy + dz * dz).sqrt();
        let angle1 = (cn[0] * dx + cn[1] * dy + cn[2] * dz) / d;
        let angle2 = (nx * dx + ny * dy + nz * dz) / d;
        // the frame starts at the point whose normal is closer to the connecting line
        let swap = angle1.abs() < angle2.abs();
        let (ax, ay, az) = (
            pick(swap, nx, cn[0]),
            pick(swap, ny, cn[1]),
            pick(swap, nz, cn[2]),
        );
        let (bx, by, bz) = (
            pick(swap, cn[0], nx),
            pick(swap, cn[1], ny),
            pick(swap, cn[2], nz),
        );
        let (ex, ey, ez) = (
            pick(swap, -dx, dx),
            pick(swap, -dy, dy),
            pick(swap, -dz, dz),
        );
        let phi = pick(swap, -angle2, angle1);
        // v = e × a, w = a × v
        let (vx, vy, vz) = (ey * az - ez * ay, ez * ax - ex * az, ex * ay - ey * ax);
        let vn = (vx * vx + vy * vy + vz * vz).sqrt();
        let (vx, vy, vz) = (vx / vn, vy / vn, vz / vn);
        let (wx, wy, wz) = (ay * vz - az * vy, az * vx - ax * vz, ax * vy - ay * vx);
        let y = wx * bx + wy * by + wz * bz;
        let x = ax * bx + ay * by + az * bz;
        let alpha = vx * bx + vy * by + vz * bz;
        let degenerate = d == 0.0 || vn == 0.0;
        let r = (x * x + y * y).sqrt();
        // theta in [0, pi]: cos falls with theta, so the bin counts the edges with x <= r cos;
        // in [-pi, 0) (y = -0 is atan2's -pi side) it rises: 5 less those with x < r cos
        let up = y.to_bits() >> 63 == 0;
        let mut count = 0.0;
        for e in COS_EDGES {
            let edge = r * e;
            count += pick(up, pick(x <= edge, 1.0, 0.0), pick(x < edge, -1.0, 0.0));
        }
        let theta = 5.0 + count;
        let special = !(r > 0.0 && r < f64::INFINITY);
        theta_bins[l] = pick(degenerate, 5.0, pick(special, -1.0, theta));
        alpha_bins[l] = pick(degenerate, 5.0, clamped(11.0 * (alpha + 1.0) * 0.5));
        phi_bins[l] = pick(degenerate, 5.0, clamped(11.0 * (phi + 1.0) * 0.5));
    }
}

#[cfg(test)]
mod tests {
    use std::f64::consts::PI;

    use nalgebra::Vector3;
    use rand::{Rng, SeedableRng};

    use super::*;

    /// Open3D's `ComputePairFeatures` with atan2, written as plainly as Open3D does.
    fn reference(
        p1: Vector3<f64>,
        n1: Vector3<f64>,
        p2: Vector3<f64>,
        n2: Vector3<f64>,
    ) -> [u8; 3] {
        let floor_bin = |v: f64| (v.floor() as i64).clamp(0, 10) as u8;
        let mut dp = p2 - p1;
        let d = dp.norm();
        if d == 0.0 {
            return [5; 3];
        }
        let (mut a, mut b) = (n1, n2);
        let (angle1, angle2) = (n1.dot(&dp) / d, n2.dot(&dp) / d);
        let phi = if angle1.abs() < angle2.abs() {
            std::mem::swap(&mut a, &mut b);
            dp = -dp;
            -angle2
        } else {
            angle1
        };
        let v = dp.cross(&a);
        if v.norm() == 0.0 {
            return [5; 3];
        }
        let v = v / v.norm();
        let w = a.cross(&v);
        let theta = w.dot(&b).atan2(a.dot(&b));
        [
            floor_bin(11.0 * (theta + PI) / (2.0 * PI)),
            floor_bin(11.0 * (v.dot(&b) + 1.0) * 0.5),
            floor_bin(11.0 * (phi + 1.0) * 0.5),
        ]
    }

    #[test]
    fn lanes_bin_as_open3d_s_scalar_features_with_atan2() {
        let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(11);
        let unit = |rng: &mut rand_pcg::Pcg64Mcg| {
            Vector3::new(
                rng.random_range(-1.0..1.0),
                rng.random_range(-1.0..1.0),
                rng.random_range(-1.0..1.0f64),
            )
            .normalize()
        };
        let mut checked = 0;
        let mut seen = [[false; 11]; 3];
        for round in 0..2000 {
            let c = Vector3::new(
                rng.random_range(-20.0..20.0),
                rng.random_range(-20.0..20.0),
                -1.7,
            );
            let cn = unit(&mut rng);
            let mut nb = Lanes::default();
            let mut want = [[0u8; 3]; LANES];
            for (l, w) in want.iter_mut().enumerate() {
                let p = match (round % 4, l) {
                    // the centre itself and coplanar twins: the degenerate and exact-zero cases
                    (0, 0) => c,
                    _ => c + unit(&mut rng) * rng.random_range(0.0..1.5),
                };
                let n = if round % 4 == 1 && l % 2 == 0 {
                    cn
                } else {
                    unit(&mut rng)
                };
                for k in 0..3 {
                    nb.p[k][l] = p[k];
                    nb.n[k][l] = n[k];
                }
                *w = reference(c, cn, p, n);
            }
            let mut bins = [[0.0; LANES]; 3];
            pair_bins([c.x, c.y, c.z], [cn.x, cn.y, cn.z], &nb, &mut bins);
            for l in 0..LANES {
                if bins[0][l] < 0.0 {
                    continue;
                }
                let got = [bins[0][l] as u8, bins[1][l] as u8, bins[2][l] as u8];
                assert_eq!(got, want[l], "round {round} lane {l}");
                for k in 0..3 {
                    seen[k][got[k] as usize] = true;
                }
                checked += 1;
            }
        }
        assert!(checked > 31_000, "{checked}");
        assert!(
            seen.iter().all(|s| s.iter().all(|&b| b)),
            "every bin of each feature is hit"
        );
    }
}
