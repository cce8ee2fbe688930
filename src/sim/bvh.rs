//! Bounding volume hierarchy over primitive boxes (binned SAH build, closest-hit traversal).
//!
//! Written here rather than taken from the `bvh` crate: our primitives are a heterogeneous enum
//! whose "hit" is stochastic (glass, screens, foliage) and keyed per ray, which needs a
//! traversal callback that returns a distance, not the crate's shape trait and candidate lists.

use super::primitive::{Aabb, Ray, V3};

const BINS: usize = 12;
const LEAF_MAX: usize = 4;

#[derive(Debug, Clone, Copy)]
struct Node {
    bounds: Aabb,
    /// First primitive (leaf) or left child index (interior; right child is left + 1).
    start: u32,
    /// Primitive count; 0 marks an interior node.
    count: u32,
}

/// A flattened BVH; `order` lists primitive indices so that each leaf owns a contiguous run.
#[derive(Debug, Clone)]
pub struct Bvh {
    nodes: Vec<Node>,
    order: Vec<u32>,
}

impl Bvh {
    /// Builds over the boxes of primitives 0..boxes.len().
    pub fn build(boxes: &[Aabb]) -> Self {
        let mut order: Vec<u32> = (0..boxes.len() as u32).collect();
        let centroids: Vec<V3> = boxes.iter().map(|b| b.centroid()).collect();
        let mut nodes = Vec::with_capacity(2 * boxes.len().max(1));
        nodes.push(Node {
            bounds: Aabb::empty(),
            start: 0,
            count: 0,
        });
        if !boxes.is_empty() {
            build_node(&mut nodes, 0, &mut order, 0, boxes, &centroids);
        }
        Self { nodes, order }
    }

    pub fn node_count(&self) -> usize {
        self.nodes.len()
    }

    /// Closest-hit traversal: `hit(prim, t_best)` returns the primitive's hit distance if it is
    /// closer than `t_best`. Returns the closest (t, primitive).
    pub fn closest<F: FnMut(u32, f32) -> Option<f32>>(
        &self,
        ray: &Ray,
        t_max: f32,
        mut hit: F,
    ) -> Option<(f32, u32)> {
        if self.order.is_empty() {
            return None;
        }
        let mut best: Option<(f32, u32)> = None;
        let mut t_best = t_max;
        let mut stack = [0u32; 64];
        let mut sp = 0usize;
        self.nodes[0].bounds.hit(ray, t_best)?;
        let mut node = 0usize;
        loop {
            let n = &self.nodes[node];
            if n.count > 0 {
                for &p in &self.order[n.start as usize..(n.start + n.count) as usize] {
                    if let Some(t) = hit(p, t_best)
                        && t < t_best
                    {
                        t_best = t;
                        best = Some((t, p));
                    }
                }
            } else {
                let (l, r) = (n.start as usize, n.start as usize + 1);
                let tl = self.nodes[l].bounds.hit(ray, t_best);
                let tr = self.nodes[r].bounds.hit(ray, t_best);
                match (tl, tr) {
                    (Some(a), Some(b)) => {
                        let (near, far) = if a <= b { (l, r) } else { (r, l) };
                        if sp < stack.len() {
                            stack[sp] = far as u32;
                            sp += 1;
                        }
                        node = near;
                        continue;
                    }
                    (Some(_), None) => {
                        node = l;
                        continue;
                    }
                    (None, Some(_)) => {
                        node = r;
                        continue;
                    }
                    (None, None) => {}
                }
            }
            // Pop, skipping nodes that now lie beyond the best hit.
            loop {
                if sp == 0 {
                    return best;
                }
                sp -= 1;
                let cand = stack[sp] as usize;
                if self.nodes[cand].bounds.hit(ray, t_best).is_some() {
                    node = cand;
                    break;
                }
            }
        }
    }
}

