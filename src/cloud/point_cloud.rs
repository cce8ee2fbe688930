use super::CloudError;

/// A lidar point cloud: xyz in metres (sensor frame unless stated), with optional per-point intensity.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct PointCloud {
    pub points: Vec<[f32; 3]>,
    /// One value per point when present (KITTI reflectance lies in 0..=1).
    pub intensity: Option<Vec<f32>>,
}

impl PointCloud {
    pub fn new(points: Vec<[f32; 3]>) -> Self {
        Self {
            points,
            intensity: None,
        }
    }

    pub fn with_intensity(points: Vec<[f32; 3]>, intensity: Vec<f32>) -> Result<Self, CloudError> {
        if intensity.len() != points.len() {
            return Err(CloudError::LengthMismatch {
                points: points.len(),
                values: intensity.len(),
            });
        }
        Ok(Self {
            points,
            intensity: Some(intensity),
        })
    }

    pub fn len(&self) -> usize {
        self.points.len()
    }

    pub fn is_empty(&self) -> bool {
        self.points.is_empty()
    }

    /// Fails on the first NaN or infinite coordinate, naming its point index.
    pub fn check_finite(&self) -> Result<(), CloudError> {
        // A branch-free pass a block (it vectorises; the early-exit search did not), then the
        // search for the index only where a block failed.
        let finite = |block: &[f32]| block.iter().fold(true, |ok, c| ok & c.is_finite());
        if self.points.as_flattened().chunks(1024).all(finite) {
            return Ok(());
        }
        match self
            .points
            .iter()
            .position(|p| !p.iter().all(|c| c.is_finite()))
        {
            Some(index) => Err(CloudError::NonFinite { index }),
            None => Ok(()),
        }
    }

    /// Fails unless `min <= len <= max`.
    pub fn check_size(&self, min: usize, max: usize) -> Result<(), CloudError> {
        let n = self.len();
        if n < min {
            return Err(CloudError::TooFewPoints { got: n, min });
        }
        if n > max {
            return Err(CloudError::TooManyPoints { got: n, max });
        }
        Ok(())
    }

    /// Axis-aligned bounds (min, max); None for an empty cloud.
    pub fn bounds(&self) -> Option<([f32; 3], [f32; 3])> {
        let first = *self.points.first()?;
        Some(self.points.iter().fold((first, first), |(lo, hi), p| {
            (
                [lo[0].min(p[0]), lo[1].min(p[1]), lo[2].min(p[2])],
                [hi[0].max(p[0]), hi[1].max(p[1]), hi[2].max(p[2])],
            )
        }))
    }
}
