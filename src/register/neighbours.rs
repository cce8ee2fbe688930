//! Radius / k-nearest search over a cloud with Open3D's hybrid semantics, distances in f64.

use std::num::NonZero;

use kiddo::{ImmutableKdTree, SquaredEuclidean};

/// A kd-tree over a cloud; ImmutableKdTree because the mutable one panics when a bucket
/// fills with points sharing one coordinate (a plane at z = 0).
pub struct CloudTree<'a> {
    points: &'a [[f32; 3]],
    tree: Option<ImmutableKdTree<f32, 3>>,
}

/// Squared distance in f64 so ties and the radius cut match Open3D's double arithmetic.
pub fn dist2(a: &[f32; 3], b: &[f32; 3]) -> f64 {
    let dx = a[0] as f64 - b[0] as f64;
    let dy = a[1] as f64 - b[1] as f64;
    let dz = a[2] as f64 - b[2] as f64;
    dx * dx + dy * dy + dz * dz
}

/// Nearest first, ties by index: the order Open3D's searches give.
pub fn nearer(a: &(usize, f64), b: &(usize, f64)) -> std::cmp::Ordering {
    a.1.total_cmp(&b.1).then(a.0.cmp(&b.0))
}

/// Removes the nearest of `found` (the first of [`nearer`]) and returns it.
pub fn take_nearest(found: &mut Vec<(usize, f64)>) -> Option<(usize, f64)> {
    let (i, _) = found.iter().enumerate().min_by(|a, b| nearer(a.1, b.1))?;
    Some(found.swap_remove(i))
}

/// Removes the farthest of `found` (the last of [`nearer`]).
pub fn drop_farthest(found: &mut Vec<(usize, f64)>) {
    if let Some((i, _)) = found.iter().enumerate().max_by(|a, b| nearer(a.1, b.1)) {
        found.swap_remove(i);
    }
}

impl<'a> CloudTree<'a> {
    pub fn new(points: &'a [[f32; 3]]) -> Self {
        let tree = if points.is_empty() {
            None
        } else {
            ImmutableKdTree::new_from_slice(points).ok()
        };
        Self { points, tree }
    }

    pub fn points(&self) -> &'a [[f32; 3]] {
        self.points
    }

    /// Open3D's `SearchHybrid`: the `max_nn` nearest points with squared distance strictly
    /// below `radius²`, nearest first (ties by index), as (index, squared distance).
    pub fn hybrid(&self, at: &[f32; 3], radius: f64, max_nn: usize) -> Vec<(usize, f64)> {
        let Some(tree) = &self.tree else {
            return Vec::new();
        };
        // kiddo works in f32: widen its radius a little, then cut exactly in f64
        let loose = (radius * (1.0 + 1e-5) + 1e-6) as f32;
        let r2 = radius * radius;
        // A bounded search where max_nn cuts the neighbourhood: the whole ball around a
        // dense near-field point holds several times max_nn, and sorting it all dominated FPFH.
        // The few spare slots absorb f32 ties at the cut, which the f64 sort below then orders.
        let bounded = max_nn.checked_add(8).and_then(NonZero::new);
        let items: Vec<usize> = match bounded {
            Some(n) if n.get() < self.points.len() => tree
                .query(at)
                .nearest_n::<SquaredEuclidean<f32>>(n)
                .within(loose * loose)
                .execute()
                .iter()
                .map(|r| r.item as usize)
                .collect(),
            _ => tree
                .query(at)
                .within::<SquaredEuclidean<f32>>(loose * loose)
                .execute()
                .iter()
                .map(|r| r.item as usize)
                .collect(),
        };
        let mut found: Vec<(usize, f64)> = items
            .into_iter()
            .map(|i| (i, dist2(at, &self.points[i])))
            .filter(|&(_, d)| d < r2)
            .collect();
        found.sort_unstable_by(nearer);
        found.truncate(max_nn);
        found
    }

    /// The same points as [`Self::hybrid`] in no particular order (but the same order for the
    /// same query): the ball's points unsorted, cut to the `max_nn` nearest by selection, for
    /// histograms that only count their neighbours (3x cheaper than the ordered search).
    pub fn ball(&self, at: &[f32; 3], radius: f64, max_nn: usize) -> Vec<(usize, f64)> {
        let Some(tree) = &self.tree else {
            return Vec::new();
        };
        if max_nn == 0 {
            return Vec::new();
        }
        let loose = (radius * (1.0 + 1e-5) + 1e-6) as f32;
        let r2 = radius * radius;
        let mut found: Vec<(usize, f64)> = tree
            .query(at)
            .within::<SquaredEuclidean<f32>>(loose * loose)
            .unsorted()
            .execute()
            .iter()
            .map(|r| {
                let i = r.item as usize;
                (i, dist2(at, &self.points[i]))
            })
            .filter(|&(_, d)| d < r2)
            .collect();
        if found.len() > max_nn {
            found.select_nth_unstable_by(max_nn - 1, nearer);
            found.truncate(max_nn);
        }
        found
    }

    /// The `k` nearest points (fewer when the cloud is smaller), nearest first.
    pub fn knn(&self, at: &[f32; 3], k: usize) -> Vec<(usize, f64)> {
        match (&self.tree, NonZero::new(k.min(self.points.len()))) {
            (Some(tree), Some(k)) => {
                let mut found: Vec<(usize, f64)> = tree
                    .query(at)
                    .nearest_n::<SquaredEuclidean<f32>>(k)
                    .execute()
                    .iter()
                    .map(|r| {
                        let i = r.item as usize;
                        (i, dist2(at, &self.points[i]))
                    })
                    .collect();
                found.sort_unstable_by(|a, b| a.1.total_cmp(&b.1).then(a.0.cmp(&b.0)));
                found
            }
            _ => Vec::new(),
        }
    }

    /// The nearest point with squared distance strictly below `max_distance²`.
    pub fn nearest_within(&self, at: &[f32; 3], max_distance: f64) -> Option<(usize, f64)> {
        let tree = self.tree.as_ref()?;
        let r = tree
            .query(at)
            .nearest_one::<SquaredEuclidean<f32>>()
            .execute();
        let i = r.item as usize;
        let d = dist2(at, &self.points[i]);
        (d < max_distance * max_distance).then_some((i, d))
    }
}