fn build_node(
    nodes: &mut Vec<Node>,
    index: usize,
    order: &mut [u32],
    offset: usize,
    boxes: &[Aabb],
    centroids: &[V3],
) {
    let mut bounds = Aabb::empty();
    let mut cbounds = Aabb::empty();
    for &p in order.iter() {
        bounds.grow(&boxes[p as usize]);
        cbounds.grow_point(&centroids[p as usize]);
    }
    nodes[index].bounds = bounds;
    let n = order.len();
    let make_leaf = |nodes: &mut Vec<Node>| {
        nodes[index].start = offset as u32;
        nodes[index].count = n as u32;
    };
    if n <= LEAF_MAX {
        return make_leaf(nodes);
    }
    // Binned SAH over the widest centroid axis.
    let ext = cbounds.max - cbounds.min;
    let axis = if ext.x >= ext.y && ext.x >= ext.z {
        0
    } else if ext.y >= ext.z {
        1
    } else {
        2
    };
    if ext[axis] <= 1e-9 {
        return split_median(nodes, index, order, offset, boxes, centroids, axis);
    }
    let scale = BINS as f32 / ext[axis];
    let bin_of = |p: u32| -> usize {
        (((centroids[p as usize][axis] - cbounds.min[axis]) * scale) as usize).min(BINS - 1)
    };
    let mut bin_box = [Aabb::empty(); BINS];
    let mut bin_count = [0usize; BINS];
    for &p in order.iter() {
        let b = bin_of(p);
        bin_box[b].grow(&boxes[p as usize]);
        bin_count[b] += 1;
    }
    let mut right_area = [0f32; BINS];
    let mut right_count = [0usize; BINS];
    let (mut acc, mut cnt) = (Aabb::empty(), 0);
    for i in (1..BINS).rev() {
        acc.grow(&bin_box[i]);
        cnt += bin_count[i];
        right_area[i] = acc.half_area();
        right_count[i] = cnt;
    }
    let (mut acc, mut cnt) = (Aabb::empty(), 0);
    let mut best = (f32::INFINITY, 0usize);
    for i in 0..BINS - 1 {
        acc.grow(&bin_box[i]);
        cnt += bin_count[i];
        if cnt == 0 || right_count[i + 1] == 0 {
            continue;
        }
        let cost = acc.half_area() * cnt as f32 + right_area[i + 1] * right_count[i + 1] as f32;
        if cost < best.0 {
            best = (cost, i);
        }
    }
    let leaf_cost = bounds.half_area() * n as f32;
    if !best.0.is_finite() {
        return split_median(nodes, index, order, offset, boxes, centroids, axis);
    }
    if best.0 >= leaf_cost && n <= 16 {
        return make_leaf(nodes);
    }
    // Partition in place.
    let mut mid = 0;
    for i in 0..n {
        if bin_of(order[i]) <= best.1 {
            order.swap(i, mid);
            mid += 1;
        }
    }
    recurse(nodes, index, order, offset, mid, boxes, centroids);
}

fn split_median(
    nodes: &mut Vec<Node>,
    index: usize,
    order: &mut [u32],
    offset: usize,
    boxes: &[Aabb],
    centroids: &[V3],
    axis: usize,
) {
    order.sort_by(|a, b| centroids[*a as usize][axis].total_cmp(&centroids[*b as usize][axis]));
    let mid = order.len() / 2;
    recurse(nodes, index, order, offset, mid, boxes, centroids);
}

fn recurse(
    nodes: &mut Vec<Node>,
    index: usize,
    order: &mut [u32],
    offset: usize,
    mid: usize,
    boxes: &[Aabb],
    centroids: &[V3],
) {
    let left = nodes.len();
    let blank = Node {
        bounds: Aabb::empty(),
        start: 0,
        count: 0,
    };
    nodes.push(blank);
    nodes.push(blank);
    nodes[index].start = left as u32;
    nodes[index].count = 0;
    let (a, b) = order.split_at_mut(mid);
    build_node(nodes, left, a, offset, boxes, centroids);
    build_node(nodes, left + 1, b, offset + mid, boxes, centroids);
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::primitive::Shape;
    use rand::{Rng, SeedableRng};
    use rand_pcg::Pcg64Mcg;

    #[test]
    fn matches_brute_force() {
        let mut rng = Pcg64Mcg::seed_from_u64(7);
        let shapes: Vec<Shape> = (0..500)
            .map(|_| {
                let c = V3::new(
                    rng.random_range(-50.0..50.0),
                    rng.random_range(-50.0..50.0),
                    rng.random_range(-5.0..5.0),
                );
                if rng.random_bool(0.5) {
                    Shape::sphere(c, rng.random_range(0.2..2.0))
                } else {
                    Shape::yaw_box(c, rng.random_range(0.0..3.0), V3::new(1.0, 0.5, 2.0))
                }
            })
            .collect();
        let boxes: Vec<Aabb> = shapes.iter().map(|s| s.aabb()).collect();
        let bvh = Bvh::build(&boxes);
        for _ in 0..2000 {
            let a: f32 = rng.random_range(0.0..std::f32::consts::TAU);
            let e: f32 = rng.random_range(-0.2..0.2);
            let ray = Ray::new(V3::zeros(), V3::new(a.cos(), a.sin(), e));
            let brute = shapes
                .iter()
                .enumerate()
                .filter_map(|(i, s)| s.intersect(&ray).map(|h| (h.t_in, i as u32)))
                .min_by(|a, b| a.0.total_cmp(&b.0));
            let fast = bvh.closest(&ray, 1e9, |p, _| {
                shapes[p as usize].intersect(&ray).map(|h| h.t_in)
            });
            assert_eq!(brute.map(|b| b.1), fast.map(|f| f.1));
        }
    }
}
