use kiddo::{MutableKdTree, SquaredEuclidean};

use crate::detect::Keypoint;

/// Greedy NMS: visits keypoints by ascending sigma and keeps one unless a kept keypoint lies
/// within `radius`. Returns the kept ones, still sorted by sigma. A radius of 0 keeps all.
pub fn greedy_nms(sorted: &[Keypoint], radius: f32) -> Vec<Keypoint> {
    if radius <= 0.0 {
        return sorted.to_vec();
    }
    let r2 = radius * radius;
    let mut kept_tree: MutableKdTree<f32, 3> = MutableKdTree::default();
    let mut kept = Vec::new();
    for kp in sorted {
        let blocked = kept_tree.size() > 0
            && kept_tree
                .query(&kp.position)
                .nearest_one::<SquaredEuclidean<f32>>()
                .execute()
                .distance
                < r2;
        if !blocked {
            kept_tree.add(&kp.position, kept.len() as u32).ok();
            kept.push(*kp);
        }
    }
    kept
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::dist2;
    use rand::{Rng, SeedableRng};
    use rand_pcg::Pcg64Mcg;

    #[test]
    fn no_two_kept_closer_than_radius_and_smallest_sigma_wins() {
        let mut rng = Pcg64Mcg::seed_from_u64(5);
        let mut kps: Vec<Keypoint> = (0..400)
            .map(|_| Keypoint {
                position: [rng.random_range(0.0..10.0), rng.random_range(0.0..10.0), 0.0],
                sigma: rng.random_range(0.0..1.0),
            })
            .collect();
        kps.sort_by(|a, b| a.sigma.total_cmp(&b.sigma));
        let kept = greedy_nms(&kps, 1.0);
        assert_eq!(kept[0], kps[0]);
        for (i, a) in kept.iter().enumerate() {
            for b in &kept[i + 1..] {
                assert!(dist2(&a.position, &b.position) >= 1.0);
            }
        }
        // every suppressed keypoint has a kept, more stable one within the radius
        for k in &kps {
            assert!(kept.iter().any(|c| c.sigma <= k.sigma && dist2(&c.position, &k.position) < 1.0 || c == k));
        }
        assert_eq!(greedy_nms(&kps, 0.0).len(), kps.len());
    }
}
