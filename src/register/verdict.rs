//! Whether a registration is trusted: thresholds on RANSAC inliers and ICP fitness.

use serde::{Deserialize, Serialize};

/// The limits a registration must meet, measured on held-out simulated pairs
/// (docs/registration.md).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ConvergenceRule {
    pub min_inliers: usize,
    pub min_inlier_ratio: f64,
    /// Checked only when ICP ran. 0.8: on 250 simulated pairs 9-10 m apart every pose that ICP
    /// settled into a wrong place (7 m and more off) had at most 0.792, every right one but one
    /// at least 0.796; on the other 250 it left no wrong pose and cost 1 right one of 395.
    pub min_fitness: f64,
    /// The weakest direction's share of the target's surface normals ([`constraint`]), checked
    /// only when ICP ran: a plane or a corridor leaves a translation free, so any pose along it
    /// fits as well as the true one.
    #[serde(default = "default_min_constraint")]
    pub min_constraint: f64,
}

fn default_min_constraint() -> f64 {
    ConvergenceRule::default().min_constraint
}

/// The smallest eigenvalue of the mean of n nᵀ over the (non-zero) normals: 1/3 when they point
/// every way equally, 0 when some direction has none (one plane: two; a corridor: its axis).
pub fn constraint(normals: &[[f32; 3]]) -> f64 {
    let mut m = nalgebra::Matrix3::<f64>::zeros();
    let mut n_used = 0usize;
    for n in normals {
        let v = nalgebra::Vector3::new(n[0] as f64, n[1] as f64, n[2] as f64);
        let len = v.norm();
        if len > 1e-6 {
            let u = v / len;
            m += u * u.transpose();
            n_used += 1;
        }
    }
    if n_used == 0 {
        return 0.0;
    }
    let eig = nalgebra::SymmetricEigen::new(m / n_used as f64);
    eig.eigenvalues.min().max(0.0)
}

impl Default for ConvergenceRule {
    fn default() -> Self {
        Self {
            min_inliers: 10,
            min_inlier_ratio: 0.05,
            min_fitness: 0.8,
            min_constraint: 0.01,
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Verdict {
    pub converged: bool,
    /// Every failed threshold with its value and limit, or the values that passed.
    pub reason: String,
}

/// Judges a registration against `rule`; `fitness` is `None` when no ICP ran.
pub fn judge(
    rule: &ConvergenceRule,
    inliers: usize,
    inlier_ratio: f64,
    fitness: Option<f64>,
) -> Verdict {
    judge_with(rule, inliers, inlier_ratio, fitness, None)
}

/// [`judge`], with the target's [`constraint`] where ICP ran.
pub fn judge_with(
    rule: &ConvergenceRule,
    inliers: usize,
    inlier_ratio: f64,
    fitness: Option<f64>,
    constraint: Option<f64>,
) -> Verdict {
    let mut failed = Vec::new();
    let mut passed = Vec::new();
    let mut check = |ok: bool, text: String| {
        if ok {
            passed.push(text)
        } else {
            failed.push(text)
        }
    };
    check(
        inliers >= rule.min_inliers,
        format!("inliers {inliers} (limit {})", rule.min_inliers),
    );
    // NaN fails every comparison, so a NaN ratio or fitness is a failure
    check(
        inlier_ratio >= rule.min_inlier_ratio,
        format!(
            "inlier_ratio {inlier_ratio:.4} (limit {})",
            rule.min_inlier_ratio
        ),
    );
    if let Some(f) = fitness {
        check(
            f >= rule.min_fitness,
            format!("fitness {f:.4} (limit {})", rule.min_fitness),
        );
    }
    if let Some(c) = constraint {
        check(
            c >= rule.min_constraint,
            format!("constraint {c:.4} (limit {})", rule.min_constraint),
        );
    }
    if failed.is_empty() {
        Verdict {
            converged: true,
            reason: format!("converged: {}", passed.join(", ")),
        }
    } else {
        Verdict {
            converged: false,
            reason: format!("below limit: {}", failed.join(", ")),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn constraint_is_a_third_for_a_box_and_zero_for_a_plane_and_a_corridor() {
        let axes = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0f32]];
        assert!((constraint(&axes) - 1.0 / 3.0).abs() < 1e-9);
        assert!(constraint(&[[0.0, 0.0, 1.0]; 50]) < 1e-12);
        // Floor and two walls along x: nothing constrains x.
        let corridor = [[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [0.0, -1.0, 0.0f32]];
        assert!(constraint(&corridor) < 1e-12);
        assert_eq!(constraint(&[[0.0; 3]; 4]), 0.0, "no normals, no constraint");
    }

    #[test]
    fn passes_at_the_limits() {
        let v = judge(&ConvergenceRule::default(), 10, 0.05, Some(0.8));
        assert!(v.converged, "{}", v.reason);
    }

    #[test]
    fn names_each_failed_threshold() {
        let v = judge(&ConvergenceRule::default(), 9, 0.5, Some(0.1));
        assert!(!v.converged);
        assert_eq!(
            v.reason,
            "below limit: inliers 9 (limit 10), fitness 0.1000 (limit 0.8)"
        );
        let v = judge(&ConvergenceRule::default(), 50, 0.01, None);
        assert_eq!(v.reason, "below limit: inlier_ratio 0.0100 (limit 0.05)");
        assert!(!judge(&ConvergenceRule::default(), 50, f64::NAN, None).converged);
    }
}
