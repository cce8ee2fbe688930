use super::all_knn::all_knn;

/// For each point, the indices of its `k` nearest points (itself first), nearest first, as
/// `points.len()` rows of `k`. When there are fewer than `k` points the rows are padded by
/// repeating the farthest one.
pub fn knn_indices(points: &[[f32; 3]], k: usize) -> Vec<u32> {
    if points.is_empty() || k == 0 {
        return Vec::new();
    }
    let kk = k.min(points.len());
    let nearest = all_knn(points, kk);
    let mut out = Vec::with_capacity(points.len() * k);
    for (i, row) in nearest.chunks_exact(kk).enumerate() {
        let at = out.len();
        out.extend_from_slice(row);
        let idx = &mut out[at..];
        // Put the point itself first even when a duplicate ties with it.
        if let Some(pos) = idx.iter().position(|&j| j as usize == i) {
            idx[..=pos].rotate_right(1);
        } else {
            idx.rotate_right(1);
            idx[0] = i as u32;
        }
        let last = *out.last().unwrap();
        out.resize(at + k, last);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn line_neighbours() {
        let pts: Vec<[f32; 3]> = (0..10).map(|i| [i as f32, 0.0, 0.0]).collect();
        let nn = knn_indices(&pts, 3);
        assert_eq!(nn[..3], [0, 1, 2]);
        assert_eq!(nn[15], 5);
        let mut rest = nn[16..18].to_vec();
        rest.sort();
        assert_eq!(rest, vec![4, 6]);
        assert_eq!(knn_indices(&pts[..2], 4)[..4], [0, 1, 1, 1]);
    }
}
