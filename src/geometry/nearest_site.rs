//! The nearest of a set of sites (the FPN's nodes, or an ICP target cloud) for every point of
//! a cloud.
//!
//! Hand-written rather than kiddo: kiddo's `nearest_one`, one query at a time, was a fifth of
//! USIP's preparation CPU and most of ICP's; here a block of consecutive points (scan
//! neighbours, as a lidar cloud is ordered) shares one traversal of the sites' tree and scans
//! each site leaf at once.

use rayon::prelude::*;

use super::kdtree::{LEAF, Node, Tree, distances, point_gap2};

/// Consecutive query points that share one traversal.
const BLOCK: usize = 16;
/// Query points a parallel task answers.
const TASK: usize = 32 * BLOCK;
/// Below this many query points one thread answers them all: rayon's split costs more.
const PARALLEL_MIN: usize = 2048;
/// A block's "no site yet" position.
const NONE: u32 = u32::MAX;
/// A point's nearest site within the bound, if any: (site input index, squared distance).
type Found = Option<(u32, f32)>;

/// The input index of the nearest site of every point; an exact tie goes to the site met first
/// (the same whatever the thread count), and a non-finite point gets an arbitrary site.
pub fn nearest_sites(points: &[[f32; 3]], sites: &[[f32; 3]]) -> Vec<u32> {
    assert!(!sites.is_empty(), "no sites to be nearest to");
    SiteTree::new(sites)
        .search(points, f32::INFINITY, None)
        .into_iter()
        // Position 0 is a real site, so even a point no distance beats has one.
        .map(|s| s.map_or(0, |(i, _)| i))
        .collect()
}

/// The input indices of `points` in kd-tree order: every run of [`BLOCK`] is a leaf of nearby
/// points, the order in which a block search over them visits the fewest site leaves.
pub fn spatial_order(points: &[[f32; 3]]) -> Vec<u32> {
    if points.is_empty() {
        return Vec::new();
    }
    Tree::new(points).ids
}

/// A tree over sites built once and searched many times (ICP searches one target per
/// iteration).
pub struct SiteTree {
    tree: Tree,
    /// Tree position of each site by input index, for hints.
    position: Vec<u32>,
}

impl SiteTree {
    pub fn new(sites: &[[f32; 3]]) -> Self {
        let tree = Tree::new(sites);
        let mut position = vec![0u32; tree.ids.len()];
        for (at, &id) in tree.ids.iter().enumerate() {
            position[id as usize] = at as u32;
        }
        Self { tree, position }
    }

    pub fn len(&self) -> usize {
        self.tree.ids.len()
    }

    pub fn is_empty(&self) -> bool {
        self.tree.ids.is_empty()
    }

    /// Each point's nearest site with squared distance strictly below `max_distance2`, as
    /// (site input index, squared distance in f32); ties go to the site met first.
    pub fn nearest_within(
        &self,
        points: &[[f32; 3]],
        max_distance2: f32,
    ) -> Vec<Option<(u32, f32)>> {
        self.search(points, max_distance2, None)
    }

    /// [`Self::nearest_within`] where `hints[i]`, a site's input index (or `u32::MAX` for
    /// none), is probably near point `i`: the search then starts from its distance, so it
    /// prunes at once (ICP's last correspondences, after a small motion). The same distances;
    /// of equally near sites the hint is kept.
    pub fn nearest_within_hinted(
        &self,
        points: &[[f32; 3]],
        max_distance2: f32,
        hints: &[u32],
    ) -> Vec<Option<(u32, f32)>> {
        assert_eq!(hints.len(), points.len(), "one hint a point");
        self.search(points, max_distance2, Some(hints))
    }

    fn search(
        &self,
        points: &[[f32; 3]],
        max_distance2: f32,
        hints: Option<&[u32]>,
    ) -> Vec<Option<(u32, f32)>> {
        let mut out = vec![None; points.len()];
        if self.is_empty() {
            return out;
        }
        let answer = |(start, (queries, out)): (usize, (&[[f32; 3]], &mut [Found]))| {
            let mut stack = Vec::new();
            for (b, (block, out)) in queries.chunks(BLOCK).zip(out.chunks_mut(BLOCK)).enumerate() {
                let from = start + b * BLOCK;
                let hints = hints.map(|h| &h[from..from + block.len()]);
                self.nearest_of_block(block, max_distance2, hints, &mut stack, out);
            }
        };
        if points.len() >= PARALLEL_MIN {
            points
                .par_chunks(TASK)
                .zip(out.par_chunks_mut(TASK))
                .enumerate()
                .for_each(|(t, pair)| answer((t * TASK, pair)));
        } else {
            answer((0, (points, &mut out)));
        }
        out
    }
}

