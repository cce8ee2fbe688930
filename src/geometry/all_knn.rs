//! Exact k nearest neighbours of every point of a cloud among the cloud's own points.
//!
//! Hand-written rather than kiddo: kiddo answers one query at a time (about 2 us for k = 9 on a
//! 16,384-point scan here), while all of a leaf's points querying together share one traversal
//! and scan each candidate leaf as a block.

use rayon::prelude::*;

use super::kdtree::{LEAF, Node, Tree, distances, point_gap2};

/// Below this many points the leaves are answered on one thread: rayon's split costs more.
const PARALLEL_MIN: usize = 2048;

impl Tree {
    /// Runs `answer` on every leaf (in parallel for a large tree), each filling `width` values
    /// a point of its own, and returns them all in input order.
    fn per_leaf<T, A>(&self, width: usize, answer: A) -> Vec<T>
    where
        T: Copy + Default + Send,
        A: Fn(u32, &mut Scratch, &mut [T]) + Sync,
    {
        let n = self.ids.len();
        let mut in_tree_order = vec![T::default(); n * width];
        // Leaves are in tree order, so each one's rows are the next slice of the output.
        let mut rows: Vec<(u32, &mut [T])> = Vec::with_capacity(self.leaves.len());
        let mut rest = in_tree_order.as_mut_slice();
        for &leaf in &self.leaves {
            let node = self.nodes[leaf as usize];
            let (mine, tail) = rest.split_at_mut((node.end - node.start) as usize * width);
            rows.push((leaf, mine));
            rest = tail;
        }
        if n >= PARALLEL_MIN {
            rows.par_iter_mut()
                .for_each_init(Scratch::default, |scratch, (leaf, out)| {
                    answer(*leaf, scratch, out)
                });
        } else {
            let mut scratch = Scratch::default();
            for (leaf, out) in rows.iter_mut() {
                answer(*leaf, &mut scratch, out);
            }
        }
        let mut out = vec![T::default(); n * width];
        for (pos, row) in in_tree_order.chunks_exact(width).enumerate() {
            let id = self.ids[pos] as usize;
            out[id * width..(id + 1) * width].copy_from_slice(row);
        }
        out
    }

    /// The k nearest of every point of `leaf`, written as `k` input indices a point (nearest
    /// first) into `out`, in tree order.
    fn answer_leaf(&self, leaf: u32, k: usize, scratch: &mut Scratch, out: &mut [u32]) {
        let nq = self.search_leaf(leaf, k, scratch);
        for (q, row) in out.chunks_exact_mut(k).take(nq).enumerate() {
            for (slot, &pos) in row.iter_mut().zip(&scratch.pos[q * k..(q + 1) * k]) {
                *slot = self.ids[pos as usize];
            }
        }
    }

    /// `f` of the coordinates of the k nearest of all of `leaf`'s points (rows of k, nearest
    /// first), writing their results into `out` in tree order.
    fn map_leaf<T>(
        &self,
        leaf: u32,
        k: usize,
        scratch: &mut Scratch,
        f: &impl Fn(&[[f32; 3]], &mut [T]),
        out: &mut [T],
    ) {
        let nq = self.search_leaf(leaf, k, scratch);
        let mut near = std::mem::take(&mut scratch.near);
        near.clear();
        near.extend(scratch.pos[..nq * k].iter().map(|&pos| {
            let pos = pos as usize;
            [self.xs[pos], self.ys[pos], self.zs[pos]]
        }));
        f(&near, &mut out[..nq]);
        scratch.near = near;
    }

    /// Searches the k nearest of every point of `leaf`, leaving them (tree positions, nearest
    /// first) in `scratch.pos`; returns the leaf's point count.
    fn search_leaf(&self, leaf: u32, k: usize, scratch: &mut Scratch) -> usize {
        let node = self.nodes[leaf as usize];
        let (s, e) = (node.start as usize, node.end as usize);
        let nq = e - s;
        scratch.reset(nq, k);
        // The leaf's own points first: they are near, so the bounds tighten before the search.
        self.seed(s, e, scratch);
        scratch.stack.clear();
        scratch.stack.push((0, 0.0));
        while let Some((n, lower)) = scratch.stack.pop() {
            if lower >= scratch.bound {
                continue;
            }
            let cand = self.nodes[n as usize];
            if n == leaf {
                continue;
            }
            if cand.is_leaf() {
                offer_leaf([&self.xs, &self.ys, &self.zs], s..e, &cand, scratch);
                continue;
            }
            self.push_children(&mut scratch.stack, &node, &cand);
        }
        nq
    }

