//! Whether a registration is trusted: thresholds on RANSAC inliers and ICP fitness.

use serde::{Deserialize, Serialize};

/// The limits a registration must meet; the defaults are placeholders until measured.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ConvergenceRule {
    pub min_inliers: usize,
    pub min_inlier_ratio: f64,
    /// Checked only when ICP ran.
    pub min_fitness: f64,
}

impl Default for ConvergenceRule {
    fn default() -> Self {
        Self {
            min_inliers: 10,
            min_inlier_ratio: 0.05,
            min_fitness: 0.3,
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
    fn passes_at_the_limits() {
        let v = judge(&ConvergenceRule::default(), 10, 0.05, Some(0.3));
        assert!(v.converged, "{}", v.reason);
    }

    #[test]
    fn names_each_failed_threshold() {
        let v = judge(&ConvergenceRule::default(), 9, 0.5, Some(0.1));
        assert!(!v.converged);
        assert_eq!(
            v.reason,
            "below limit: inliers 9 (limit 10), fitness 0.1000 (limit 0.3)"
        );
        let v = judge(&ConvergenceRule::default(), 50, 0.01, None);
        assert_eq!(v.reason, "below limit: inlier_ratio 0.0100 (limit 0.05)");
        assert!(!judge(&ConvergenceRule::default(), 50, f64::NAN, None).converged);
    }
}
