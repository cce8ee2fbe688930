//! Clouds that exercise every corner of f32 encoding, for the codecs' round-trip tests.

use super::PointCloud;
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64Mcg;

/// Empty, tiny and random clouds, with and without intensity; values span all finite f32
/// exponents, subnormals, -0 and extremes, and intensity includes NaN and infinities.
pub(crate) fn clouds() -> Vec<PointCloud> {
    let mut rng = Pcg64Mcg::seed_from_u64(7);
    let mut finite = move || loop {
        let v = f32::from_bits(rng.random());
        if v.is_finite() {
            break v;
        }
    };
    let special = [
        0.0,
        -0.0,
        0.1,
        1.0 / 3.0,
        -123.456,
        f32::MAX,
        f32::MIN,
        f32::MIN_POSITIVE,
        f32::MIN_POSITIVE / 3.0,
        f32::EPSILON,
    ];
    let mut points: Vec<[f32; 3]> = special
        .chunks(3)
        .map(|c| [c[0], c[c.len() / 2], c[c.len() - 1]])
        .collect();
    points.extend((0..500).map(|_| [finite(), finite(), finite()]));
    let mut intensity: Vec<f32> = (0..points.len()).map(|_| finite()).collect();
    intensity[..4].copy_from_slice(&[f32::NAN, f32::INFINITY, f32::NEG_INFINITY, -0.0]);
    vec![
        PointCloud::new(Vec::new()),
        PointCloud::with_intensity(Vec::new(), Vec::new()).unwrap(),
        PointCloud::new(vec![[1.0, -2.5, 3.25]]),
        PointCloud::new(points.clone()),
        PointCloud::with_intensity(points, intensity).unwrap(),
    ]
}

/// Asserts every coordinate and intensity value (and its presence) matches bit for bit.
pub(crate) fn assert_same_bits(want: &PointCloud, got: &PointCloud) {
    let bits = |c: &PointCloud| {
        let p: Vec<[u32; 3]> = c.points.iter().map(|p| p.map(f32::to_bits)).collect();
        let i: Option<Vec<u32>> = c
            .intensity
            .as_ref()
            .map(|v| v.iter().map(|x| x.to_bits()).collect());
        (p, i)
    };
    assert_eq!(bits(want), bits(got));
}
