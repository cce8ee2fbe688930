use rand::Rng;
use rand::seq::index::sample;

/// Indices of `n` points drawn without replacement from `len`; when `len < n` every point is
/// kept once and the rest are repeats drawn at random, as the reference does.
pub fn random_subsample(len: usize, n: usize, rng: &mut impl Rng) -> Vec<usize> {
    if len == 0 {
        return Vec::new();
    }
    if len >= n {
        let mut idx = sample(rng, len, n).into_vec();
        idx.sort_unstable();
        return idx;
    }
    let mut idx: Vec<usize> = (0..len).collect();
    idx.extend((len..n).map(|_| rng.random_range(0..len)));
    idx
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_pcg::Pcg64Mcg;

    #[test]
    fn distinct_when_enough_and_padded_when_short() {
        let mut rng = Pcg64Mcg::seed_from_u64(1);
        let idx = random_subsample(100, 30, &mut rng);
        let mut d = idx.clone();
        d.dedup();
        assert_eq!(d.len(), 30);
        let idx = random_subsample(10, 25, &mut rng);
        assert_eq!(idx.len(), 25);
        assert_eq!(&idx[..10], &(0..10).collect::<Vec<_>>()[..]);
        assert!(idx.iter().all(|&i| i < 10));
    }

    #[test]
    fn same_seed_same_indices() {
        let a = random_subsample(1000, 100, &mut Pcg64Mcg::seed_from_u64(7));
        let b = random_subsample(1000, 100, &mut Pcg64Mcg::seed_from_u64(7));
        assert_eq!(a, b);
    }
}
