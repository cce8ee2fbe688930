use kiddo::{ImmutableKdTree, SquaredEuclidean};

use crate::geometry::Rigid;

/// Relative repeatability (paper Eq. 9) in one direction: the fraction of `source` keypoints
/// whose nearest `target` keypoint, after mapping the source into the target frame with
/// `source_to_target`, is closer than `epsilon` (strictly, as the reference's `< 0.5`).
/// No source keypoints, or none in the target, gives 0.
pub fn relative_repeatability(
    source: &[[f32; 3]],
    target: &[[f32; 3]],
    source_to_target: &Rigid,
    epsilon: f32,
) -> f64 {
    if source.is_empty() || target.is_empty() {
        return 0.0;
    }
    let Ok(tree) = ImmutableKdTree::<f32, 3>::new_from_slice(target) else {
        return 0.0;
    };
    let e2 = epsilon * epsilon;
    let hits = source
        .iter()
        .filter(|p| {
            let q = source_to_target.apply(p);
            tree.query(&q)
                .nearest_one::<SquaredEuclidean<f32>>()
                .execute()
                .distance
                < e2
        })
        .count();
    hits as f64 / source.len() as f64
}

/// Repeatability of a pair both ways: `reference` is the reference evaluation's direction
/// (the second cloud's keypoints mapped into the first cloud's frame, matched against the
/// first's; the ratio of the USIP `eval_rep.m`), `symmetric` the mean of both directions.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PairRepeatability {
    pub reference: f64,
    pub symmetric: f64,
}

/// Both directions for keypoints of two clouds, `first_to_second` mapping first into second.
pub fn pair_repeatability(
    first: &[[f32; 3]],
    second: &[[f32; 3]],
    first_to_second: &Rigid,
    epsilon: f32,
) -> PairRepeatability {
    let backward = relative_repeatability(second, first, &first_to_second.inverse(), epsilon);
    let forward = relative_repeatability(first, second, first_to_second, epsilon);
    PairRepeatability {
        reference: backward,
        symmetric: 0.5 * (forward + backward),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_pcg::Pcg64Mcg;

    fn cloud(n: usize, seed: u64) -> Vec<[f32; 3]> {
        let mut rng = Pcg64Mcg::seed_from_u64(seed);
        (0..n)
            .map(|_| {
                [
                    rng.random_range(-40.0..40.0),
                    rng.random_range(-40.0..40.0),
                    rng.random_range(-2.0..3.0),
                ]
            })
            .collect()
    }

    #[test]
    fn identical_keypoints_under_a_known_transform_repeat_fully() {
        let first = cloud(200, 1);
        let t = Rigid::from_yaw(1.1, [3.0, -2.0, 0.2]);
        let second = t.apply_all(&first);
        let r = pair_repeatability(&first, &second, &t, 0.5);
        assert_eq!(r.reference, 1.0);
        assert_eq!(r.symmetric, 1.0);
        // ignoring the transform breaks it
        assert!(pair_repeatability(&first, &second, &Rigid::identity(), 0.5).reference < 0.1);
    }

    #[test]
    fn moving_every_keypoint_past_epsilon_gives_zero() {
        let first = cloud(100, 2);
        let t = Rigid::from_yaw(0.4, [1.0, 1.0, 0.0]);
        // each keypoint moved 0.6 m along x after the transform; the points are far apart, so
        // no other keypoint is within 0.5 m either
        let spread: Vec<[f32; 3]> = (0..100).map(|i| [i as f32 * 5.0, 0.0, 0.0]).collect();
        let moved: Vec<[f32; 3]> = t
            .apply_all(&spread)
            .iter()
            .map(|p| [p[0] + 0.6, p[1], p[2]])
            .collect();
        assert_eq!(pair_repeatability(&spread, &moved, &t, 0.5).reference, 0.0);
        assert_eq!(pair_repeatability(&spread, &moved, &t, 0.5).symmetric, 0.0);
        // when only every fourth keypoint stays in place, a quarter repeat
        let mixed: Vec<[f32; 3]> = t
            .apply_all(&spread)
            .iter()
            .enumerate()
            .map(|(i, p)| {
                if i % 4 == 0 {
                    *p
                } else {
                    [p[0] + 0.6, p[1], p[2]]
                }
            })
            .collect();
        assert!((pair_repeatability(&spread, &mixed, &t, 0.5).reference - 0.25).abs() < 1e-12);
        assert_eq!(relative_repeatability(&[], &first, &t, 0.5), 0.0);
    }

    #[test]
    fn directions_differ_when_counts_differ() {
        // two first keypoints, one second keypoint matching one of them
        let first = [[0.0, 0.0, 0.0], [10.0, 0.0, 0.0]];
        let second = [[0.1, 0.0, 0.0]];
        let r = pair_repeatability(&first, &second, &Rigid::identity(), 0.5);
        assert_eq!(r.reference, 1.0);
        assert_eq!(r.symmetric, 0.75);
    }
}