/// One block's queries by axis, padded to [`BLOCK`] with copies of its last point (a copy
/// finds the same site, so it never loosens the block's bound), and each one's best so far.
struct Block {
    coords: [[f32; BLOCK]; 3],
    /// Squared distance to the best site so far, and that site's tree position.
    best: [f32; BLOCK],
    at: [u32; BLOCK],
}

impl SiteTree {
    fn nearest_of_block(
        &self,
        queries: &[[f32; 3]],
        max_distance2: f32,
        hints: Option<&[u32]>,
        stack: &mut Vec<(u32, f32)>,
        out: &mut [Option<(u32, f32)>],
    ) {
        let tree = &self.tree;
        let last = *queries.last().expect("a block has a point");
        let mut block = Block {
            coords: [[0.0; BLOCK]; 3],
            best: [max_distance2; BLOCK],
            at: [NONE; BLOCK],
        };
        let mut bounds = Node {
            lo: [f32::INFINITY; 3],
            hi: [f32::NEG_INFINITY; 3],
            start: 0,
            end: 0,
            left: u32::MAX,
            right: u32::MAX,
        };
        for q in 0..BLOCK {
            let p = queries.get(q).unwrap_or(&last);
            for (a, &c) in p.iter().enumerate() {
                block.coords[a][q] = c;
                bounds.lo[a] = bounds.lo[a].min(c);
                bounds.hi[a] = bounds.hi[a].max(c);
            }
        }
        // A hinted site within the bound is the best so far, at the distance the leaf kernels
        // would give it (a padded slot copies the last query's hint, as it copies its point).
        if let Some(hints) = hints {
            for q in 0..BLOCK {
                let hint = hints[q.min(queries.len() - 1)];
                let Some(&at) = self.position.get(hint as usize) else {
                    continue;
                };
                let p = [block.coords[0][q], block.coords[1][q], block.coords[2][q]];
                let i = at as usize;
                let (dx, dy, dz) = (tree.xs[i] - p[0], tree.ys[i] - p[1], tree.zs[i] - p[2]);
                let d = (dx * dx + dy * dy) + dz * dz;
                if d < block.best[q] {
                    block.best[q] = d;
                    block.at[q] = at;
                }
            }
        }
        // No site farther than every query's best so far can be nearer to any of them.
        let mut bound = block.best.iter().copied().fold(0.0, f32::max);
        stack.clear();
        stack.push((0, 0.0));
        while let Some((n, lower)) = stack.pop() {
            if lower >= bound {
                continue;
            }
            let node = &tree.nodes[n as usize];
            if node.is_leaf() {
                offer_leaf(tree, node, &mut block);
                bound = block.best.iter().copied().fold(0.0, f32::max);
                continue;
            }
            tree.push_children(stack, &bounds, node);
        }
        for ((o, &at), &d) in out.iter_mut().zip(&block.at).zip(&block.best) {
            *o = (at != NONE).then(|| (tree.ids[at as usize], d));
        }
    }
}

/// Offers the sites of `leaf` to every query of the block: the AVX-512 form where the CPU has
/// it (the same sites chosen, ties included).
fn offer_leaf(tree: &Tree, leaf: &Node, block: &mut Block) {
    #[cfg(target_arch = "x86_64")]
    if crate::kernels::avx512f() {
        // SAFETY: AVX-512F is present; `leaf` is a leaf of `tree`.
        unsafe { offer_leaf_avx512(tree, leaf, block) };
        return;
    }
    offer_leaf_portable(tree, leaf, block);
}

/// [`offer_leaf`] in portable code: a query takes a site only when strictly nearer, so the
/// first of equally near sites wins.
fn offer_leaf_portable(tree: &Tree, leaf: &Node, block: &mut Block) {
    let (s, e) = (leaf.start as usize, leaf.end as usize);
    let (xs, ys, zs) = (&tree.xs[s..e], &tree.ys[s..e], &tree.zs[s..e]);
    let mut d = [0.0f32; LEAF];
    for q in 0..BLOCK {
        let p = [block.coords[0][q], block.coords[1][q], block.coords[2][q]];
        if point_gap2(leaf, &p) >= block.best[q] {
            continue;
        }
        distances(&p, xs, ys, zs, &mut d);
        for (j, &dj) in d[..e - s].iter().enumerate() {
            if dj < block.best[q] {
                block.best[q] = dj;
                block.at[q] = (s + j) as u32;
            }
        }
    }
}

