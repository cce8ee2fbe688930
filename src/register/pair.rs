//! Registration of two detections: their keypoints, descriptors and voxel clouds in, the pose of
//! the source in the target's frame out. Both sides must carry the same descriptor.

use serde::{Deserialize, Serialize};

use super::describe::{Descriptors, SupportCloud};
use super::error::RegisterError;
use super::fpfh::FPFH_BINS;
use super::shot::SHOT_DIM;
use super::{
    ConvergenceRule, IcpOptions, MatchOptions, RansacOptions, RefineClouds, RegisterOptions,
    Registration, register_features,
};
use crate::descriptor::DESCRIPTOR_DIM as LEARNED_DIM;

/// One side of a registration.
#[derive(Debug, Clone, Copy)]
pub struct Side<'a> {
    pub keypoints: &'a [[f32; 3]],
    pub descriptors: &'a Descriptors,
    /// The voxel cloud, for the ICP refinement; without it no refinement runs.
    pub support: Option<&'a SupportCloud>,
}

/// How two detections are registered.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PairSettings {
    pub matching: MatchOptions,
    #[serde(skip)]
    pub ransac: RansacOptions,
    /// Point-to-plane ICP on the voxel clouds after RANSAC.
    pub refine: bool,
    pub icp: IcpOptions,
    pub rule: ConvergenceRule,
    /// Source points ICP uses at most (every n-th voxel point): the target keeps all.
    pub icp_source_points: usize,
}

impl Default for PairSettings {
    fn default() -> Self {
        Self {
            matching: MatchOptions::default(),
            ransac: RansacOptions::default(),
            refine: true,
            icp: IcpOptions::default(),
            rule: ConvergenceRule::default(),
            icp_source_points: 4096,
        }
    }
}

/// The descriptor matches of two sides as (source, target) keypoint indices.
pub fn matches(
    source: &Descriptors,
    target: &Descriptors,
    options: &MatchOptions,
) -> Vec<(usize, usize)> {
    let pairs = match source.dim {
        FPFH_BINS => {
            super::matching::match_descriptors::<FPFH_BINS>(&source.rows(), &target.rows(), options)
        }
        SHOT_DIM => {
            super::matching::match_descriptors::<SHOT_DIM>(&source.rows(), &target.rows(), options)
        }
        LEARNED_DIM => super::matching::match_descriptors::<LEARNED_DIM>(
            &source.rows(),
            &target.rows(),
            options,
        ),
        _ => Vec::new(),
    };
    pairs.into_iter().map(|c| (c.source, c.target)).collect()
}

/// Registers `source` into `target`'s frame.
pub fn register_pair(
    source: Side,
    target: Side,
    settings: &PairSettings,
) -> Result<Registration, RegisterError> {
    if source.descriptors.kind != target.descriptors.kind {
        return Err(RegisterError::Mismatch {
            field: "target.descriptors",
            detail: format!(
                "{} against the source's {}",
                target.descriptors.kind.name(),
                source.descriptors.kind.name()
            ),
        });
    }
    // Every n-th source point: ICP's cost is one nearest-neighbour query a source point.
    let thinned: Option<Vec<[f32; 3]>> = source.support.map(|s| {
        let step = s
            .points
            .len()
            .div_ceil(settings.icp_source_points.max(1))
            .max(1);
        s.points.iter().step_by(step).copied().collect()
    });
    let refine = match (settings.refine, &thinned, target.support) {
        (true, Some(src), Some(tgt)) => Some(RefineClouds {
            source: src,
            target: &tgt.points,
            target_normals: tgt.normals(),
            icp: settings.icp,
        }),
        _ => None,
    };
    let options = RegisterOptions {
        matching: settings.matching,
        ransac: settings.ransac,
        refine,
        rule: settings.rule,
    };
    match source.descriptors.dim {
        FPFH_BINS => register_features::<FPFH_BINS>(
            source.keypoints,
            &source.descriptors.rows(),
            target.keypoints,
            &target.descriptors.rows(),
            &options,
        ),
        SHOT_DIM => register_features::<SHOT_DIM>(
            source.keypoints,
            &source.descriptors.rows(),
            target.keypoints,
            &target.descriptors.rows(),
            &options,
        ),
        LEARNED_DIM => register_features::<LEARNED_DIM>(
            source.keypoints,
            &source.descriptors.rows(),
            target.keypoints,
            &target.descriptors.rows(),
            &options,
        ),
        dim => Err(RegisterError::Mismatch {
            field: "descriptors.dim",
            detail: format!(
                "{dim} is none of FPFH's {FPFH_BINS}, SHOT's {SHOT_DIM} or the learned {LEARNED_DIM}"
            ),
        }),
    }
}
