use rand::Rng;

use crate::cloud::PointCloud;
use crate::preprocess::{estimate_normals, random_subsample, voxel_downsample};

/// N points with their normals and curvature.
#[derive(Debug, Clone, PartialEq)]
pub struct SampledCloud {
    pub points: Vec<[f32; 3]>,
    pub normals: Vec<[f32; 3]>,
    pub curvature: Vec<f32>,
    /// Points the cloud had after the voxel grid, before subsampling to N.
    pub source_points: usize,
}

/// Voxel-grid average (`voxel` m, 0 = off), random subsample to `n` points (repeating points when
/// short), then PCA normals over `normal_k` neighbours oriented towards the sensor at the origin.
/// Returns the cloud and the seconds spent (sampling, normals).
pub fn sample_cloud(
    cloud: &PointCloud,
    voxel: f32,
    n: usize,
    normal_k: usize,
    rng: &mut impl Rng,
) -> (SampledCloud, [f64; 2]) {
    let t0 = std::time::Instant::now();
    let reduced;
    let source = if voxel > 0.0 {
        reduced = voxel_downsample(cloud, voxel);
        &reduced.points
    } else {
        &cloud.points
    };
    let points: Vec<[f32; 3]> = random_subsample(source.len(), n, rng)
        .into_iter()
        .map(|i| source[i])
        .collect();
    let t1 = std::time::Instant::now();
    let normals = estimate_normals(&points, normal_k, [0.0; 3]);
    let t2 = std::time::Instant::now();
    let sampled = SampledCloud {
        points,
        normals: normals.iter().map(|n| n.normal).collect(),
        curvature: normals.iter().map(|n| n.curvature).collect(),
        source_points: source.len(),
    };
    (sampled, [(t1 - t0).as_secs_f64(), (t2 - t1).as_secs_f64()])
}
