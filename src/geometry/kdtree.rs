//! A balanced kd-tree over a point set: the nodes with their bounding boxes, the build, the
//! child order of a descent and the gaps a search prunes by; `all_knn` and `nearest_site` search it.

/// Points a leaf holds at most.
pub(in crate::geometry) const LEAF: usize = 16;

#[derive(Debug, Clone, Copy)]
pub(in crate::geometry) struct Node {
    pub(in crate::geometry) lo: [f32; 3],
    pub(in crate::geometry) hi: [f32; 3],
    /// Range of the node's points in the tree order.
    pub(in crate::geometry) start: u32,
    pub(in crate::geometry) end: u32,
    /// Children, or `u32::MAX` for a leaf.
    pub(in crate::geometry) left: u32,
    pub(in crate::geometry) right: u32,
}

impl Node {
    pub(in crate::geometry) fn is_leaf(&self) -> bool {
        self.left == u32::MAX
    }
}

/// A balanced kd-tree: points in tree order, split by axis, with every node's bounding box.
pub(in crate::geometry) struct Tree {
    pub(in crate::geometry) xs: Vec<f32>,
    pub(in crate::geometry) ys: Vec<f32>,
    pub(in crate::geometry) zs: Vec<f32>,
    /// Input index of each point in tree order.
    pub(in crate::geometry) ids: Vec<u32>,
    /// Pre-order: the root first.
    pub(in crate::geometry) nodes: Vec<Node>,
    /// Leaf node indices in tree order.
    pub(in crate::geometry) leaves: Vec<u32>,
}

/// A point with its input index, sorted in place while the tree is built, so the selections
/// compare coordinates without an indirection.
#[derive(Clone, Copy)]
struct Item {
    p: [f32; 3],
    id: u32,
}

/// Subtrees at least this large build their two halves in parallel.
const PARALLEL_BUILD_MIN: usize = 4096;

/// Leaves of the subtree over `n` points (its nodes number twice that, less one).
fn leaf_count(n: usize) -> usize {
    if n <= LEAF {
        1
    } else {
        leaf_count(n / 2) + leaf_count(n - n / 2)
    }
}

impl Tree {
    pub(in crate::geometry) fn new(points: &[[f32; 3]]) -> Self {
        let mut items: Vec<Item> = points
            .iter()
            .enumerate()
            .map(|(i, &p)| Item { p, id: i as u32 })
            .collect();
        let placeholder = Node {
            lo: [0.0; 3],
            hi: [0.0; 3],
            start: 0,
            end: 0,
            left: u32::MAX,
            right: u32::MAX,
        };
        // The split is always at the middle, so every subtree's node count, hence its place in
        // the pre-order node array, is known before it is built: halves fill disjoint slices.
        let mut nodes = vec![placeholder; 2 * leaf_count(points.len()) - 1];
        build(&mut items, 0, &mut nodes, 0);
        let leaves = (0..nodes.len() as u32)
            .filter(|&i| nodes[i as usize].is_leaf())
            .collect();
        Tree {
            xs: items.iter().map(|it| it.p[0]).collect(),
            ys: items.iter().map(|it| it.p[1]).collect(),
            zs: items.iter().map(|it| it.p[2]).collect(),
            ids: items.iter().map(|it| it.id).collect(),
            nodes,
            leaves,
        }
    }

    /// Pushes `parent`'s two children with their box gaps to `from`, the nearer one last so it
    /// is popped first.
    pub(in crate::geometry) fn push_children(
        &self,
        stack: &mut Vec<(u32, f32)>,
        from: &Node,
        parent: &Node,
    ) {
        let (l, r) = (parent.left, parent.right);
        let dl = box_gap2(from, &self.nodes[l as usize]);
        let dr = box_gap2(from, &self.nodes[r as usize]);
        if dl <= dr {
            stack.push((r, dr));
            stack.push((l, dl));
        } else {
            stack.push((l, dl));
            stack.push((r, dr));
        }
    }
}

/// Builds the subtree over `items` (tree positions from `offset`) into `nodes`, its pre-order
/// slice whose first entry has index `base`: the root, then the left subtree, then the right.
fn build(items: &mut [Item], offset: usize, nodes: &mut [Node], base: u32) {
    let (mut lo, mut hi) = ([f32::INFINITY; 3], [f32::NEG_INFINITY; 3]);
    for it in items.iter() {
        for a in 0..3 {
            lo[a] = lo[a].min(it.p[a]);
            hi[a] = hi[a].max(it.p[a]);
        }
    }
    let (me, below) = nodes.split_first_mut().expect("a node for every subtree");
    *me = Node {
        lo,
        hi,
        start: offset as u32,
        end: (offset + items.len()) as u32,
        left: u32::MAX,
        right: u32::MAX,
    };
    if items.len() <= LEAF {
        return;
    }
    let axis = (0..3)
        .max_by(|&a, &b| (hi[a] - lo[a]).total_cmp(&(hi[b] - lo[b])))
        .unwrap();
    let mid = items.len() / 2;
    items.select_nth_unstable_by(mid, |a, b| a.p[axis].total_cmp(&b.p[axis]));
    let left_nodes = 2 * leaf_count(mid) - 1;
    me.left = base + 1;
    me.right = base + 1 + left_nodes as u32;
    let (lb, rb) = (me.left, me.right);
    let parallel = items.len() >= PARALLEL_BUILD_MIN;
    let (l, r) = items.split_at_mut(mid);
    let (ln, rn) = below.split_at_mut(left_nodes);
    if parallel {
        rayon::join(
            || build(l, offset, ln, lb),
            || build(r, offset + mid, rn, rb),
        );
    } else {
        build(l, offset, ln, lb);
        build(r, offset + mid, rn, rb);
    }
}

/// Squared distances from `q` to up to `LEAF` points.
#[inline]
pub(in crate::geometry) fn distances(
    q: &[f32; 3],
    xs: &[f32],
    ys: &[f32],
    zs: &[f32],
    d: &mut [f32; LEAF],
) {
    for (((o, &x), &y), &z) in d.iter_mut().zip(xs).zip(ys).zip(zs) {
        let (dx, dy, dz) = (x - q[0], y - q[1], z - q[2]);
        *o = dx * dx + dy * dy + dz * dz;
    }
}

/// Squared gap from `p` to `node`'s box (0 inside it), (gx gx + gy gy) + gz gz unfused, as the
/// AVX-512 offers round it.
#[inline]
pub(in crate::geometry) fn point_gap2(node: &Node, p: &[f32; 3]) -> f32 {
    let g = |a: usize| (node.lo[a] - p[a]).max(p[a] - node.hi[a]).max(0.0);
    let (gx, gy, gz) = (g(0), g(1), g(2));
    gx * gx + gy * gy + gz * gz
}

/// Squared gap between two boxes (0 when they overlap).
pub(in crate::geometry) fn box_gap2(a: &Node, b: &Node) -> f32 {
    (0..3)
        .map(|i| {
            let g = (b.lo[i] - a.hi[i]).max(a.lo[i] - b.hi[i]).max(0.0);
            g * g
        })
        .sum()
}