    /// Fills each query point's list from its own leaf `s..e` by ranking the leaf's distances,
    /// branch-free, instead of inserting them one by one into an empty list.
    fn seed(&self, s: usize, e: usize, scratch: &mut Scratch) {
        let k = scratch.k;
        let mut d = [f32::INFINITY; LEAF];
        for q in 0..e - s {
            let qp = [self.xs[s + q], self.ys[s + q], self.zs[s + q]];
            distances(&qp, &self.xs[s..e], &self.ys[s..e], &self.zs[s..e], &mut d);
            let rank = ranks(&d);
            // Placed by rank, all of them, then the first k kept: no branch a point.
            let (mut sorted, mut at) = ([f32::INFINITY; LEAF], [u32::MAX; LEAF]);
            for (j, &r) in rank[..e - s].iter().enumerate() {
                sorted[r as usize % LEAF] = d[j];
                at[r as usize % LEAF] = (s + j) as u32;
            }
            let kept = k.min(e - s);
            scratch.dist[q * k..q * k + kept].copy_from_slice(&sorted[..kept]);
            scratch.pos[q * k..q * k + kept].copy_from_slice(&at[..kept]);
        }
        scratch.update_bound(e - s);
    }
}

/// Offers the points of leaf `cand` to every query point in tree positions `queries`: the
/// AVX-512 form where the CPU has it and a query's list fits one vector (the same values,
/// inserted in the same order).
fn offer_leaf(
    coords: [&[f32]; 3],
    queries: std::ops::Range<usize>,
    cand: &Node,
    scratch: &mut Scratch,
) {
    #[cfg(target_arch = "x86_64")]
    if scratch.k <= LEAF && crate::kernels::avx512f() {
        // SAFETY: AVX-512F is present; the ranges are leaves of the tree over `coords`.
        unsafe { offer_leaf_avx512(coords, queries, cand, scratch) };
        return;
    }
    offer_leaf_portable(coords, queries, cand, scratch);
}

/// [`offer_leaf`] in portable code. The gaps from all the queries to the candidate's box are
/// computed first, in one vectorised pass.
#[multiversion::multiversion(targets("x86_64+avx2+fma"))]
fn offer_leaf_portable(
    coords: [&[f32]; 3],
    queries: std::ops::Range<usize>,
    cand: &Node,
    scratch: &mut Scratch,
) {
    let [xs, ys, zs] = coords;
    let (s, e) = (queries.start, queries.end);
    let (cs, ce) = (cand.start as usize, cand.end as usize);
    let k = scratch.k;
    let mut gap = [0.0f32; LEAF];
    for (((g, &x), &y), &z) in gap.iter_mut().zip(&xs[s..e]).zip(&ys[s..e]).zip(&zs[s..e]) {
        *g = point_gap2(cand, &[x, y, z]);
    }
    let mut d = [0.0f32; LEAF];
    for q in 0..e - s {
        if gap[q] >= scratch.dist[q * k + k - 1] {
            continue;
        }
        let qp = [xs[s + q], ys[s + q], zs[s + q]];
        distances(&qp, &xs[cs..ce], &ys[cs..ce], &zs[cs..ce], &mut d);
        for (j, &dj) in d[..ce - cs].iter().enumerate() {
            if dj < scratch.dist[q * k + k - 1] {
                scratch.insert(q, dj, (cs + j) as u32);
            }
        }
    }
    scratch.update_bound(e - s);
}

