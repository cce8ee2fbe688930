//! Eigen-decomposition of a symmetric 3x3 covariance without iterating to a tolerance: Newton
//! steps from zero to the smallest root of the characteristic polynomial (monotone, as the
//! polynomial is concave and rising below its smallest root), the other two from the
//! quadratic that remains, then the null vector by cross products. Straight-line code, so
//! [`smallest_eigen_lanes`] runs a leaf's worth of covariances in vector lanes; nalgebra's
//! `SymmetricEigen` iterates, costs several times more, and remains the fallback where this is
//! ill-conditioned (a repeated smallest eigenvalue, or no convergence in the fixed steps).

use nalgebra::{Matrix3, SymmetricEigen};

/// Eigenvalues in ascending order and a unit eigenvector of the smallest.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct SmallestEigen {
    pub values: [f64; 3],
    pub vector: [f64; 3],
}

/// Covariances decomposed together by [`smallest_eigen_lanes`].
pub const LANES: usize = 16;

/// Newton steps: a plane's smallest root (far below the others) converges in three or four;
/// the rest are for neighbourhoods whose two smallest are closer.
const NEWTON_STEPS: usize = 10;

/// The eigenvalues of symmetric `a` and a unit eigenvector of its smallest one, one matrix at
/// a time: the definition that [`smallest_eigen_lanes`] is tested against.
#[cfg(test)]
pub fn smallest_eigen(a: &Matrix3<f64>) -> SmallestEigen {
    let upper = [
        a[(0, 0)],
        a[(0, 1)],
        a[(0, 2)],
        a[(1, 1)],
        a[(1, 2)],
        a[(2, 2)],
    ];
    match closed_form(upper) {
        (e, true) => e,
        _ => iterative(a),
    }
}

/// [`smallest_eigen`] of `n` (at most [`LANES`]) covariances at once, given as their upper
/// triangles (xx, xy, xz, yy, yz, zz) by lane; the same values as one at a time, bit for bit.
pub fn smallest_eigen_lanes(upper: &[[f64; LANES]; 6], n: usize) -> [SmallestEigen; LANES] {
    let mut lanes = Lanes {
        values: [[0.0; LANES]; 3],
        vector: [[0.0; LANES]; 3],
        ok: [false; LANES],
    };
    closed_form_lanes(upper, &mut lanes);
    std::array::from_fn(|l| {
        if l >= n {
            SmallestEigen::default()
        } else if lanes.ok[l] {
            SmallestEigen {
                values: lanes.values.map(|v| v[l]),
                vector: lanes.vector.map(|v| v[l]),
            }
        } else {
            let u = upper.map(|entry| entry[l]);
            iterative(&Matrix3::new(
                u[0], u[1], u[2], u[1], u[3], u[4], u[2], u[4], u[5],
            ))
        }
    })
}

/// [`closed_form`]'s results by lane, so that its stores vectorise too.
struct Lanes {
    values: [[f64; LANES]; 3],
    vector: [[f64; LANES]; 3],
    ok: [bool; LANES],
}

/// [`closed_form`] over every lane, compiled for AVX-512 and AVX2 and picked at run time (the
/// same IEEE operations, unfused, so the same bits as the scalar calls).
#[multiversion::multiversion(targets("x86_64+avx512f+avx512vl+avx2+fma", "x86_64+avx2+fma"))]
fn closed_form_lanes(upper: &[[f64; LANES]; 6], out: &mut Lanes) {
    // Indexing only: `array::map` and struct copies are calls, which stop the vectoriser.
    #[allow(clippy::needless_range_loop)]
    for l in 0..LANES {
        let u = [
            upper[0][l],
            upper[1][l],
            upper[2][l],
            upper[3][l],
            upper[4][l],
            upper[5][l],
        ];
        let (e, ok) = closed_form(u);
        for a in 0..3 {
            out.values[a][l] = e.values[a];
            out.vector[a][l] = e.vector[a];
        }
        out.ok[l] = ok;
    }
}

