use rayon::prelude::*;

use super::dense::{DenseChain, max_over_groups};
use super::folded::FoldedFpn;
use super::rows::{bias_act, grown};
use crate::detect::Keypoint;
use crate::model::{PreparedCloud, SIGMA_FLOOR};

/// Points one task sends through both PointNets: whole clusters, about this many rows, so a
/// block's activations and their split copies stay in L2 between layers (blocks of 2,048 rows
/// and 64 nodes spilled: the paper's network took 1.3x as long, the shipped one 1.2x,
/// alternated forward by forward).
const POINT_BLOCK: usize = 256;
/// Nodes one task sends through the kNN stage and the head (32 nodes are 512 neighbour rows;
/// 48 and 8 were each 10% slower).
const NODE_BLOCK: usize = 32;

thread_local! {
    /// Each worker's buffers, kept across forwards so the hot path neither allocates nor
    /// zeroes once they have grown to the largest block. The blocks that borrow it never call
    /// back into rayon, so a worker cannot steal a second block while it holds the borrow.
    static SCRATCH: std::cell::RefCell<Scratch> = std::cell::RefCell::default();
}

/// Reusable buffers of one worker, so the hot loop allocates only while they grow.
#[derive(Default)]
struct Scratch {
    input: Vec<f32>,
    /// The kNN stage's first-layer rows; only grows, so it is never zeroed again.
    neighbour_rows: Vec<f32>,
    first: [Vec<f32>; 2],
    second: [Vec<f32>; 2],
    pooled: Vec<f32>,
    max: Vec<f32>,
    max_part: Vec<f32>,
}

/// The points of a cloud ordered by cluster: cluster `j` owns `points[start[j]..start[j + 1]]`.
struct ClusterOrder {
    start: Vec<usize>,
    points: Vec<u32>,
}

impl ClusterOrder {
    fn new(segment: &[u32], clusters: usize) -> Self {
        let mut start = vec![0usize; clusters + 1];
        for &s in segment {
            start[s as usize + 1] += 1;
        }
        for j in 0..clusters {
            start[j + 1] += start[j];
        }
        let mut next = start.clone();
        let mut points = vec![0u32; segment.len()];
        for (i, &s) in segment.iter().enumerate() {
            points[next[s as usize]] = i as u32;
            next[s as usize] += 1;
        }
        Self { start, points }
    }

    /// Consecutive cluster ranges of about `rows` points each.
    fn blocks(&self, rows: usize) -> Vec<std::ops::Range<usize>> {
        let clusters = self.start.len() - 1;
        let mut blocks = Vec::new();
        let mut first = 0;
        for j in 0..clusters {
            if self.start[j + 1] - self.start[first] >= rows || j + 1 == clusters {
                blocks.push(first..j + 1);
                first = j + 1;
            }
        }
        blocks
    }
}