/// [`offer_leaf`] with a query's distances to all of a leaf in one vector and only the lanes
/// under its k-th distance visited: the scalar compare-and-branch per candidate was 40% of the
/// whole search.
///
/// # Safety
/// The CPU must have AVX-512F; `queries` and `cand`'s range must be leaves (at most [`LEAF`]
/// points) inside `coords`, and `scratch.k` at most [`LEAF`].
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn offer_leaf_avx512(
    coords: [&[f32]; 3],
    queries: std::ops::Range<usize>,
    cand: &Node,
    scratch: &mut Scratch,
) {
    use std::arch::x86_64::*;
    let [xs, ys, zs] = coords;
    let (s, e) = (queries.start, queries.end);
    let (cs, ce) = (cand.start as usize, cand.end as usize);
    assert!(e - s <= LEAF && ce - cs <= LEAF && e <= xs.len() && ce <= xs.len());
    assert!(xs.len() == ys.len() && xs.len() == zs.len());
    let k = scratch.k;
    assert!(k <= LEAF, "a list of {k} does not fit one vector");
    let lanes = |n: usize| ((1u32 << n) - 1) as __mmask16;
    let (query_lanes, cand_lanes) = (lanes(e - s), lanes(ce - cs));
    // SAFETY: masked loads read only the lanes inside the two ranges, asserted in bounds.
    let load =
        |v: &[f32], at: usize, mask| unsafe { _mm512_maskz_loadu_ps(mask, v.as_ptr().add(at)) };
    // Gaps from every query to the candidate's box, as the portable form computes them.
    let mut gap = [0.0f32; LEAF];
    let zero = _mm512_setzero_ps();
    let mut g2 = zero;
    for (axis, v) in coords.iter().enumerate() {
        let q = load(v, s, query_lanes);
        let lo = _mm512_set1_ps(cand.lo[axis]);
        let hi = _mm512_set1_ps(cand.hi[axis]);
        let g = _mm512_max_ps(
            _mm512_max_ps(_mm512_sub_ps(lo, q), _mm512_sub_ps(q, hi)),
            zero,
        );
        g2 = _mm512_add_ps(g2, _mm512_mul_ps(g, g));
    }
    // SAFETY: 16 floats into a 16-float array.
    unsafe { _mm512_storeu_ps(gap.as_mut_ptr(), g2) };
    let (cx, cy, cz) = (
        load(xs, cs, cand_lanes),
        load(ys, cs, cand_lanes),
        load(zs, cs, cand_lanes),
    );
    let mut d = [0.0f32; LEAF];
    for q in 0..e - s {
        let kth = scratch.dist[q * k + k - 1];
        if gap[q] >= kth {
            continue;
        }
        let dx = _mm512_sub_ps(cx, _mm512_set1_ps(xs[s + q]));
        let dy = _mm512_sub_ps(cy, _mm512_set1_ps(ys[s + q]));
        let dz = _mm512_sub_ps(cz, _mm512_set1_ps(zs[s + q]));
        // (dx dx + dy dy) + dz dz, unfused, as `distances` rounds it.
        let dist = _mm512_add_ps(
            _mm512_add_ps(_mm512_mul_ps(dx, dx), _mm512_mul_ps(dy, dy)),
            _mm512_mul_ps(dz, dz),
        );
        let mut nearer =
            _mm512_mask_cmp_ps_mask::<_CMP_LT_OQ>(cand_lanes, dist, _mm512_set1_ps(kth));
        if nearer == 0 {
            continue;
        }
        // SAFETY: 16 floats into a 16-float array.
        unsafe { _mm512_storeu_ps(d.as_mut_ptr(), dist) };
        // The list stays in registers for all of this leaf's inserts: reading back a lane of
        // a masked store cannot be forwarded and stalled every insert.
        let row = q * k..(q + 1) * k;
        let list_lanes = lanes(k);
        // SAFETY: masked loads and stores of the query's k-long rows.
        let (mut list, mut list_pos) = unsafe {
            (
                _mm512_mask_loadu_ps(
                    _mm512_set1_ps(f32::INFINITY),
                    list_lanes,
                    scratch.dist[row.clone()].as_ptr(),
                ),
                _mm512_maskz_loadu_epi32(list_lanes, scratch.pos[row.clone()].as_ptr().cast()),
            )
        };
        let mut kth = kth;
        let last = _mm512_set1_epi32(k as i32 - 1);
        // In index order, each checked against the k-th as it stands after the last insert.
        while nearer != 0 {
            let j = nearer.trailing_zeros() as usize;
            nearer &= nearer - 1;
            if d[j] < kth {
                (list, list_pos) = insert_lanes(list, list_pos, list_lanes, d[j], (cs + j) as u32);
                kth = _mm512_cvtss_f32(_mm512_permutexvar_ps(last, list));
            }
        }
        // SAFETY: as the loads above.
        unsafe {
            _mm512_mask_storeu_ps(scratch.dist[row.clone()].as_mut_ptr(), list_lanes, list);
            _mm512_mask_storeu_epi32(scratch.pos[row].as_mut_ptr().cast(), list_lanes, list_pos);
        }
    }
    scratch.update_bound(e - s);
}

