use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::neighbours::PointTree;
use super::{CandidateFinder, ClassicalConfig, response_to_sigma};
use crate::cloud::PointCloud;
use crate::detect::{Keypoint, StageTimings};
use crate::preprocess::voxel_downsample;

/// SIFT-3D parameters (PCL SIFTKeypoint); defaults are the paper's.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SiftParams {
    /// Standard deviation of the smallest Gaussian, metres; also the first octave's voxel size.
    pub min_scale: f32,
    pub octaves: usize,
    pub scales_per_octave: usize,
    /// Smallest |DoG| an extremum may have, in the field's unit (metres of height here).
    pub min_contrast: f32,
}

impl Default for SiftParams {
    fn default() -> Self {
        Self {
            min_scale: 0.5,
            octaves: 4,
            scales_per_octave: 8,
            min_contrast: 0.1,
        }
    }
}

/// An octave with fewer points than this ends the pyramid, as in PCL.
const MIN_OCTAVE_POINTS: usize = 25;
/// Size of the neighbourhood an extremum must dominate, as in PCL.
const EXTREMUM_NEIGHBOURS: usize = 25;

/// The scalar field the scale space smooths. PCL reads intensity, or a coordinate for
/// PointXYZ; the reference specialised it to y of its camera-frame clouds, i.e. height, so we
/// use z (up in the Velodyne frame): it is invariant to the evaluation's yaw, and voxel
/// averaging keeps it meaningful where reflectance would be averaged across materials.
fn field(p: &[f32; 3]) -> f32 {
    p[2]
}

/// SIFT-3D keypoints with their |DoG| responses, as PCL's SIFTKeypoint: per octave the cloud
/// is voxel-averaged with leaf = the octave's base scale (cumulatively), the field is smoothed
/// with Gaussians of `scales_per_octave + 3` scales base * 2^((i - 1) / s) (truncated at 3
/// sigma), adjacent scales are differenced, and a point at an inner DoG level is kept when its
/// |DoG| >= min_contrast and it is the minimum (or maximum) of its 25 nearest neighbours at
/// that level, strictly below (above) their extreme at both adjacent levels. A point can be
/// an extremum at several levels; each counts. Returns `(position, |DoG|)`.
pub fn sift_keypoints(points: &[[f32; 3]], params: &SiftParams) -> Vec<([f32; 3], f32)> {
    let mut out = Vec::new();
    if !(params.min_scale.is_finite() && params.min_scale > 0.0) {
        return out;
    }
    let mut cloud = PointCloud::new(points.to_vec());
    let mut scale = params.min_scale;
    for _ in 0..params.octaves {
        cloud = voxel_downsample(&cloud, scale);
        if cloud.len() < MIN_OCTAVE_POINTS {
            break;
        }
        out.extend(octave_extrema(&cloud.points, scale, params));
        scale *= 2.0;
    }
    out
}

fn octave_extrema(points: &[[f32; 3]], base: f32, params: &SiftParams) -> Vec<([f32; 3], f32)> {
    let s = params.scales_per_octave.max(1);
    let scales: Vec<f32> = (0..s + 3)
        .map(|i| base * 2f32.powf((i as f32 - 1.0) / s as f32))
        .collect();
    let levels = scales.len() - 1;
    let tree = PointTree::new(points);
    let max_radius = 3.0 * scales[scales.len() - 1];
    // Row i holds point i's DoG at every level.
    let dog: Vec<f32> = points
        .par_iter()
        .flat_map_iter(|p| {
            let nbrs = tree.within(p, max_radius);
            let mut smoothed = Vec::with_capacity(scales.len());
            for &sigma in &scales {
                let s2 = sigma * sigma;
                let (mut num, mut den) = (0.0f32, 0.0f32);
                // nearest first, so stop at 3 sigma
                for &(j, d2) in nbrs.iter().take_while(|&&(_, d2)| d2 <= 9.0 * s2) {
                    let w = (-0.5 * d2 / s2).exp();
                    num += field(&points[j]) * w;
                    den += w;
                }
                smoothed.push(if den > 0.0 { num / den } else { 0.0 });
            }
            (1..smoothed.len()).map(move |i| smoothed[i] - smoothed[i - 1])
        })
        .collect();
    let at = |i: usize, l: usize| dog[i * levels + l];
    (0..points.len())
        .into_par_iter()
        .flat_map_iter(|i| {
            let nn = tree.nearest(&points[i], EXTREMUM_NEIGHBOURS);
            let mut lo = vec![f32::MAX; levels];
            let mut hi = vec![f32::MIN; levels];
            for &j in &nn {
                let row = &dog[j * levels..(j + 1) * levels];
                for ((lo, hi), &d) in lo.iter_mut().zip(hi.iter_mut()).zip(row) {
                    *lo = lo.min(d);
                    *hi = hi.max(d);
                }
            }
            (1..levels.saturating_sub(1))
                .filter_map(|l| {
                    let v = at(i, l);
                    let extremum = v.abs() >= params.min_contrast
                        && ((v == lo[l] && v < lo[l - 1] && v < lo[l + 1])
                            || (v == hi[l] && v > hi[l - 1] && v > hi[l + 1]));
                    extremum.then(|| (points[i], v.abs()))
                })
                .collect::<Vec<_>>()
        })
        .collect()
}

/// The SIFT-3D baseline detector (`sift3d`).
#[derive(Debug, Clone, Default)]
pub struct Sift3d {
    pub config: ClassicalConfig,
    pub params: SiftParams,
}

impl Sift3d {
    /// Every SIFT keypoint of an already prepared cloud, with its sigma, before selecting k.
    pub fn candidates(&self, points: &[[f32; 3]]) -> Vec<Keypoint> {
        sift_keypoints(points, &self.params)
            .into_iter()
            .map(|(position, r)| Keypoint {
                position,
                sigma: response_to_sigma(r as f64),
            })
            .collect()
    }
}

impl CandidateFinder for Sift3d {
    const NAME: &'static str = "sift3d";

    fn config(&self) -> &ClassicalConfig {
        &self.config
    }

    fn find(&self, points: &[[f32; 3]], _: &mut StageTimings) -> Vec<Keypoint> {
        self.candidates(points)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn flat_ground_has_no_extrema_and_a_post_is_one() {
        let mut pts = Vec::new();
        for i in -20..=20 {
            for j in -20..=20 {
                pts.push([i as f32 * 0.25, j as f32 * 0.25, 0.0]);
            }
        }
        assert!(sift_keypoints(&pts, &SiftParams::default()).is_empty());
        // a 3 m post at the origin raises the smoothed height around it
        for h in 1..=30 {
            pts.push([0.0, 0.0, h as f32 * 0.1]);
        }
        let kps = sift_keypoints(&pts, &SiftParams::default());
        assert!(!kps.is_empty());
        for (p, r) in &kps {
            assert!(p[0].hypot(p[1]) < 1.5, "{p:?}");
            assert!(*r >= 0.1);
        }
    }
}
