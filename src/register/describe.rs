//! Descriptors at keypoints, taken on the detector's own 0.2 m voxel cloud in the cloud's frame.
//!
//! The network sees only a subsample, so the voxel cloud gets normals of its own: PCA over each
//! voxel point's 9 nearest voxel points (the detector's kd-tree), facing the sensor at the
//! origin. A USIP keypoint is not a cloud point, so its normal is fitted at its position to the
//! voxel points within the descriptor radius (facing the sensor), and its descriptor is taken
//! from those same neighbours ([`super::fpfh::fpfh_at_queries`]); SHOT builds its local frame at
//! the keypoint's position from the same neighbours instead of a normal.

use std::sync::Arc;

use serde::{Deserialize, Serialize};

use super::error::RegisterError;
use super::{fpfh, normals, shot};
use crate::descriptor::LearnedDescriptor;

/// Which descriptor a detection carries.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum DescriptorKind {
    /// Fast Point Feature Histograms (Rusu 2009), 33 bins, as Open3D computes them.
    Fpfh,
    /// Signatures of Histograms of Orientations (Tombari 2010), 352 bins, as PCL computes them.
    Shot,
    /// The model's learned descriptor (docs/descriptor.md), 32 floats, L2-normalised.
    Learned,
}

impl DescriptorKind {
    pub fn dim(self) -> usize {
        match self {
            DescriptorKind::Fpfh => fpfh::FPFH_BINS,
            DescriptorKind::Shot => shot::SHOT_DIM,
            DescriptorKind::Learned => crate::descriptor::DESCRIPTOR_DIM,
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            DescriptorKind::Fpfh => "fpfh",
            DescriptorKind::Shot => "shot",
            DescriptorKind::Learned => "learned",
        }
    }

    /// What a registration describes with when the caller names nothing: the model's learned
    /// descriptor where it ships one (it registers more pairs, in fewer trials, than FPFH:
    /// docs/descriptor.md), FPFH otherwise.
    pub fn registration_default(has_learned: bool) -> Self {
        if has_learned {
            DescriptorKind::Learned
        } else {
            DescriptorKind::Fpfh
        }
    }

    /// The support radius in metres when the caller names none (chosen by measurement on
    /// simulated KITTI-style pairs, docs/registration.md).
    pub fn default_radius(self) -> f32 {
        match self {
            DescriptorKind::Fpfh => DEFAULT_FPFH_RADIUS,
            DescriptorKind::Shot => DEFAULT_SHOT_RADIUS,
            DescriptorKind::Learned => crate::descriptor::DESCRIPTOR_RADIUS,
        }
    }
}

/// FPFH support radius by default, in metres.
pub const DEFAULT_FPFH_RADIUS: f32 = 1.5;
/// SHOT support radius by default, in metres: about 180 neighbours on a 0.2 m voxel cloud's
/// surfaces, inside PCL's usual 50-200 (PCL itself has no default).
pub const DEFAULT_SHOT_RADIUS: f32 = 1.5;
/// Neighbours a histogram takes at most (Open3D's `max_nn`), nearest first: 50 ran 1.5x faster but
/// failed 13.3% of 60 held-out simulated pairs against 8.3% (docs/registration.md).
pub const FPFH_MAX_NN: usize = 100;
/// Largest support radius a request may ask for: beyond it one histogram spans a street.
pub const MAX_RADIUS: f32 = 5.0;
/// Neighbours of a voxel point's own normal.
const SUPPORT_NORMAL_K: usize = 9;

/// One descriptor a keypoint, row-major, `dim` floats a row.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Descriptors {
    pub kind: DescriptorKind,
    pub dim: usize,
    pub radius: f32,
    pub data: Vec<f32>,
}

impl Descriptors {
    pub fn len(&self) -> usize {
        self.data.len().checked_div(self.dim).unwrap_or(0)
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    pub fn row(&self, i: usize) -> &[f32] {
        &self.data[i * self.dim..(i + 1) * self.dim]
    }

    /// The rows as fixed-size arrays, for the matcher.
    pub fn rows<const D: usize>(&self) -> Vec<[f32; D]> {
        assert_eq!(
            self.dim,
            D,
            "{} descriptors are {}-dimensional",
            self.kind.name(),
            self.dim
        );
        self.data
            .chunks_exact(D)
            .map(|r| r.try_into().expect("a row of D"))
            .collect()
    }
}

/// The voxel cloud a detection ran on, with the normals descriptors and ICP need, each
/// computed when first read: the learned descriptor reads those of its clusters' points (about
/// four fifths of a KITTI scan's tree leaves), ICP all of the target's, and a registration's
/// source never needs the rest.
#[derive(Default)]
pub struct SupportCloud {
    pub points: Vec<[f32; 3]>,
    /// The sensor position the normals face, for the keypoints' own normals too.
    pub viewpoint: [f32; 3],
    lazy: LazyNormals,
}

/// The normals computed so far, leaf by leaf of the cloud's tree, and all of them once asked.
#[derive(Default)]
struct LazyNormals {
    tree: std::sync::OnceLock<Option<crate::geometry::KnnLeaves>>,
    partial: std::sync::Mutex<PartialNormals>,
    all: std::sync::OnceLock<Vec<[f32; 3]>>,
}

#[derive(Default)]
struct PartialNormals {
    normals: Vec<crate::preprocess::SurfaceNormal>,
    /// Whether each leaf's normals are in `normals`.
    done: Vec<bool>,
}

impl std::fmt::Debug for SupportCloud {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SupportCloud")
            .field("points", &self.points.len())
            .field("viewpoint", &self.viewpoint)
            .finish_non_exhaustive()
    }
}