/// [`Scratch::insert`] into one query's ascending list of at most 16 (its `lanes`), held in
/// registers: one permutation moves the entries above `d` up a lane, instead of a branch per
/// shifted entry. `d` must be below the last entry.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
#[inline]
fn insert_lanes(
    list: std::arch::x86_64::__m512,
    pos: std::arch::x86_64::__m512i,
    lanes: std::arch::x86_64::__mmask16,
    d: f32,
    p: u32,
) -> (std::arch::x86_64::__m512, std::arch::x86_64::__m512i) {
    use std::arch::x86_64::*;
    // The entries above d are a suffix from the insertion lane; each moves up one lane.
    let above = _mm512_mask_cmp_ps_mask::<_CMP_GT_OQ>(lanes, list, _mm512_set1_ps(d));
    let at: __mmask16 = 1 << above.trailing_zeros();
    let iota = _mm512_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15);
    let from = _mm512_mask_sub_epi32(iota, (above << 1) & lanes, iota, _mm512_set1_epi32(1));
    (
        _mm512_mask_blend_ps(at, _mm512_permutexvar_ps(from, list), _mm512_set1_ps(d)),
        _mm512_mask_blend_epi32(
            at,
            _mm512_permutexvar_epi32(from, pos),
            _mm512_set1_epi32(p as i32),
        ),
    )
}

/// Each distance's place in ascending order, ties by index (padding entries are infinite).
#[multiversion::multiversion(targets("x86_64+avx512f+avx512vl+avx2+fma", "x86_64+avx2+fma"))]
fn ranks(d: &[f32; LEAF]) -> [u32; LEAF] {
    let mut rank = [0u32; LEAF];
    for (i, &di) in d.iter().enumerate() {
        for (j, r) in rank.iter_mut().enumerate() {
            *r += u32::from(di < d[j] || (di == d[j] && i < j));
        }
    }
    rank
}

/// Per-task buffers: each query point's k best (squared distance, tree position), ascending.
#[derive(Default)]
struct Scratch {
    k: usize,
    dist: Vec<f32>,
    pos: Vec<u32>,
    bound: f32,
    stack: Vec<(u32, f32)>,
    /// A leaf's neighbours' coordinates, for [`map_knn_leaves`].
    near: Vec<[f32; 3]>,
}

impl Scratch {
    fn reset(&mut self, nq: usize, k: usize) {
        self.k = k;
        self.dist.clear();
        self.dist.resize(nq * k, f32::INFINITY);
        self.pos.clear();
        self.pos.resize(nq * k, u32::MAX);
        self.bound = f32::INFINITY;
    }

    /// The largest k-th distance of the first `nq` query points: no farther point can enter.
    fn update_bound(&mut self, nq: usize) {
        let k = self.k;
        self.bound = (0..nq)
            .map(|q| self.dist[q * k + k - 1])
            .fold(0.0, f32::max);
    }

    fn insert(&mut self, q: usize, d: f32, pos: u32) {
        let (dist, at) = (
            &mut self.dist[q * self.k..(q + 1) * self.k],
            &mut self.pos[q * self.k..(q + 1) * self.k],
        );
        let mut i = self.k - 1;
        while i > 0 && dist[i - 1] > d {
            dist[i] = dist[i - 1];
            at[i] = at[i - 1];
            i -= 1;
        }
        dist[i] = d;
        at[i] = pos;
    }
}

/// For each point, the input indices of its `k` nearest points (itself among them, or a
/// duplicate of it), nearest first, as `points.len()` rows of `k`. `k` must not exceed the
/// number of points.
pub fn all_knn(points: &[[f32; 3]], k: usize) -> Vec<u32> {
    let n = points.len();
    assert!(k <= n, "k = {k} neighbours of {n} points");
    if k == 0 {
        return Vec::new();
    }
    let tree = Tree::new(points);
    tree.per_leaf(k, |leaf, scratch, out| {
        tree.answer_leaf(leaf, k, scratch, out)
    })
}

/// `f` of each point's `k` nearest points' coordinates (itself, or a duplicate of it, first;
/// nearest first), in input order. Each result is computed as its leaf's search ends, while
/// the neighbours are still in cache, rather than from a table of indices afterwards.
pub fn map_knn<T, F>(points: &[[f32; 3]], k: usize, f: F) -> Vec<T>
where
    T: Copy + Default + Send,
    F: Fn(&[[f32; 3]]) -> T + Sync,
{
    map_knn_leaves(points, k, |near, out| {
        for (row, o) in near.chunks_exact(k).zip(out) {
            *o = f(row);
        }
    })
}

