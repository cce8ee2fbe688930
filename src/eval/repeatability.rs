use kiddo::{ImmutableKdTree, SquaredEuclidean};

use crate::geometry::Rigid;

/// Relative repeatability (paper Eq. 9): the fraction of `first`'s keypoints that, mapped into
/// the second frame by `first_to_second`, have a keypoint of `second` within `epsilon`.
pub fn relative_repeatability(
    first: &[[f32; 3]],
    second: &[[f32; 3]],
    first_to_second: &Rigid,
    epsilon: f32,
) -> f64 {
    if first.is_empty() || second.is_empty() {
        return 0.0;
    }
    let tree: ImmutableKdTree<f32, 3> =
        ImmutableKdTree::new_from_slice(second).expect("non-empty keypoints");
    let eps2 = epsilon * epsilon;
    let hits = first
        .iter()
        .filter(|q| {
            let p = first_to_second.apply(q);
            tree.query(&p)
                .nearest_one::<SquaredEuclidean<f32>>()
                .execute()
                .distance
                < eps2
        })
        .count();
    hits as f64 / first.len() as f64
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn one_for_identical_and_zero_past_epsilon() {
        let kps: Vec<[f32; 3]> = (0..50)
            .map(|i| [i as f32, (i * 7 % 13) as f32, 0.5])
            .collect();
        let t = Rigid::from_yaw(0.7, [3.0, -1.0, 0.2]);
        let moved = t.apply_all(&kps);
        assert_eq!(relative_repeatability(&kps, &moved, &t, 0.5), 1.0);
        let pushed: Vec<[f32; 3]> = moved.iter().map(|p| [p[0], p[1], p[2] + 0.6]).collect();
        assert_eq!(relative_repeatability(&kps, &pushed, &t, 0.5), 0.0);
        let half: Vec<[f32; 3]> = moved
            .iter()
            .enumerate()
            .map(|(i, p)| {
                if i % 2 == 0 {
                    *p
                } else {
                    [p[0], p[1], p[2] + 0.6]
                }
            })
            .collect();
        assert_eq!(relative_repeatability(&kps, &half, &t, 0.5), 0.5);
    }
}
