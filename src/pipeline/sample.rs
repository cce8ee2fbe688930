use rand::Rng;

use crate::cloud::{CloudError, PointCloud};
use crate::preprocess::{
    SurfaceNormal, estimate_normals, random_subsample, voxel_downsample, voxel_downsample_points,
};

/// N points with their normals and curvature.
#[derive(Debug, Clone, PartialEq)]
pub struct SampledCloud {
    pub points: Vec<[f32; 3]>,
    pub normals: Vec<[f32; 3]>,
    pub curvature: Vec<f32>,
    /// Points the cloud had after the voxel grid, before subsampling to N.
    pub source_points: usize,
}

/// Voxel-grid average (`voxel` m, 0 = off), then a random subsample to `n` points (repeating
/// points when short). Returns the points, how many the voxel grid left, and the seconds spent.
pub fn sample_points(
    cloud: &PointCloud,
    voxel: f32,
    n: usize,
    rng: &mut impl Rng,
) -> (Vec<[f32; 3]>, usize, f64) {
    let t0 = std::time::Instant::now();
    let source = voxel_downsample(cloud, voxel).points;
    let points = subsample(&source, n, rng);
    (points, source.len(), t0.elapsed().as_secs_f64())
}

/// The sample of [`sample_points_keeping_voxels`].
pub struct VoxelSample {
    /// The `n` points.
    pub points: Vec<[f32; 3]>,
    /// The whole voxel cloud they were drawn from.
    pub voxels: Vec<[f32; 3]>,
    /// Seconds the grid and the draw took.
    pub seconds: f64,
}

/// [`sample_points`] of a cloud checked for NaN and infinite coordinates within the voxel grid's
/// pass over it, also handing back the whole voxel cloud (descriptors are taken on it).
pub fn sample_points_keeping_voxels(
    cloud: &PointCloud,
    voxel: f32,
    n: usize,
    rng: &mut impl Rng,
) -> Result<VoxelSample, CloudError> {
    let t0 = std::time::Instant::now();
    let voxels = voxel_downsample_points(cloud, voxel)?;
    let points = subsample(&voxels, n, rng);
    Ok(VoxelSample {
        points,
        voxels,
        seconds: t0.elapsed().as_secs_f64(),
    })
}

/// `n` of `source` by [`random_subsample`].
fn subsample(source: &[[f32; 3]], n: usize, rng: &mut impl Rng) -> Vec<[f32; 3]> {
    random_subsample(source.len(), n, rng)
        .into_iter()
        .map(|i| source[i])
        .collect()
}

impl SampledCloud {
    pub fn new(points: Vec<[f32; 3]>, normals: &[SurfaceNormal], source_points: usize) -> Self {
        Self {
            points,
            normals: normals.iter().map(|n| n.normal).collect(),
            curvature: normals.iter().map(|n| n.curvature).collect(),
            source_points,
        }
    }
}

/// [`sample_points`], then PCA normals over `normal_k` neighbours oriented towards the sensor
/// at the origin. Returns the cloud and the seconds spent (sampling, normals).
pub fn sample_cloud(
    cloud: &PointCloud,
    voxel: f32,
    n: usize,
    normal_k: usize,
    rng: &mut impl Rng,
) -> (SampledCloud, [f64; 2]) {
    let (points, source_points, t_sample) = sample_points(cloud, voxel, n, rng);
    let t = std::time::Instant::now();
    let normals = estimate_normals(&points, normal_k, [0.0; 3]);
    let t_normals = t.elapsed().as_secs_f64();
    (
        SampledCloud::new(points, &normals, source_points),
        [t_sample, t_normals],
    )
}