/// [`map_knn`] a leaf of the tree at a time, so `f` can work on several points together:
/// `near` holds the neighbours of a leaf's points (16 at most) as rows of `k` (each as [`map_knn`]
/// gives them), and `f` writes one result a row into `out`. Results come in input order.
pub fn map_knn_leaves<T, F>(points: &[[f32; 3]], k: usize, f: F) -> Vec<T>
where
    T: Copy + Default + Send,
    F: Fn(&[[f32; 3]], &mut [T]) + Sync,
{
    let n = points.len();
    assert!(k <= n, "k = {k} neighbours of {n} points");
    if k == 0 || n == 0 {
        return vec![T::default(); n];
    }
    let tree = Tree::new(points);
    tree.per_leaf(1, |leaf, scratch, out| {
        tree.map_leaf(leaf, k, scratch, &f, out)
    })
}

/// A cloud's kd-tree kept for [`map_knn_leaves`]-style work on some of its leaves at a time:
/// a leaf's results depend on that leaf alone, so computing the leaves a caller reads gives
/// the same values as the whole cloud at once.
pub struct KnnLeaves {
    tree: Tree,
    /// Index into the leaf list of each point, by input index.
    leaf_of: Vec<u32>,
}

impl KnnLeaves {
    pub fn new(points: &[[f32; 3]]) -> Self {
        let tree = Tree::new(points);
        let mut leaf_of = vec![0u32; points.len()];
        for (l, &leaf) in tree.leaves.iter().enumerate() {
            let node = tree.nodes[leaf as usize];
            for pos in node.start..node.end {
                leaf_of[tree.ids[pos as usize] as usize] = l as u32;
            }
        }
        Self { tree, leaf_of }
    }

    pub fn leaf_count(&self) -> usize {
        self.tree.leaves.len()
    }

    /// The leaf (an index below [`Self::leaf_count`]) that holds input point `i`.
    pub fn leaf_of(&self, i: usize) -> usize {
        self.leaf_of[i] as usize
    }

    /// [`map_knn_leaves`]'s `f` on the leaves `leaves` only (in parallel when they hold many
    /// points), each result written at its point's input index in `out`; other entries are
    /// left as they are. `k` must not exceed the number of points.
    pub fn map_leaves<T, F>(&self, k: usize, leaves: &[usize], f: F, out: &mut [T])
    where
        T: Copy + Default + Send + Sync,
        F: Fn(&[[f32; 3]], &mut [T]) + Sync,
    {
        let n = self.tree.ids.len();
        assert!(k <= n, "k = {k} neighbours of {n} points");
        assert_eq!(out.len(), n, "one result a point");
        if k == 0 || n == 0 || leaves.is_empty() {
            return;
        }
        let one = |scratch: &mut Scratch, &l: &usize| {
            let leaf = self.tree.leaves[l];
            let node = self.tree.nodes[leaf as usize];
            let mut rows = vec![T::default(); (node.end - node.start) as usize];
            self.tree.map_leaf(leaf, k, scratch, &f, &mut rows);
            (node.start, rows)
        };
        let points: usize = leaves.len() * LEAF;
        let done: Vec<(u32, Vec<T>)> = if points >= PARALLEL_MIN {
            leaves.par_iter().map_init(Scratch::default, one).collect()
        } else {
            let mut scratch = Scratch::default();
            leaves.iter().map(|l| one(&mut scratch, l)).collect()
        };
        for (start, rows) in done {
            for (j, v) in rows.into_iter().enumerate() {
                out[self.tree.ids[start as usize + j] as usize] = v;
            }
        }
    }
}

#[cfg(test)]
pub(super) mod tests {
    use super::*;
    use crate::geometry::dist2;

