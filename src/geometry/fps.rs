use rayon::prelude::*;

/// Below this many points the distance update runs on one thread: rayon's split costs more.
const PARALLEL_MIN: usize = 16_384;
/// Points a parallel task updates.
const CHUNK: usize = 4096;

/// Farthest point sampling: starts at `start`, then repeatedly takes the point farthest from
/// everything taken so far (lowest index on ties). Returns `m` indices; when `m > len` the
/// sequence cycles through the points again so the count is always `m`.
pub fn farthest_point_sampling(points: &[[f32; 3]], m: usize, start: usize) -> Vec<usize> {
    let n = points.len();
    if n == 0 || m == 0 {
        return Vec::new();
    }
    // Coordinates split by axis so the distance update and the argmax vectorise.
    let xs: Vec<f32> = points.iter().map(|p| p[0]).collect();
    let ys: Vec<f32> = points.iter().map(|p| p[1]).collect();
    let zs: Vec<f32> = points.iter().map(|p| p[2]).collect();
    let mut picked = Vec::with_capacity(m);
    let mut nearest = vec![f32::INFINITY; n];
    let mut current = start % n;
    for _ in 0..m.min(n) {
        picked.push(current);
        let c = points[current];
        current = if n >= PARALLEL_MIN {
            nearest
                .par_chunks_mut(CHUNK)
                .enumerate()
                .map(|(chunk, near)| {
                    let at = chunk * CHUNK;
                    let end = at + near.len();
                    let (i, d) = update_chunk(near, &xs[at..end], &ys[at..end], &zs[at..end], &c);
                    (at + i, d)
                })
                .reduce(|| (usize::MAX, f32::NEG_INFINITY), farther)
                .0
        } else {
            update_chunk(&mut nearest, &xs, &ys, &zs, &c).0
        };
    }
    let distinct = picked.len();
    for i in distinct..m {
        picked.push(picked[i % distinct]);
    }
    picked
}

/// Lowers each point's distance-to-set by the new centre and returns the farthest point
/// (first index on ties). Two branch-free passes (update with lane-wise maxima, then the first
/// index at the maximum) so both vectorise; compiled for AVX-512 and AVX2 and picked at run time.
#[multiversion::multiversion(targets("x86_64+avx512f+avx512vl+avx2+fma", "x86_64+avx2+fma"))]
fn update_chunk(
    near: &mut [f32],
    xs: &[f32],
    ys: &[f32],
    zs: &[f32],
    c: &[f32; 3],
) -> (usize, f32) {
    const LANES: usize = 16;
    let n = near.len();
    let (xs, ys, zs) = (&xs[..n], &ys[..n], &zs[..n]);
    let mut lane_max = [f32::NEG_INFINITY; LANES];
    let blocks = n / LANES;
    let (head, tail) = near.split_at_mut(blocks * LANES);
    for (b, nb) in head.chunks_exact_mut(LANES).enumerate() {
        let at = b * LANES;
        let (xb, yb, zb) = (
            &xs[at..at + LANES],
            &ys[at..at + LANES],
            &zs[at..at + LANES],
        );
        for l in 0..LANES {
            let (dx, dy, dz) = (xb[l] - c[0], yb[l] - c[1], zb[l] - c[2]);
            let d = dx * dx + dy * dy + dz * dz;
            let v = if d < nb[l] { d } else { nb[l] };
            nb[l] = v;
            lane_max[l] = if v > lane_max[l] { v } else { lane_max[l] };
        }
    }
    let mut max = lane_max.iter().fold(f32::NEG_INFINITY, |a, &b| a.max(b));
    for (j, v) in tail.iter_mut().enumerate() {
        let i = blocks * LANES + j;
        let (dx, dy, dz) = (xs[i] - c[0], ys[i] - c[1], zs[i] - c[2]);
        *v = v.min(dx * dx + dy * dy + dz * dz);
        max = max.max(*v);
    }
    let at = near.iter().position(|&v| v == max).unwrap_or(usize::MAX);
    (at, max)
}

fn farther(a: (usize, f32), b: (usize, f32)) -> (usize, f32) {
    if b.1 > a.1 || (b.1 == a.1 && b.0 < a.0) {
        b
    } else {
        a
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::dist2;
    use rand::{Rng, SeedableRng};
    use rand_pcg::Pcg64Mcg;

    fn brute_force(points: &[[f32; 3]], m: usize, start: usize) -> Vec<usize> {
        let mut picked = vec![start];
        while picked.len() < m {
            let mut best = (0, -1.0f32);
            for (i, p) in points.iter().enumerate() {
                let d = picked
                    .iter()
                    .map(|&j| dist2(p, &points[j]))
                    .fold(f32::INFINITY, f32::min);
                if d > best.1 {
                    best = (i, d);
                }
            }
            picked.push(best.0);
        }
        picked
    }

    #[test]
    fn matches_brute_force_serial_and_parallel() {
        let mut rng = Pcg64Mcg::seed_from_u64(3);
        for n in [500usize, 20_000] {
            let pts: Vec<[f32; 3]> = (0..n)
                .map(|_| {
                    [
                        rng.random_range(-50.0..50.0),
                        rng.random_range(-50.0..50.0),
                        rng.random_range(-3.0..3.0),
                    ]
                })
                .collect();
            let m = if n > 1000 { 24 } else { 64 };
            assert_eq!(
                farthest_point_sampling(&pts, m, 7),
                brute_force(&pts, m, 7),
                "n={n}"
            );
        }
    }

    #[test]
    fn cycles_when_asking_more_than_there_are() {
        let pts = [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [5.0, 0.0, 0.0]];
        assert_eq!(farthest_point_sampling(&pts, 5, 0), vec![0, 2, 1, 0, 2]);
    }
}