impl FoldedFpn {
    /// The network's M proposals (keypoint, sigma) for each prepared cloud, on all rayon threads.
    /// Gives burn's `Fpn::forward` values up to float rounding (tests hold it to 1e-4).
    pub fn forward(&self, clouds: &[&PreparedCloud]) -> Vec<Vec<Keypoint>> {
        let m = self.config.nodes;
        let rows = clouds.len() * m;
        let orders: Vec<ClusterOrder> = clouds
            .par_iter()
            .map(|c| ClusterOrder::new(&c.segment, m))
            .collect();
        let tasks: Vec<(usize, std::ops::Range<usize>)> = orders
            .iter()
            .enumerate()
            .flat_map(|(b, o)| o.blocks(POINT_BLOCK).into_iter().map(move |r| (b, r)))
            .collect();
        let p2 = self.pointnet2_rest.out_width(self.pointnet2_point.d_out);
        let pooled: Vec<(usize, usize, Vec<f32>)> = tasks
            .par_iter()
            .map(|(b, range)| {
                let g = SCRATCH.with_borrow_mut(|s| {
                    self.point_block(clouds[*b], &orders[*b], range.clone(), s)
                });
                (*b, range.start, g)
            })
            .collect();
        let mut global = vec![0.0f32; rows * p2];
        for (b, first, g) in pooled {
            let at = (b * m + first) * p2;
            global[at..at + g.len()].copy_from_slice(&g);
        }

        // The node's own half of the first kNN layer, once per node.
        let c0 = self.knn1_feature.d_out;
        let mut node_part = vec![0.0f32; rows * c0];
        node_part
            .par_chunks_mut(NODE_BLOCK * c0)
            .zip(global.par_chunks(NODE_BLOCK * p2))
            .for_each(|(out, g)| {
                let f = &self.knn1_feature;
                f.product(g, g.len() / p2, out);
                bias_act(out, &f.bias, false);
            });

        let k2 = self.knn2_rest.out_width(self.knn2_own.d_out);
        let mut aggregated = vec![0.0f32; rows * k2];
        aggregated
            .par_chunks_mut(NODE_BLOCK * k2)
            .enumerate()
            .for_each(|(block, out)| {
                let first = block * NODE_BLOCK;
                SCRATCH.with_borrow_mut(|s| {
                    self.node_block(clouds, first, out.len() / k2, &node_part, s, out)
                });
            });

        let mut proposals = vec![
            Keypoint {
                position: [0.0; 3],
                sigma: 0.0
            };
            rows
        ];
        proposals
            .par_chunks_mut(NODE_BLOCK)
            .enumerate()
            .for_each(|(block, out)| {
                SCRATCH.with_borrow_mut(|s| {
                    let first = block * NODE_BLOCK;
                    let n = out.len();
                    s.input.clear();
                    for r in first..first + n {
                        s.input.extend_from_slice(&global[r * p2..(r + 1) * p2]);
                        s.input.extend_from_slice(&aggregated[r * k2..(r + 1) * k2]);
                    }
                    let head = run(&self.head, &s.input, p2 + k2, n, &mut s.first);
                    for (i, kp) in out.iter_mut().enumerate() {
                        let r = first + i;
                        let mean = clouds[r / m].means[r % m];
                        let o = &head[i * 4..i * 4 + 4];
                        kp.position = [o[0] + mean[0], o[1] + mean[1], o[2] + mean[2]];
                        kp.sigma = softplus(o[3]) + SIGMA_FLOOR;
                    }
                })
            });
        let mut proposals = proposals.into_iter();
        clouds
            .iter()
            .map(|_| proposals.by_ref().take(m).collect())
            .collect()
    }

    /// Both PointNets over the clusters `range` of one cloud; returns their pooled features
    /// (`range.len()` rows of the second PointNet's width, zero for an empty cluster).
    fn point_block(
        &self,
        cloud: &PreparedCloud,
        order: &ClusterOrder,
        range: std::ops::Range<usize>,
        s: &mut Scratch,
    ) -> Vec<f32> {
        let members = &order.points[order.start[range.start]..order.start[range.end]];
        let rows = members.len();
        s.input.clear();
        for &i in members {
            let i = i as usize;
            s.input.extend_from_slice(&cloud.features[i * 7..i * 7 + 7]);
        }
        let h1 = run(&self.pointnet1, &s.input, 7, rows, &mut s.first);
        let p1 = h1.len() / rows.max(1);
        cluster_max(h1, p1, order, range.clone(), &mut s.pooled);
        // Second PointNet's first layer on [point; pooled]: the pooled half once a cluster.
        self.pointnet2_pool
            .apply(&s.pooled, range.len(), &mut s.max_part);
        let w = self.pointnet2_point.d_out;
        s.max.resize(rows * w, 0.0);
        self.pointnet2_point.product(h1, rows, &mut s.max);
        let base = order.start[range.start];
        for (local, j) in range.clone().enumerate() {
            let cluster = &s.max_part[local * w..(local + 1) * w];
            let rows = &mut s.max[(order.start[j] - base) * w..(order.start[j + 1] - base) * w];
            bias_act(rows, cluster, self.pointnet2_relu);
        }
        let h2 = run(&self.pointnet2_rest, &s.max, w, rows, &mut s.second);
        let p2 = self.pointnet2_rest.out_width(w);
        let mut g = Vec::with_capacity(range.len() * p2);
        cluster_max(h2, p2, order, range, &mut g);
        g
    }