    #[test]
    fn vector_and_portable_offers_find_the_same_neighbours_in_the_same_order() {
        if !crate::kernels::avx512f() {
            return crate::require::skip(
                "avx512",
                "no AVX-512F kernels here, so only the portable form runs",
            );
        }
        let mut rng = Pcg64Mcg::seed_from_u64(21);
        // Under PARALLEL_MIN points, so the whole search runs on this thread. Coordinates on a
        // coarse grid make many ties, whose order both forms must keep.
        let pts: Vec<[f32; 3]> = (0..2000)
            .map(|_| {
                [
                    rng.random_range(0..40) as f32 * 0.25,
                    rng.random_range(0..40) as f32 * 0.25,
                    rng.random_range(0..4) as f32 * 0.5,
                ]
            })
            .collect();
        for k in [1, 9, 16, 20] {
            let vector = all_knn(&pts, k);
            let portable = crate::kernels::test_override::portable(|| all_knn(&pts, k));
            assert_eq!(vector, portable, "k = {k}");
        }
    }
    use rand::{Rng, SeedableRng};
    use rand_pcg::Pcg64Mcg;

    /// Squared distances of each point's k nearest, by sorting all distances.
    fn brute_force(points: &[[f32; 3]], k: usize) -> Vec<Vec<f32>> {
        points
            .iter()
            .map(|p| {
                let mut d: Vec<f32> = points.iter().map(|q| dist2(p, q)).collect();
                d.sort_by(f32::total_cmp);
                d.truncate(k);
                d
            })
            .collect()
    }

    fn check(points: &[[f32; 3]], k: usize) {
        let got = all_knn(points, k);
        let want = brute_force(points, k);
        for (i, (row, want)) in got.chunks_exact(k).zip(&want).enumerate() {
            let d: Vec<f32> = row
                .iter()
                .map(|&j| dist2(&points[i], &points[j as usize]))
                .collect();
            assert_eq!(&d, want, "point {i}");
            let mut distinct = row.to_vec();
            distinct.sort_unstable();
            distinct.dedup();
            assert_eq!(distinct.len(), k, "point {i} repeats a neighbour: {row:?}");
        }
    }

    /// A ground plane, a wall and scattered points, so densities differ by orders.
    pub(in crate::geometry) fn lidar_like(rng: &mut Pcg64Mcg, n: usize) -> Vec<[f32; 3]> {
        (0..n)
            .map(|i| match i % 3 {
                0 => [
                    rng.random_range(-40.0..40.0),
                    rng.random_range(-40.0..40.0),
                    -1.7,
                ],
                1 => [
                    5.0,
                    rng.random_range(-2.0..2.0),
                    rng.random_range(-1.7..1.0),
                ],
                _ => [
                    rng.random_range(-60.0..60.0),
                    rng.random_range(-60.0..60.0),
                    rng.random_range(-3.0..3.0),
                ],
            })
            .collect()
    }

    #[test]
    fn matches_brute_force_on_lidar_like_clouds_serial_and_parallel() {
        let mut rng = Pcg64Mcg::seed_from_u64(5);
        // 9000 points also build their tree's halves in parallel.
        for n in [1usize, 17, 300, 3000, 9000] {
            let pts = lidar_like(&mut rng, n);
            for k in [1, 9, 16] {
                if k <= n && (n < 9000 || k == 9) {
                    check(&pts, k);
                }
            }
        }
    }

    #[test]
    fn map_knn_sees_the_same_neighbours_as_all_knn_in_input_order() {
        let mut rng = Pcg64Mcg::seed_from_u64(11);
        let pts: Vec<[f32; 3]> = (0..5000)
            .map(|_| {
                [
                    rng.random_range(-30.0..30.0),
                    rng.random_range(-30.0..30.0),
                    rng.random_range(-2.0..2.0),
                ]
            })
            .collect();
        let rows = all_knn(&pts, 9);
        let mapped = map_knn(&pts, 9, |near| {
            let mut a = [[0.0f32; 3]; 9];
            a.copy_from_slice(near);
            a
        });
        for (i, (near, row)) in mapped.iter().zip(rows.chunks_exact(9)).enumerate() {
            assert_eq!(
                near[0], pts[i],
                "point {i} comes first among its own neighbours"
            );
            let want: Vec<[f32; 3]> = row.iter().map(|&j| pts[j as usize]).collect();
            assert_eq!(near.as_slice(), want.as_slice(), "point {i}");
        }
        assert!(map_knn(&pts[..0], 0, |near| near.len()).is_empty());
    }

    #[test]
    fn duplicates_and_a_single_repeated_point() {
        let mut pts: Vec<[f32; 3]> = (0..200).map(|i| [(i % 7) as f32, 0.0, 0.0]).collect();
        check(&pts, 9);
        pts = vec![[1.0, 2.0, 3.0]; 40];
        check(&pts, 16);
    }
}