impl Clone for SupportCloud {
    /// The points and viewpoint; the clone computes its normals again as they are read.
    fn clone(&self) -> Self {
        Self::new(self.points.clone(), self.viewpoint)
    }
}

impl PartialEq for SupportCloud {
    /// The normals follow from the points and the viewpoint.
    fn eq(&self, other: &Self) -> bool {
        self.points == other.points && self.viewpoint == other.viewpoint
    }
}

impl SupportCloud {
    /// A cloud whose normals (PCA over each point's nearest voxel points, facing the sensor at
    /// `viewpoint`) are computed as they are read.
    pub fn new(points: Vec<[f32; 3]>, viewpoint: [f32; 3]) -> Self {
        Self {
            points,
            viewpoint,
            lazy: LazyNormals::default(),
        }
    }

    fn tree(&self) -> Option<&crate::geometry::KnnLeaves> {
        self.lazy
            .tree
            .get_or_init(|| {
                (!self.points.is_empty()).then(|| crate::geometry::KnnLeaves::new(&self.points))
            })
            .as_ref()
    }

    /// Every point's normal, computed (what is not yet) on the first call.
    pub fn normals(&self) -> &[[f32; 3]] {
        self.lazy.all.get_or_init(|| {
            let Some(tree) = self.tree() else {
                return Vec::new();
            };
            let every: Vec<usize> = (0..tree.leaf_count()).collect();
            self.filled(tree, &every, |p| {
                p.normals.iter().map(|n| n.normal).collect()
            })
        })
    }

    /// The normals, exact at least at `needed` (and at every point of their tree leaves),
    /// zero where not yet computed; one a point.
    pub fn normals_covering(&self, needed: impl IntoIterator<Item = usize>) -> Vec<[f32; 3]> {
        if let Some(all) = self.lazy.all.get() {
            return all.clone();
        }
        let Some(tree) = self.tree() else {
            return Vec::new();
        };
        let mut leaves: Vec<usize> = needed.into_iter().map(|i| tree.leaf_of(i)).collect();
        leaves.sort_unstable();
        leaves.dedup();
        self.filled(tree, &leaves, |p| {
            p.normals
                .iter()
                .enumerate()
                .map(|(i, n)| {
                    if p.done[tree.leaf_of(i)] {
                        n.normal
                    } else {
                        [0.0; 3]
                    }
                })
                .collect()
        })
    }

    /// Computes the normals of `leaves` not yet done, then reads what is computed with `read`,
    /// under the one lock.
    fn filled<R>(
        &self,
        tree: &crate::geometry::KnnLeaves,
        leaves: &[usize],
        read: impl FnOnce(&PartialNormals) -> R,
    ) -> R {
        let mut p = self.lazy.partial.lock().unwrap_or_else(|e| e.into_inner());
        if p.done.is_empty() {
            p.normals = vec![Default::default(); self.points.len()];
            p.done = vec![false; tree.leaf_count()];
        }
        let todo: Vec<usize> = leaves.iter().copied().filter(|&l| !p.done[l]).collect();
        let k = SUPPORT_NORMAL_K.min(self.points.len());
        crate::preprocess::estimate_normals_of_leaves(
            tree,
            k,
            self.viewpoint,
            &todo,
            &mut p.normals,
        );
        for l in todo {
            p.done[l] = true;
        }
        read(&p)
    }
}

/// Descriptors of `kind` at `keypoints` from `support`, within `radius` metres.
pub fn describe(
    support: &SupportCloud,
    keypoints: &[[f32; 3]],
    kind: DescriptorKind,
    radius: f32,
    learned: Option<&LearnedDescriptor>,
) -> Result<Descriptors, RegisterError> {
    check_radius(radius)?;
    let data = match kind {
        DescriptorKind::Fpfh => {
            // one tree for the keypoint normals and the histograms
            let tree = super::neighbours::CloudTree::new(&support.points);
            let viewpoint = support.viewpoint.map(f64::from);
            let normals = normals::normals_at_tree(&tree, keypoints, radius as f64, viewpoint)?;
            fpfh::fpfh_at_queries_tree(
                &tree,
                support.normals(),
                keypoints,
                &normals,
                radius as f64,
                FPFH_MAX_NN,
            )?
            .into_iter()
            .flatten()
            .collect()
        }
        // SHOT's own local frame at the keypoint replaces a keypoint normal.
        DescriptorKind::Shot => {
            shot::shot_at_queries(&support.points, support.normals(), keypoints, radius as f64)?
                .into_iter()
                .flatten()
                .collect()
        }
        DescriptorKind::Learned => {
            let Some(net) = learned else {
                return Err(RegisterError::Mismatch {
                    field: "descriptor",
                    detail: "this model ships no learned descriptor (fpfh and shot are served \
                             by every model)"
                        .into(),
                });
            };
            // the network learned neighbourhoods of one size
            if (radius - net.radius).abs() > 1e-6 {
                return Err(RegisterError::Mismatch {
                    field: "descriptor_radius",
                    detail: format!(
                        "{radius} m, but the learned descriptor was trained at {} m: leave it unset",
                        net.radius
                    ),
                });
            }
            let tree = super::neighbours::CloudTree::new(&support.points);
            // normals only where its clusters read them: a registration's source needs no others
            net.describe_with(
                &tree,
                |members| std::borrow::Cow::Owned(support.normals_covering(members)),
                keypoints,
            )
        }
    };
    Ok(Descriptors {
        kind,
        dim: kind.dim(),
        radius,
        data,
    })
}

