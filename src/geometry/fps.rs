use rayon::prelude::*;

use super::dist2;

/// Below this many points the distance update runs on one thread: rayon's split costs more.
const PARALLEL_MIN: usize = 8192;

/// Farthest point sampling: starts at `start`, then repeatedly takes the point farthest from
/// everything taken so far (lowest index on ties). Returns `m` indices; when `m > len` the
/// sequence cycles through the points again so the count is always `m`.
pub fn farthest_point_sampling(points: &[[f32; 3]], m: usize, start: usize) -> Vec<usize> {
    let n = points.len();
    if n == 0 || m == 0 {
        return Vec::new();
    }
    let mut picked = Vec::with_capacity(m);
    let mut nearest = vec![f32::INFINITY; n];
    let mut current = start % n;
    for _ in 0..m.min(n) {
        picked.push(current);
        let c = points[current];
        current = if n >= PARALLEL_MIN {
            nearest
                .par_chunks_mut(2048)
                .zip(points.par_chunks(2048))
                .enumerate()
                .map(|(chunk, (near, pts))| update_chunk(near, pts, &c, chunk * 2048))
                .reduce(|| (usize::MAX, f32::NEG_INFINITY), farther)
                .0
        } else {
            update_chunk(&mut nearest, points, &c, 0).0
        };
    }
    let distinct = picked.len();
    for i in distinct..m {
        picked.push(picked[i % distinct]);
    }
    picked
}

/// Lowers each point's distance-to-set by the new centre and returns the farthest point.
#[inline]
fn update_chunk(near: &mut [f32], pts: &[[f32; 3]], c: &[f32; 3], offset: usize) -> (usize, f32) {
    let mut best = (usize::MAX, f32::NEG_INFINITY);
    for (i, (d, p)) in near.iter_mut().zip(pts).enumerate() {
        let nd = dist2(p, c);
        if nd < *d {
            *d = nd;
        }
        if *d > best.1 {
            best = (offset + i, *d);
        }
    }
    best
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
