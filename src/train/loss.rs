use burn::tensor::{Int, Tensor};

/// Loss terms of one step, as tensors (for backward) and read back for logging.
#[derive(Debug, Clone)]
pub struct LossTerms {
    pub total: Tensor<1>,
    pub chamfer: Tensor<1>,
    pub point_to_point: Tensor<1>,
}

/// Plain L2 distances between every row of `a` [B, M, 3] and of `b` [B, P, 3]: [B, M, P].
pub fn pairwise_distances(a: Tensor<3>, b: Tensor<3>) -> Tensor<3> {
    let [bs, m, _] = a.dims();
    let p = b.dims()[1];
    let diff = a.unsqueeze_dim::<4>(2).expand([bs, m, p, 3])
        - b.unsqueeze_dim::<4>(1).expand([bs, m, p, 3]);
    // The tiny floor keeps sqrt's gradient finite at a zero distance.
    (diff.clone() * diff)
        .sum_dim(3)
        .reshape([bs, m, p])
        .add_scalar(1e-12)
        .sqrt()
}

/// One direction of the probabilistic chamfer loss (paper Eq. 6): for each keypoint i of `q`,
/// its nearest keypoint j of `q2` gives d_ij and sigma_ij = (sigma_i + sigma2_j) / 2, and the term
/// ln(sigma_ij) + d_ij / sigma_ij; the mean over batch and keypoints.
pub fn chamfer_direction(
    q: Tensor<3>,
    sigma: Tensor<2>,
    q2: Tensor<3>,
    sigma2: Tensor<2>,
) -> Tensor<1> {
    let [bs, m, _] = q.dims();
    let d = pairwise_distances(q, q2);
    // argmin on detached distances; gather keeps the gradient to the chosen distance exact
    let nearest: Tensor<3, Int> = d.clone().detach().argmin(2);
    let d_min = d.gather(2, nearest.clone()).reshape([bs, m]);
    let sigma2_nn = sigma2.gather(1, nearest.reshape([bs, m]));
    let s = (sigma + sigma2_nn) / 2.0;
    (s.clone().log() + d_min / s).mean()
}

/// The symmetric probabilistic chamfer loss: both directions' means added.
pub fn probabilistic_chamfer(
    q: Tensor<3>,
    sigma: Tensor<2>,
    q2: Tensor<3>,
    sigma2: Tensor<2>,
) -> Tensor<1> {
    chamfer_direction(q.clone(), sigma.clone(), q2.clone(), sigma2.clone())
        + chamfer_direction(q2, sigma2, q, sigma)
}

/// Point-to-point loss (paper Eq. 7): the mean distance from each keypoint [B, M, 3] to the input
/// point nearest to it, `nearest_points` [B, M, 3] (found on the CPU; constant, so the gradient
/// flows only through the keypoint, which is exact for a piecewise-constant nearest choice).
pub fn point_to_point(q: Tensor<3>, nearest_points: Tensor<3>) -> Tensor<1> {
    let diff = q - nearest_points;
    (diff.clone() * diff)
        .sum_dim(2)
        .add_scalar(1e-12)
        .sqrt()
        .mean()
}

/// One cloud's proposals in its own frame, with the input point nearest to each.
#[derive(Debug, Clone)]
pub struct Proposals {
    /// [B, M, 3]
    pub keypoints: Tensor<3>,
    /// [B, M]
    pub sigmas: Tensor<2>,
    /// [B, M, 3]
    pub nearest_inputs: Tensor<3>,
}