/// Fails unless `0 < radius <= MAX_RADIUS`.
pub fn check_radius(radius: f32) -> Result<(), RegisterError> {
    if !(radius.is_finite() && radius > 0.0 && radius <= MAX_RADIUS) {
        return Err(RegisterError::OutOfRange {
            field: "descriptor_radius",
            value: radius as f64,
            limit: "in (0, 5] metres",
        });
    }
    Ok(())
}

/// A detection's support cloud, shared by the answer and the registration that follows it.
pub type SharedSupport = Arc<SupportCloud>;

#[cfg(test)]
mod tests {
    use super::*;

    fn plane_with_box() -> Vec<[f32; 3]> {
        let mut pts = Vec::new();
        for i in 0..60 {
            for j in 0..60 {
                pts.push([i as f32 * 0.2 - 6.0, j as f32 * 0.2 - 6.0, -1.7]);
            }
        }
        for i in 0..10 {
            for j in 0..10 {
                pts.push([1.0, i as f32 * 0.2, j as f32 * 0.2 - 1.7]);
                pts.push([1.0 + i as f32 * 0.2, 0.0, j as f32 * 0.2 - 1.7]);
            }
        }
        pts
    }

    #[test]
    fn descriptors_are_one_row_a_keypoint_and_equal_for_a_keypoint_on_a_cloud_point() {
        let support = SupportCloud::new(plane_with_box(), [0.0; 3]);
        let on = support.points[1800];
        let d = describe(
            &support,
            &[on, [1.05, 0.5, -1.0]],
            DescriptorKind::Fpfh,
            1.0,
            None,
        )
        .unwrap();
        assert_eq!((d.len(), d.dim), (2, 33));
        // Each FPFH is three sub-histograms, each rescaled to 100, plus the own SPFH (100 each).
        for r in 0..2 {
            let sum: f32 = d.row(r).iter().sum();
            assert!((sum - 600.0).abs() < 0.1, "row {r} sums to {sum}");
        }
        // Ground normals face the sensor above them.
        assert!(support.normals()[1800][2] > 0.99);
    }

    #[test]
    fn normals_computed_where_read_are_those_of_the_whole_cloud() {
        let points = plane_with_box();
        let whole: Vec<[f32; 3]> =
            crate::preprocess::estimate_normals(&points, SUPPORT_NORMAL_K, [0.0, 0.0, 1.0])
                .into_iter()
                .map(|n| n.normal)
                .collect();
        let lazy = SupportCloud::new(points.clone(), [0.0, 0.0, 1.0]);
        let needed = [5usize, 1800, 3650, 3799];
        let some = lazy.normals_covering(needed);
        assert_eq!(some.len(), points.len());
        for i in needed {
            assert_eq!(some[i], whole[i], "point {i}");
        }
        // only the leaves of the needed points were computed: most entries are still zero
        let zero = some.iter().filter(|n| **n == [0.0; 3]).count();
        assert!(
            zero > points.len() / 2,
            "{zero} of {} still zero",
            points.len()
        );
        for (i, n) in some.iter().enumerate() {
            assert!(*n == [0.0; 3] || *n == whole[i], "point {i}");
        }
        // completing them gives the whole cloud's, bit for bit; a second ask reads them
        assert_eq!(lazy.normals(), whole.as_slice());
        assert_eq!(lazy.normals_covering([0]), whole);
        assert_eq!(
            SupportCloud::new(points, [0.0, 0.0, 1.0]).normals(),
            whole.as_slice()
        );
        assert!(SupportCloud::new(Vec::new(), [0.0; 3]).normals().is_empty());
    }

    #[test]
    fn a_radius_outside_the_limit_is_refused_naming_the_field() {
        let support = SupportCloud::new(plane_with_box(), [0.0; 3]);
        for r in [0.0, -1.0, 5.5, f32::NAN] {
            let e = describe(&support, &[[0.0; 3]], DescriptorKind::Fpfh, r, None).unwrap_err();
            assert!(e.to_string().contains("descriptor_radius"), "{e}");
        }
    }
}
