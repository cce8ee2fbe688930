//! The supplementary's strongly supervised loss (its Eq. for L_dc^s) with the sigma weight:
//! for each anchor keypoint, a positive of the other cloud within rho under the true pose and a
//! negative beyond it, half at random and half the nearest; a hinge on the descriptor distances,
//! each anchor weighted by how stable USIP found it.

use burn::tensor::activation::relu;
use burn::tensor::{Device, Int, Tensor, TensorData};
use kiddo::{ImmutableKdTree, SquaredEuclidean};
use rand::Rng;

/// How triplets are chosen and weighted.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct TripletSettings {
    /// A positive lies within this distance of the anchor under the true pose, in metres.
    pub rho: f32,
    /// A negative lies beyond this distance (at least rho: keypoints between rho and it are
    /// neither, since a 2 m neighbourhood barely changes over a few decimetres).
    pub negative_beyond: f32,
    /// Margin gamma of the hinge on distances between unit descriptors.
    pub margin: f32,
    /// Upper bound xi of sigma: an anchor weighs max(xi - sigma, 0), normalised to mean 1.
    pub xi: f32,
}

/// One anchor with its positive and negative, as rows of the batch's descriptors.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Triplet {
    pub anchor: usize,
    pub positive: usize,
    pub negative: usize,
    pub weight: f32,
}

/// The triplets of one direction of a pair: anchors `a` (already mapped into `b`'s frame) with
/// their sigmas, against keypoints `b`. Row indices are offset by `a_row` and `b_row`.
pub fn select_triplets(
    a_in_b: &[[f32; 3]],
    a_sigma: &[f32],
    b: &[[f32; 3]],
    (a_row, b_row): (usize, usize),
    settings: &TripletSettings,
    rng: &mut impl Rng,
) -> Vec<Triplet> {
    if b.is_empty() {
        return Vec::new();
    }
    let tree: ImmutableKdTree<f32, 3> = ImmutableKdTree::new_from_slice(b).expect("non-empty");
    let d2 = |p: &[f32; 3], q: &[f32; 3]| {
        (p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2) + (p[2] - q[2]).powi(2)
    };
    let beyond2 = settings.negative_beyond.max(settings.rho).powi(2);
    let mut out = Vec::new();
    for (m, q) in a_in_b.iter().enumerate() {
        let near = tree
            .query(q)
            .nearest_one::<SquaredEuclidean<f32>>()
            .execute();
        if near.distance >= settings.rho * settings.rho {
            continue;
        }
        let far: Vec<usize> = (0..b.len()).filter(|&j| d2(q, &b[j]) > beyond2).collect();
        if far.is_empty() {
            continue;
        }
        let negative = if rng.random::<bool>() {
            far[rng.random_range(0..far.len())]
        } else {
            *far.iter()
                .min_by(|&&i, &&j| d2(q, &b[i]).total_cmp(&d2(q, &b[j])))
                .expect("non-empty")
        };
        out.push(Triplet {
            anchor: a_row + m,
            positive: b_row + near.item as usize,
            negative: b_row + negative,
            weight: (settings.xi - a_sigma[m]).max(0.0),
        });
    }
    normalise_weights(&mut out);
    out
}

/// w_m = M w^_m / sum w^: the weights average to one (all zero stays zero).
pub fn normalise_weights(triplets: &mut [Triplet]) {
    let sum: f32 = triplets.iter().map(|t| t.weight).sum();
    if sum > 0.0 {
        let scale = triplets.len() as f32 / sum;
        triplets.iter_mut().for_each(|t| t.weight *= scale);
    }
}