/// L = L_c + lambda (L_p(first) + L_p(second)); the chamfer term compares the first cloud's
/// keypoints with `second_in_first`, the second's keypoints mapped into the first's frame.
pub fn usip_loss(
    first: &Proposals,
    second: &Proposals,
    second_in_first: Tensor<3>,
    lambda: f32,
) -> LossTerms {
    let chamfer = probabilistic_chamfer(
        first.keypoints.clone(),
        first.sigmas.clone(),
        second_in_first,
        second.sigmas.clone(),
    );
    let p2p = point_to_point(first.keypoints.clone(), first.nearest_inputs.clone())
        + point_to_point(second.keypoints.clone(), second.nearest_inputs.clone());
    LossTerms {
        total: chamfer.clone() + p2p.clone().mul_scalar(lambda),
        chamfer,
        point_to_point: p2p,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::{Device, TensorData};

    fn t3(v: &[f32], shape: [usize; 3], device: &Device) -> Tensor<3> {
        Tensor::from_data(TensorData::new(v.to_vec(), shape), device)
    }
    fn t2(v: &[f32], shape: [usize; 2], device: &Device) -> Tensor<2> {
        Tensor::from_data(TensorData::new(v.to_vec(), shape), device)
    }
    fn scalar(t: Tensor<1>) -> f64 {
        t.into_data()
            .convert::<f64>()
            .try_into_vec::<f64>()
            .unwrap()[0]
    }

    /// Two keypoints per cloud, worked by hand.
    #[test]
    fn chamfer_matches_hand_computation() {
        let dev = Device::flex();
        let q = t3(&[0.0, 0.0, 0.0, 10.0, 0.0, 0.0], [1, 2, 3], &dev);
        let q2 = t3(&[3.0, 4.0, 0.0, 10.0, 0.0, 1.0], [1, 2, 3], &dev);
        let s = t2(&[1.0, 2.0], [1, 2], &dev);
        let s2 = t2(&[3.0, 0.5], [1, 2], &dev);
        // q0 -> q2_0 at 5 (q2_1 is ~10.05), sigma (1+3)/2 = 2: ln 2 + 2.5
        // q1 -> q2_1 at 1, sigma (2+0.5)/2 = 1.25: ln 1.25 + 0.8
        let a = ((2f64).ln() + 2.5 + 1.25f64.ln() + 0.8) / 2.0;
        // q2_0 -> q0 at 5 (q1 at sqrt(65)), sigma 2: ln 2 + 2.5; q2_1 -> q1 at 1, sigma 1.25
        let b = a;
        let got = scalar(probabilistic_chamfer(q, s, q2, s2));
        assert!((got - (a + b)).abs() < 1e-5, "{got} vs {}", a + b);
    }

    #[test]
    fn point_to_point_matches_hand_computation() {
        let dev = Device::flex();
        let q = t3(&[1.0, 2.0, 2.0, 0.0, 0.0, 0.0], [1, 2, 3], &dev);
        let near = t3(&[0.0, 0.0, 0.0, 0.0, 0.0, 0.5], [1, 2, 3], &dev);
        assert!((scalar(point_to_point(q, near)) - 1.75).abs() < 1e-5);
    }

    /// For a fixed distance d, ln(s) + d / s is smallest at s = d (the optimum of Eq. 6).
    #[test]
    fn per_pair_term_is_smallest_at_sigma_equal_d() {
        let dev = Device::flex();
        let d = 0.7f32;
        let q = t3(&[0.0, 0.0, 0.0], [1, 1, 3], &dev);
        let q2 = t3(&[d, 0.0, 0.0], [1, 1, 3], &dev);
        let term = |s: f32| {
            scalar(chamfer_direction(
                q.clone(),
                t2(&[s], [1, 1], &dev),
                q2.clone(),
                t2(&[s], [1, 1], &dev),
            ))
        };
        let at = term(d);
        for s in [0.3, 0.5, 0.65, 0.69, 0.71, 0.8, 1.2, 3.0] {
            assert!(term(s) > at, "sigma {s} gave {} <= {at}", term(s));
        }
    }

    /// Autodiff gradients of the whole loss against central finite differences.
    #[test]
    fn gradients_match_finite_differences() {
        let dev = Device::flex().autodiff();
        let qv = vec![0.1f32, 0.2, -0.3, 1.5, -0.4, 0.2, -1.0, 0.7, 0.4];
        let q2v = vec![0.3f32, 0.1, -0.1, 1.2, -0.6, 0.5, -0.8, 1.1, 0.1];
        let sv = vec![0.4f32, 0.9, 0.6];
        let s2v = vec![0.5f32, 0.3, 0.8];
        let nv = vec![0.0f32, 0.0, 0.0, 1.0, -0.5, 0.0, -1.0, 1.0, 0.0];
        let props = |q: Tensor<3>, s: Tensor<2>| Proposals {
            keypoints: q,
            sigmas: s,
            nearest_inputs: t3(&nv, [1, 3, 3], &dev),
        };
        let total_of = |q: Tensor<3>, s: Tensor<2>| {
            let second = props(t3(&q2v, [1, 3, 3], &dev), t2(&s2v, [1, 3], &dev));
            let q2 = second.keypoints.clone();
            usip_loss(&props(q, s), &second, q2, 0.5).total
        };
        let loss = |qv: &[f32], sv: &[f32]| total_of(t3(qv, [1, 3, 3], &dev), t2(sv, [1, 3], &dev));
        let q = t3(&qv, [1, 3, 3], &dev).require_grad();
        let s = t2(&sv, [1, 3], &dev).require_grad();
        let total = total_of(q.clone(), s.clone());
        let grads = total.backward();
        let gq: Vec<f32> = q
            .grad(&grads)
            .unwrap()
            .into_data()
            .convert::<f32>()
            .try_into_vec()
            .unwrap();
        let gs: Vec<f32> = s
            .grad(&grads)
            .unwrap()
            .into_data()
            .convert::<f32>()
            .try_into_vec()
            .unwrap();
        let h = 1e-3f32;
        for i in 0..qv.len() {
            let (mut a, mut b) = (qv.clone(), qv.clone());
            a[i] += h;
            b[i] -= h;
            let fd = (scalar(loss(&a, &sv)) - scalar(loss(&b, &sv))) / (2.0 * h as f64);
            assert!(
                (fd - gq[i] as f64).abs() < 2e-3,
                "dq[{i}]: fd {fd} vs {}",
                gq[i]
            );
        }
        for i in 0..sv.len() {
            let (mut a, mut b) = (sv.clone(), sv.clone());
            a[i] += h;
            b[i] -= h;
            let fd = (scalar(loss(&qv, &a)) - scalar(loss(&qv, &b))) / (2.0 * h as f64);
            assert!(
                (fd - gs[i] as f64).abs() < 2e-3,
                "ds[{i}]: fd {fd} vs {}",
                gs[i]
            );
        }
    }
}