/// The decomposition of the symmetric matrix with upper triangle `u` (xx, xy, xz, yy, yz, zz),
/// and whether it is trustworthy; branch-free so that lanes vectorise.
#[inline(always)]
fn closed_form(u: [f64; 6]) -> (SmallestEigen, bool) {
    let scale = u[0]
        .abs()
        .max(u[1].abs())
        .max(u[2].abs())
        .max(u[3].abs())
        .max(u[4].abs())
        .max(u[5].abs());
    // Scaled to unit magnitude so the polynomial's terms stay well inside f64's range.
    let inv = 1.0 / scale;
    let (xx, xy, xz, yy, yz, zz) = (
        u[0] * inv,
        u[1] * inv,
        u[2] * inv,
        u[3] * inv,
        u[4] * inv,
        u[5] * inv,
    );
    // det(lambda I - m) = lambda^3 - c2 lambda^2 + c1 lambda - c0.
    let c2 = xx + yy + zz;
    let c1 = (xx * yy - xy * xy) + (xx * zz - xz * xz) + (yy * zz - yz * yz);
    let c0 = xx * (yy * zz - yz * yz) - xy * (xy * zz - yz * xz) + xz * (xy * yz - yy * xz);
    let mut smallest = 0.0f64;
    let mut step = 0.0f64;
    for _ in 0..NEWTON_STEPS {
        let p = ((smallest - c2) * smallest + c1) * smallest - c0;
        let dp = (3.0 * smallest - 2.0 * c2) * smallest + c1;
        step = p / dp;
        smallest -= step;
    }
    // The other two are the roots of mu^2 - s mu + prod.
    let s = c2 - smallest;
    let prod = c1 - smallest * s;
    let largest = 0.5 * (s + (s * s - 4.0 * prod).max(0.0).sqrt());
    let middle = if largest > 0.0 { prod / largest } else { 0.0 };
    // The null vector of (m - smallest I) is the cross product of two of its rows; take the
    // best-conditioned pair.
    let rows = [
        [xx - smallest, xy, xz],
        [xy, yy - smallest, yz],
        [xz, yz, zz - smallest],
    ];
    let cross = |a: [f64; 3], b: [f64; 3]| {
        [
            a[1] * b[2] - a[2] * b[1],
            a[2] * b[0] - a[0] * b[2],
            a[0] * b[1] - a[1] * b[0],
        ]
    };
    let norm2 = |v: [f64; 3]| v[0] * v[0] + v[1] * v[1] + v[2] * v[2];
    let mut best = cross(rows[0], rows[1]);
    for candidate in [cross(rows[0], rows[2]), cross(rows[1], rows[2])] {
        best = if norm2(candidate) >= norm2(best) {
            candidate
        } else {
            best
        };
    }
    let norm = norm2(best).sqrt();
    // Every test false on NaN, so a failed step or an empty matrix falls back. Near-parallel
    // rows, a repeated root or an unconverged root go to the iterative solver; so does a
    // diagonal matrix, which it decomposes exactly.
    // `&` and `|` rather than `&&` and `||`: a short circuit is a branch, which stops lanes.
    let ok = (scale > 0.0)
        & (scale < f64::INFINITY)
        & ((xy != 0.0) | (xz != 0.0) | (yz != 0.0))
        & (step.abs() <= 1e-13)
        & (middle - smallest >= 1e-6)
        & (norm >= 1e-6);
    let e = SmallestEigen {
        values: [smallest * scale, middle * scale, largest * scale],
        vector: [best[0] / norm, best[1] / norm, best[2] / norm],
    };
    (e, ok)
}