/// The weighted hinge, averaged over the triplets: `[1]`.
pub fn triplet_loss(
    descriptors: Tensor<2>,
    triplets: &[Triplet],
    margin: f32,
    device: &Device,
) -> Tensor<1> {
    let n = triplets.len();
    let index = |f: fn(&Triplet) -> usize| {
        let v: Vec<i64> = triplets.iter().map(|t| f(t) as i64).collect();
        Tensor::<1, Int>::from_data(TensorData::new(v, [n]), device)
    };
    let a = descriptors.clone().select(0, index(|t| t.anchor));
    let p = descriptors.clone().select(0, index(|t| t.positive));
    let q = descriptors.select(0, index(|t| t.negative));
    let dist = |x: Tensor<2>, y: Tensor<2>| {
        (x - y)
            .powi_scalar(2)
            .sum_dim(1)
            .add_scalar(1e-12)
            .sqrt()
            .reshape([n])
    };
    let w: Vec<f32> = triplets.iter().map(|t| t.weight).collect();
    let w = Tensor::<1>::from_data(TensorData::new(w, [n]), device);
    (relu(dist(a.clone(), p) - dist(a, q) + margin) * w).mean()
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_pcg::Pcg64Mcg;

    fn settings() -> TripletSettings {
        TripletSettings {
            rho: 0.5,
            negative_beyond: 1.0,
            margin: 0.2,
            xi: 2.0,
        }
    }

    /// Three descriptors on a line in 2-D, worked by hand.
    #[test]
    fn the_loss_is_the_weighted_hinge_by_hand() {
        let device = Device::default();
        // rows: anchor (0, 0), positive (0.3, 0.4) at 0.5, negative (0.6, 0.8) at 1.0
        let f = Tensor::<2>::from_data(
            TensorData::new(vec![0.0f32, 0.0, 0.3, 0.4, 0.6, 0.8, 1.0, 0.0], [4, 2]),
            &device,
        );
        let t = |negative, weight| Triplet {
            anchor: 0,
            positive: 1,
            negative,
            weight,
        };
        let read = |l: Tensor<1>| {
            l.into_data()
                .convert::<f32>()
                .try_into_vec::<f32>()
                .unwrap()[0]
        };
        // 0.5 - 1.0 + 0.2 < 0: satisfied, no loss
        assert!(read(triplet_loss(f.clone(), &[t(2, 1.0)], 0.2, &device)).abs() < 1e-6);
        // margin 0.7: 0.5 - 1.0 + 0.7 = 0.2
        assert!((read(triplet_loss(f.clone(), &[t(2, 1.0)], 0.7, &device)) - 0.2).abs() < 1e-5);
        // the negative equal to the positive: 0.5 - 0.5 + 0.2 = 0.2, weighted 1.5 and 0.5 with
        // the satisfied one: (1.5 * 0.2 + 0.5 * 0) / 2
        let l = triplet_loss(f, &[t(1, 1.5), t(2, 0.5)], 0.2, &device);
        assert!((read(l) - 0.15).abs() < 1e-5);
    }

    #[test]
    fn triplets_take_positives_within_rho_negatives_beyond_and_weigh_by_sigma() {
        let a = [[0.0, 0.0, 0.0], [10.0, 0.0, 0.0], [20.0, 0.0, 0.0]];
        let sigma = [0.5, 1.5, 0.1];
        // b: 0.3 from a0; 0.8 from a1 (no positive); 0.2 from a2; far ones at 1.2 and 5 from a0
        let b = [
            [0.3, 0.0, 0.0],
            [10.8, 0.0, 0.0],
            [20.2, 0.0, 0.0],
            [0.0, 1.2, 0.0],
            [0.0, 5.0, 0.0],
        ];
        let mut rng = Pcg64Mcg::seed_from_u64(1);
        let mut nearest_negative = 0;
        for _ in 0..50 {
            let t = select_triplets(&a, &sigma, &b, (0, 100), &settings(), &mut rng);
            assert_eq!(t.len(), 2);
            assert_eq!((t[0].anchor, t[0].positive), (0, 100));
            assert_eq!((t[1].anchor, t[1].positive), (2, 102));
            for x in &t {
                let q = a[x.anchor];
                let n = b[x.negative - 100];
                let d = ((q[0] - n[0]).powi(2) + (q[1] - n[1]).powi(2)).sqrt();
                assert!(d > 1.0, "negative {d} m from its anchor");
            }
            nearest_negative += usize::from(t[0].negative == 103);
            // weights (2 - 0.5) and (2 - 0.1), scaled to mean 1
            assert!((t[0].weight - 2.0 * 1.5 / 3.4).abs() < 1e-5);
            assert!((t[1].weight - 2.0 * 1.9 / 3.4).abs() < 1e-5);
        }
        // half the negatives are the nearest beyond the cut (1.2 m), the rest random of three
        assert!((25..=45).contains(&nearest_negative), "{nearest_negative}");
    }
}
