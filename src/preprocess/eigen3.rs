//! Eigen-decomposition of a symmetric 3x3 covariance in closed form (trigonometric roots, then
//! the null vector by cross products). nalgebra's `SymmetricEigen` iterates and costs several
//! times more, which is a third of USIP's preprocessing; it remains the fallback where the
//! closed form is ill-conditioned (a repeated smallest eigenvalue).

use nalgebra::{Matrix3, SymmetricEigen, Vector3};

/// Eigenvalues in ascending order and a unit eigenvector of the smallest.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SmallestEigen {
    pub values: [f64; 3],
    pub vector: [f64; 3],
}

/// The eigenvalues of symmetric `a` and a unit eigenvector of its smallest one.
pub fn smallest_eigen(a: &Matrix3<f64>) -> SmallestEigen {
    closed_form(a).unwrap_or_else(|| iterative(a))
}

fn closed_form(a: &Matrix3<f64>) -> Option<SmallestEigen> {
    let scale = a.amax();
    if scale == 0.0 || !scale.is_finite() {
        return None;
    }
    // Scaled to unit magnitude so the polynomial's terms stay well inside f64's range.
    let m = a / scale;
    let p1 = m[(0, 1)].powi(2) + m[(0, 2)].powi(2) + m[(1, 2)].powi(2);
    if p1 == 0.0 {
        return None;
    }
    let q = m.trace() / 3.0;
    let p2 = (m[(0, 0)] - q).powi(2) + (m[(1, 1)] - q).powi(2) + (m[(2, 2)] - q).powi(2) + 2.0 * p1;
    let p = (p2 / 6.0).sqrt();
    let b = (m - Matrix3::identity() * q) / p;
    let r = (b.determinant() / 2.0).clamp(-1.0, 1.0);
    let phi = r.acos() / 3.0;
    let largest = q + 2.0 * p * phi.cos();
    let smallest = q + 2.0 * p * (phi + 2.0 * std::f64::consts::FRAC_PI_3).cos();
    let middle = 3.0 * q - largest - smallest;
    // The null vector of (m - smallest I) is the cross product of two of its rows; take the
    // best-conditioned pair. Near-parallel rows mean a repeated root: use the iterative solver.
    let s = m - Matrix3::identity() * smallest;
    let rows = [
        s.row(0).transpose(),
        s.row(1).transpose(),
        s.row(2).transpose(),
    ];
    let crosses = [
        rows[0].cross(&rows[1]),
        rows[0].cross(&rows[2]),
        rows[1].cross(&rows[2]),
    ];
    let best: &Vector3<f64> = crosses
        .iter()
        .max_by(|x, y| x.norm_squared().total_cmp(&y.norm_squared()))
        .expect("three candidates");
    let norm = best.norm();
    let gap = (middle - smallest).abs();
    if norm < 1e-6 || gap < 1e-6 {
        return None;
    }
    let v = best / norm;
    Some(SmallestEigen {
        values: [smallest * scale, middle * scale, largest * scale],
        vector: [v.x, v.y, v.z],
    })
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
    use rand::{Rng, SeedableRng};
    use rand_pcg::Pcg64Mcg;

    #[test]
    fn hand_computed_diagonal_and_rotated_cases() {
        // diag(3, 1, 2): smallest 1 along y (no off-diagonal: the iterative path).
        let e = smallest_eigen(&Matrix3::from_diagonal(&Vector3::new(3.0, 1.0, 2.0)));
        assert_eq!(e.values, [1.0, 2.0, 3.0]);
        assert!((e.vector[1].abs() - 1.0).abs() < 1e-12);
        // [[2, 1, 0], [1, 2, 0], [0, 0, 5]]: eigenvalues 1, 3, 5; smallest along (1, -1, 0)/sqrt 2.
        let a = Matrix3::new(2.0, 1.0, 0.0, 1.0, 2.0, 0.0, 0.0, 0.0, 5.0);
        let e = closed_form(&a).expect("well conditioned");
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
}