fn iterative(a: &Matrix3<f64>) -> SmallestEigen {
    let eig = SymmetricEigen::new(*a);
    let mut order = [0usize, 1, 2];
    order.sort_by(|&i, &j| eig.eigenvalues[i].total_cmp(&eig.eigenvalues[j]));
    let v = eig.eigenvectors.column(order[0]);
    SmallestEigen {
        values: order.map(|i| eig.eigenvalues[i]),
        vector: [v[0], v[1], v[2]],
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector3;
    use rand::{Rng, SeedableRng};
    use rand_pcg::Pcg64Mcg;

    #[test]
    fn hand_computed_diagonal_and_rotated_cases() {
        // diag(3, 1, 2): smallest 1 along y (no off-diagonal: the iterative path).
        let e = smallest_eigen(&Matrix3::from_diagonal(&Vector3::new(3.0, 1.0, 2.0)));
        assert_eq!(e.values, [1.0, 2.0, 3.0]);
        assert!((e.vector[1].abs() - 1.0).abs() < 1e-12);
        // [[2, 1, 0], [1, 2, 0], [0, 0, 5]]: eigenvalues 1, 3, 5; smallest along (1, -1, 0)/sqrt 2.
        let (e, ok) = closed_form([2.0, 1.0, 0.0, 2.0, 0.0, 5.0]);
        assert!(ok, "well conditioned");
        for (got, want) in e.values.iter().zip([1.0, 3.0, 5.0]) {
            assert!((got - want).abs() < 1e-12, "{:?}", e.values);
        }
        let h = std::f64::consts::FRAC_1_SQRT_2;
        assert!((e.vector[0] * h - e.vector[1] * h).abs() > 1.0 - 1e-12);
    }

    #[test]
    fn agrees_with_nalgebra_on_random_covariances() {
        let mut rng = Pcg64Mcg::seed_from_u64(9);
        for _ in 0..2000 {
            // A thin, plane-like spread of 9 points, as lidar neighbourhoods are.
            let pts: Vec<Vector3<f64>> = (0..9)
                .map(|_| {
                    Vector3::new(
                        rng.random_range(-1.0..1.0),
                        rng.random_range(-0.5..0.5),
                        rng.random_range(-0.05..0.05),
                    )
                })
                .collect();
            let mean = pts.iter().sum::<Vector3<f64>>() / 9.0;
            let cov = pts
                .iter()
                .map(|p| (p - mean) * (p - mean).transpose())
                .sum::<Matrix3<f64>>()
                / 9.0;
            let fast = smallest_eigen(&cov);
            let slow = iterative(&cov);
            for (a, b) in fast.values.iter().zip(&slow.values) {
                assert!((a - b).abs() <= 1e-9 * slow.values[2], "{fast:?} {slow:?}");
            }
            let dot: f64 = fast
                .vector
                .iter()
                .zip(&slow.vector)
                .map(|(a, b)| a * b)
                .sum();
            assert!(dot.abs() > 1.0 - 1e-6, "{fast:?} {slow:?}");
        }
    }

    #[test]
    fn lanes_give_the_one_at_a_time_results_bit_for_bit_fallbacks_included() {
        let mut rng = Pcg64Mcg::seed_from_u64(17);
        let mut upper = [[0.0f64; LANES]; 6];
        let mut single = Vec::new();
        for l in 0..LANES {
            // Planes, lines (two small roots), spheres (three near-equal roots), a diagonal
            // matrix and an empty one: both paths of smallest_eigen.
            let spread = match l % 5 {
                0 => [1.0, 0.5, 0.02],
                1 => [1.0, 0.01, 0.01],
                2 => [1.0, 1.0, 1.0],
                _ => [1.0, 0.3, 0.1],
            };
            let pts: Vec<Vector3<f64>> = (0..9)
                .map(|_| Vector3::from_fn(|a, _| rng.random_range(-spread[a]..=spread[a])))
                .collect();
            let mean = pts.iter().sum::<Vector3<f64>>() / 9.0;
            let mut cov = pts
                .iter()
                .map(|p| (p - mean) * (p - mean).transpose())
                .sum::<Matrix3<f64>>()
                / 9.0;
            if l == 4 {
                cov = Matrix3::from_diagonal(&Vector3::new(3.0, 1.0, 2.0));
            }
            if l == 9 {
                cov = Matrix3::zeros();
            }
            for (entry, (r, c)) in
                upper
                    .iter_mut()
                    .zip([(0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2)])
            {
                entry[l] = cov[(r, c)];
            }
            single.push(smallest_eigen(&cov));
        }
        let lanes = smallest_eigen_lanes(&upper, LANES);
        for (l, (got, want)) in lanes.iter().zip(&single).enumerate() {
            let bits = |e: &SmallestEigen| {
                e.values
                    .iter()
                    .chain(&e.vector)
                    .map(|v| v.to_bits())
                    .collect::<Vec<_>>()
            };
            assert_eq!(bits(got), bits(want), "lane {l}: {got:?} {want:?}");
        }
        // Lanes past n are left at their default.
        assert_eq!(smallest_eigen_lanes(&upper, 3)[3], SmallestEigen::default());
    }
}