    /// The kNN stage for `n` nodes from global row `first`: writes each node's aggregated
    /// features (`n` rows of the last kNN width) into `out`.
    fn node_block(
        &self,
        clouds: &[&PreparedCloud],
        first: usize,
        n: usize,
        node_part: &[f32],
        s: &mut Scratch,
        out: &mut [f32],
    ) {
        let m = self.config.nodes;
        let k = self.config.knn;
        let c0 = self.knn1_feature.d_out;
        let w_off = &self.knn1_offset.weight;
        // First layer: the node's precomputed half plus the offset half, per neighbour.
        let rows = n * k;
        let mut input_rows = grown(&mut s.neighbour_rows, rows * c0).chunks_exact_mut(c0);
        for r in first..first + n {
            let cloud = clouds[r / m];
            let base = r - r % m;
            let own = cloud.means[r % m];
            for &nb in &cloud.neighbors[(r % m) * k..(r % m + 1) * k] {
                let q = cloud.means[nb as usize];
                let d = [q[0] - own[0], q[1] - own[1], q[2] - own[2]];
                let at = (base + nb as usize) * c0;
                let row = input_rows.next().expect("a row per neighbour");
                add_offset(row, &node_part[at..at + c0], d, w_off, self.knn1_relu);
            }
        }
        let f = run(&self.knn1_rest, &s.neighbour_rows, c0, rows, &mut s.first);
        let c1 = self.knn2_own.d_in;
        max_over_groups(f, k, c1, &mut s.max);
        self.knn2_max.apply(&s.max, n, &mut s.max_part);
        // After the max: each neighbour's own half plus the node's max half, once per node.
        let w = self.knn2_own.d_out;
        s.pooled.resize(rows * w, 0.0);
        self.knn2_own.product(f, rows, &mut s.pooled);
        for (i, group) in s.pooled.chunks_exact_mut(k * w).enumerate() {
            bias_act(group, &s.max_part[i * w..(i + 1) * w], self.knn2_relu);
        }
        let h = run(&self.knn2_rest, &s.pooled, w, rows, &mut s.second);
        let k2 = h.len() / rows;
        max_over_groups(h, k, k2, &mut s.max);
        out.copy_from_slice(&s.max);
    }
}

/// One neighbour's row of the first kNN layer: the node's precomputed half `own` plus the
/// offset half `d W_offset`, written in one pass (a copy, then an add, cost a pass more).
#[multiversion::multiversion(targets("x86_64+avx512f+avx512vl+avx2+fma", "x86_64+avx2+fma"))]
fn add_offset(row: &mut [f32], own: &[f32], d: [f32; 3], w_off: &[f32], relu: bool) {
    let c0 = row.len();
    let (wx, rest) = w_off.split_at(c0);
    let (wy, wz) = rest.split_at(c0);
    for ((((v, o), x), y), z) in row.iter_mut().zip(own).zip(wx).zip(wy).zip(&wz[..c0]) {
        *v = *o + (d[0] * x + d[1] * y + d[2] * z);
        if relu {
            *v = v.max(0.0);
        }
    }
}

/// Runs a chain on `rows` rows of `width` channels and borrows its result (the input itself
/// when the chain is empty).
fn run<'a>(
    chain: &DenseChain,
    input: &'a [f32],
    width: usize,
    rows: usize,
    scratch: &'a mut [Vec<f32>; 2],
) -> &'a [f32] {
    let n = rows * chain.out_width(width);
    match chain.run(input, rows, scratch) {
        Some(i) => &scratch[i][..n],
        None => &input[..n],
    }
}

/// Max over each cluster's rows of `x` (rows in cluster order from `range.start`), zero for
/// an empty cluster as in burn's `segment_max`.
#[multiversion::multiversion(targets("x86_64+avx512f+avx512vl+avx2+fma", "x86_64+avx2+fma"))]
fn cluster_max(
    x: &[f32],
    c: usize,
    order: &ClusterOrder,
    range: std::ops::Range<usize>,
    out: &mut Vec<f32>,
) {
    out.clear();
    let base = order.start[range.start];
    for j in range {
        let (lo, hi) = (order.start[j] - base, order.start[j + 1] - base);
        if lo == hi {
            out.extend(std::iter::repeat_n(0.0, c));
            continue;
        }
        let start = out.len();
        out.extend_from_slice(&x[lo * c..(lo + 1) * c]);
        for row in x[(lo + 1) * c..hi * c].chunks_exact(c) {
            out[start..]
                .iter_mut()
                .zip(row)
                .for_each(|(m, v)| *m = m.max(*v));
        }
    }
}

/// ln(1 + e^x), stable for large |x|.
fn softplus(x: f32) -> f32 {
    x.max(0.0) + (-x.abs()).exp().ln_1p()
}