/// [`offer_leaf`] with a query's distances to the whole leaf in one vector: the nearest lane
/// under its best is found by a masked minimum, then the first lane holding it.
///
/// # Safety
/// The CPU must have AVX-512F, and `leaf` must be a leaf (at most [`LEAF`] sites) of `tree`.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn offer_leaf_avx512(tree: &Tree, leaf: &Node, block: &mut Block) {
    use std::arch::x86_64::*;
    let (s, e) = (leaf.start as usize, leaf.end as usize);
    assert!(e - s <= LEAF && e <= tree.xs.len());
    assert!(tree.xs.len() == tree.ys.len() && tree.xs.len() == tree.zs.len());
    let sites = ((1u32 << (e - s)) - 1) as __mmask16;
    // SAFETY: masked loads read only the leaf's lanes, asserted in bounds.
    let load = |v: &[f32]| unsafe { _mm512_maskz_loadu_ps(sites, v.as_ptr().add(s)) };
    let (sx, sy, sz) = (load(&tree.xs), load(&tree.ys), load(&tree.zs));
    let zero = _mm512_setzero_ps();
    let mut g2 = zero;
    for (a, axis) in block.coords.iter().enumerate() {
        // SAFETY: BLOCK (16) floats from a 16-float array.
        let q = unsafe { _mm512_loadu_ps(axis.as_ptr()) };
        let g = _mm512_max_ps(
            _mm512_max_ps(
                _mm512_sub_ps(_mm512_set1_ps(leaf.lo[a]), q),
                _mm512_sub_ps(q, _mm512_set1_ps(leaf.hi[a])),
            ),
            zero,
        );
        // (gx gx + gy gy) + gz gz, unfused, as `point_gap2` rounds it.
        g2 = if a == 0 {
            _mm512_mul_ps(g, g)
        } else {
            _mm512_add_ps(g2, _mm512_mul_ps(g, g))
        };
    }
    // SAFETY: 16 floats from a 16-float array.
    let best = unsafe { _mm512_loadu_ps(block.best.as_ptr()) };
    let mut open = _mm512_cmp_ps_mask::<_CMP_LT_OQ>(g2, best);
    while open != 0 {
        let q = open.trailing_zeros() as usize;
        open &= open - 1;
        let [x, y, z] = [0, 1, 2].map(|a| _mm512_set1_ps(block.coords[a][q]));
        let (dx, dy, dz) = (
            _mm512_sub_ps(sx, x),
            _mm512_sub_ps(sy, y),
            _mm512_sub_ps(sz, z),
        );
        // (dx dx + dy dy) + dz dz, unfused, as `distances` rounds it.
        let dist = _mm512_add_ps(
            _mm512_add_ps(_mm512_mul_ps(dx, dx), _mm512_mul_ps(dy, dy)),
            _mm512_mul_ps(dz, dz),
        );
        let nearer =
            _mm512_mask_cmp_ps_mask::<_CMP_LT_OQ>(sites, dist, _mm512_set1_ps(block.best[q]));
        if nearer == 0 {
            continue;
        }
        let min = _mm512_mask_reduce_min_ps(nearer, dist);
        let first = _mm512_mask_cmp_ps_mask::<_CMP_EQ_OQ>(nearer, dist, _mm512_set1_ps(min));
        block.best[q] = min;
        block.at[q] = (s + first.trailing_zeros() as usize) as u32;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::all_knn::tests::lidar_like;
    use crate::geometry::dist2;
    use rand::seq::SliceRandom;
    use rand::{Rng, SeedableRng};
    use rand_pcg::Pcg64Mcg;

    fn check(points: &[[f32; 3]], sites: &[[f32; 3]]) {
        let got = nearest_sites(points, sites);
        assert_eq!(got.len(), points.len());
        for (i, (p, &s)) in points.iter().zip(&got).enumerate() {
            let best = sites
                .iter()
                .map(|q| dist2(p, q))
                .fold(f32::INFINITY, f32::min);
            assert_eq!(
                dist2(p, &sites[s as usize]),
                best,
                "point {i} took site {s}"
            );
        }
    }

    #[test]
    fn every_point_gets_a_site_at_the_brute_force_distance() {
        let mut rng = Pcg64Mcg::seed_from_u64(8);
        // 1 and 17 sites: a lone leaf and a tree of two; 512 sites, as the paper's nodes.
        for sites in [1usize, 17, 512] {
            let nodes = lidar_like(&mut rng, sites);
            // Ragged last blocks, serial and parallel; one order scan-like, one shuffled.
            for n in [1usize, 15, 16, 17, 3000] {
                let mut pts = lidar_like(&mut rng, n);
                pts.sort_by(|a, b| a[1].atan2(a[0]).total_cmp(&b[1].atan2(b[0])));
                check(&pts, &nodes);
                pts.shuffle(&mut rng);
                check(&pts, &nodes);
            }
        }
    }

    #[test]
    fn vector_and_portable_offers_pick_the_same_sites_ties_included() {
        if !crate::kernels::avx512f() {
            return crate::require::skip(
                "avx512",
                "no AVX-512F kernels here, so only the portable form runs",
            );
        }
        let mut rng = Pcg64Mcg::seed_from_u64(13);
        // Under PARALLEL_MIN points, so every block runs on this thread. A coarse grid makes
        // many equally near sites, of which both forms must take the same one.
        let grid = |rng: &mut Pcg64Mcg| {
            [
                rng.random_range(0..20) as f32 * 0.5,
                rng.random_range(0..20) as f32 * 0.5,
                rng.random_range(0..3) as f32,
            ]
        };
        let sites: Vec<[f32; 3]> = (0..200).map(|_| grid(&mut rng)).collect();
        let pts: Vec<[f32; 3]> = (0..2000).map(|_| grid(&mut rng)).collect();
        let vector = nearest_sites(&pts, &sites);
        let portable = crate::kernels::test_override::portable(|| nearest_sites(&pts, &sites));
        assert_eq!(vector, portable);
        check(&pts, &sites);
    }

    #[test]
    fn a_bounded_search_finds_the_brute_force_nearest_inside_the_bound_and_none_beyond() {
        let mut rng = Pcg64Mcg::seed_from_u64(21);
        let sites = lidar_like(&mut rng, 3000);
        let tree = SiteTree::new(&sites);
        // serial and parallel query counts; a bound that leaves some points without a site
        for n in [40usize, 5000] {
            let pts = lidar_like(&mut rng, n);
            for max2 in [0.05f32, 1.0, f32::INFINITY] {
                let got = tree.nearest_within(&pts, max2);
                let mut none = 0;
                for (i, (p, g)) in pts.iter().zip(&got).enumerate() {
                    let best = sites
                        .iter()
                        .map(|q| dist2(p, q))
                        .fold(f32::INFINITY, f32::min);
                    match g {
                        Some((s, d)) => {
                            assert_eq!(*d, best, "point {i}");
                            assert_eq!(dist2(p, &sites[*s as usize]), best, "point {i}");
                            assert!(best < max2);
                        }
                        None => {
                            assert!(best >= max2, "point {i}: {best} under {max2} but none");
                            none += 1;
                        }
                    }
                }
                if max2 == 0.05 {
                    assert!(none > 0 && none < n, "{none} of {n} without a site");
                }
                // hints: none, a random site (near or far), or the answer itself
                let hints: Vec<u32> = got
                    .iter()
                    .map(|g| match rng.random_range(0..3) {
                        0 => NONE,
                        1 => rng.random_range(0..sites.len() as u32),
                        _ => g.map_or(NONE, |(s, _)| s),
                    })
                    .collect();
                let hinted = tree.nearest_within_hinted(&pts, max2, &hints);
                for (i, (h, g)) in hinted.iter().zip(&got).enumerate() {
                    assert_eq!(
                        h.map(|x| x.1),
                        g.map(|x| x.1),
                        "point {i} hinted {}",
                        hints[i]
                    );
                    if let Some((s, d)) = h {
                        assert_eq!(dist2(&pts[i], &sites[*s as usize]), *d, "point {i}");
                    }
                }
            }
        }
    }

    #[test]
    fn a_non_finite_point_gets_a_valid_site_and_the_others_stay_exact() {
        let mut rng = Pcg64Mcg::seed_from_u64(2);
        let sites = lidar_like(&mut rng, 40);
        let mut pts = lidar_like(&mut rng, 40);
        pts[5] = [f32::NAN, 0.0, 0.0];
        let got = nearest_sites(&pts, &sites);
        assert!((got[5] as usize) < sites.len());
        for (i, (p, &s)) in pts.iter().zip(&got).enumerate().filter(|&(i, _)| i != 5) {
            let best = sites
                .iter()
                .map(|q| dist2(p, q))
                .fold(f32::INFINITY, f32::min);
            assert_eq!(dist2(p, &sites[s as usize]), best, "point {i}");
        }
    }
}
