use std::num::NonZero;

use kiddo::{ImmutableKdTree, SquaredEuclidean};

/// For each point, the indices of its `k` nearest points (itself first), nearest first.
/// When there are fewer than `k` points the list is padded by repeating the farthest one.
pub fn knn_indices(points: &[[f32; 3]], k: usize) -> Vec<Vec<usize>> {
    if points.is_empty() || k == 0 {
        return vec![Vec::new(); points.len()];
    }
    let tree: ImmutableKdTree<f32, 3> =
        ImmutableKdTree::new_from_slice(points).expect("kd-tree over a non-empty slice");
    let kk = NonZero::new(k.min(points.len())).unwrap();
    points
        .iter()
        .enumerate()
        .map(|(i, p)| {
            let mut idx: Vec<usize> = tree
                .query(p)
                .nearest_n::<SquaredEuclidean<f32>>(kk)
                .execute()
                .iter()
                .map(|r| r.item as usize)
                .collect();
            // Put the point itself first even when a duplicate ties with it.
            if let Some(pos) = idx.iter().position(|&j| j == i) {
                idx.swap(0, pos);
            } else {
                idx.insert(0, i);
                idx.pop();
            }
            while idx.len() < k {
                idx.push(*idx.last().unwrap());
            }
            idx
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn line_neighbours() {
        let pts: Vec<[f32; 3]> = (0..10).map(|i| [i as f32, 0.0, 0.0]).collect();
        let nn = knn_indices(&pts, 3);
        assert_eq!(nn[0], vec![0, 1, 2]);
        assert_eq!(nn[5][0], 5);
        let mut rest = nn[5][1..].to_vec();
        rest.sort();
        assert_eq!(rest, vec![4, 6]);
        assert_eq!(knn_indices(&pts[..2], 4)[0], vec![0, 1, 1, 1]);
    }
}
