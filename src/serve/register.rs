//! Registration requests on both transports: their options checked against the limits, and
//! the answer built from the registration of two detections.

use serde::{Deserialize, Serialize};

use super::ServeError;
use super::limits::Limits;
use super::model_info::ModelInfo;
use super::proto as pb;
use crate::detect::{DetectOptions, Keypoints};
use crate::register::{
    DescriptorKind, Descriptors, PairSettings, PosePrior, RegisterTimings, Registration, Side,
    register_pair,
};

/// Keypoints a registration takes by default (the shipped model's M).
pub const DEFAULT_REGISTER_KEYPOINTS: usize = 256;

/// A registration's options on the JSON API (the same fields as the protobuf message).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RegisterOptionsBody {
    pub keypoints: Option<usize>,
    pub sigma_threshold: Option<f32>,
    pub nms_radius: Option<f32>,
    pub seed: Option<u64>,
    pub descriptor: Option<DescriptorKind>,
    pub descriptor_radius: Option<f32>,
    /// Where the sensor was in each cloud's frame, for the normals; default the origin.
    pub viewpoint: Option<[f32; 3]>,
    pub inlier_threshold: Option<f32>,
    pub max_iterations: Option<usize>,
    pub confidence: Option<f32>,
    pub mutual: bool,
    pub ratio: Option<f32>,
    /// `icp` (the default with clouds) or `none`.
    pub refine: Option<String>,
    pub yaw_only: bool,
    /// 4x4 row-major source-into-target guess.
    pub prior: Option<[[f64; 4]; 4]>,
    pub prior_max_translation: Option<f32>,
    pub prior_max_rotation_deg: Option<f32>,
}

fn invalid(field: &str, detail: impl Into<String>) -> ServeError {
    ServeError::Malformed {
        field: field.to_string(),
        detail: detail.into(),
    }
}

fn check_range(field: &str, v: f32, lo: f32, hi: f32, open_hi: bool) -> Result<f64, ServeError> {
    let ok = v.is_finite() && v > lo && if open_hi { v < hi } else { v <= hi };
    if !ok {
        let bracket = if open_hi { ")" } else { "]" };
        return Err(invalid(
            field,
            format!("{v} must be in ({lo}, {hi}{bracket}"),
        ));
    }
    Ok(v as f64)
}

impl RegisterOptionsBody {
    pub fn from_proto(o: Option<pb::RegisterOptions>) -> Self {
        let Some(o) = o else {
            return Self::default();
        };
        let d = o.detect.unwrap_or_default();
        Self {
            keypoints: d.keypoint_count.map(|k| k as usize),
            sigma_threshold: d.sigma_threshold,
            nms_radius: d.nms_radius,
            seed: d.seed,
            descriptor: super::request::descriptor_from_proto(d.descriptor()),
            descriptor_radius: d.descriptor_radius,
            viewpoint: d.viewpoint.map(|v| [v.x, v.y, v.z]),
            inlier_threshold: o.inlier_threshold,
            max_iterations: o.max_iterations.map(|m| m as usize),
            confidence: o.confidence,
            mutual: o.mutual,
            ratio: o.ratio,
            refine: match o.refine() {
                pb::Refine::Default => None,
                pb::Refine::None => Some("none".into()),
                pb::Refine::Icp => Some("icp".into()),
            },
            yaw_only: o.yaw_only,
            prior: o.prior.map(|p| {
                let m = &p.matrix;
                std::array::from_fn(|r| {
                    std::array::from_fn(|c| m.get(r * 4 + c).copied().unwrap_or(f64::NAN))
                })
            }),
            prior_max_translation: o.prior_max_translation,
            prior_max_rotation_deg: o.prior_max_rotation_deg,
        }
    }

    /// The detection options of both clouds and the registration settings, each field checked
    /// against its limit; `with_clouds` is false for stored features (no ICP). Without a named
    /// descriptor, `model`'s learned one where it ships one, else FPFH.
    pub fn settings(
        &self,
        limits: &Limits,
        with_clouds: bool,
        model: &ModelInfo,
    ) -> Result<(DetectOptions, PairSettings), ServeError> {
        let d = DetectOptions::default();
        let detect = DetectOptions {
            keypoint_count: self.keypoints.unwrap_or(DEFAULT_REGISTER_KEYPOINTS),
            sigma_threshold: self.sigma_threshold,
            nms_radius: self.nms_radius.unwrap_or(d.nms_radius),
            seed: self.seed.unwrap_or(d.seed),
            descriptor: Some(
                self.descriptor
                    .unwrap_or(DescriptorKind::registration_default(
                        model
                            .descriptors
                            .iter()
                            .any(|d| d == DescriptorKind::Learned.name()),
                    )),
            ),
            descriptor_radius: self.descriptor_radius,
            viewpoint: self.viewpoint,
        };
        let mut s = PairSettings::default();
        if let Some(t) = self.inlier_threshold {
            s.ransac.inlier_threshold =
                check_range("options.inlier_threshold", t, 0.0, 10.0, false)?;
        }
        if let Some(m) = self.max_iterations {
            if m == 0 || m > limits.max_ransac_iterations {
                return Err(invalid(
                    "options.max_iterations",
                    format!(
                        "{m} must be in 1..={} (--max-ransac-iterations)",
                        limits.max_ransac_iterations
                    ),
                ));
            }
            s.ransac.max_iterations = m;
        } else {
            s.ransac.max_iterations = s.ransac.max_iterations.min(limits.max_ransac_iterations);
        }
        if let Some(c) = self.confidence {
            s.ransac.confidence = check_range("options.confidence", c, 0.0, 1.0, true)?;
        }
        s.matching.mutual = self.mutual;
        if let Some(r) = self.ratio {
            check_range("options.ratio", r, 0.0, 1.0, false)?;
            s.matching.ratio = Some(r);
        }
        s.refine = match self.refine.as_deref() {
            None => with_clouds,
            Some("none") => false,
            Some("icp") if with_clouds => true,
            Some("icp") => {
                return Err(invalid(
                    "options.refine",
                    "icp needs the clouds; stored features carry none",
                ));
            }
            Some(other) => {
                return Err(invalid(
                    "options.refine",
                    format!("{other:?} is not a refinement (none or icp)"),
                ));
            }
        };
        s.ransac.yaw_only = self.yaw_only;
        // checked with or without a prior: a bound the caller set is never silently ignored
        let t = self.prior_max_translation.unwrap_or(5.0);
        let r = self.prior_max_rotation_deg.unwrap_or(30.0);
        check_range("options.prior_max_translation", t, 0.0, 1000.0, false)?;
        check_range("options.prior_max_rotation_deg", r, 0.0, 180.0, false)?;
        if let Some(m) = &self.prior {
            let pose = nalgebra::Matrix4::from_fn(|r, c| m[r][c]);
            let rot = pose.fixed_view::<3, 3>(0, 0).into_owned();
            let orthonormal = (rot.transpose() * rot - nalgebra::Matrix3::identity()).norm() < 1e-3
                && (rot.determinant() - 1.0).abs() < 1e-3
                && pose.iter().all(|v| v.is_finite())
                && (pose.row(3) - nalgebra::RowVector4::new(0.0, 0.0, 0.0, 1.0)).norm() < 1e-9;
            if !orthonormal {
                return Err(invalid(
                    "options.prior",
                    "must be a rigid 4x4 pose, row-major: an orthonormal rotation with determinant 1 and a last row 0 0 0 1",
                ));
            }
            s.ransac.prior = Some(PosePrior {
                pose,
                max_translation: t as f64,
                max_rotation: (r as f64).to_radians(),
            });
        }
        Ok((detect, s))
    }
}

/// Registers two detections that carry descriptors (and, from clouds, their voxel clouds).
pub fn register_detections(
    source: &Keypoints,
    target: &Keypoints,
    settings: &PairSettings,
) -> Result<Registration, ServeError> {
    let positions =
        |k: &Keypoints| -> Vec<[f32; 3]> { k.points.iter().map(|p| p.position).collect() };
    let (sp, tp) = (positions(source), positions(target));
    let missing = |field: &str| {
        ServeError::Internal(format!("{field}: the detection carries no descriptors"))
    };
    register_pair(
        Side {
            keypoints: &sp,
            descriptors: source
                .descriptors
                .as_ref()
                .ok_or_else(|| missing("source"))?,
            support: source.support.as_deref(),
        },
        Side {
            keypoints: &tp,
            descriptors: target
                .descriptors
                .as_ref()
                .ok_or_else(|| missing("target"))?,
            support: target.support.as_deref(),
        },
        settings,
    )
    .map_err(|source| ServeError::Register {
        field: "registration".into(),
        source,
    })
}

/// Both clouds of a registration detected in one pass of `engine`'s model (each failure naming
/// its side), then registered off the async threads, the stages recorded in the metrics.
/// Returns the registration and the seconds of the two detections.
pub async fn register_clouds(
    state: &super::state::AppState,
    model: &super::models::ServedModel,
    permit: super::admission::Permit,
    (source, target): (super::engine::Job, super::engine::Job),
    deadline: super::deadline::Deadline,
    settings: PairSettings,
) -> Result<(Registration, Keypoints, Keypoints, f64), ServeError> {
    let t = std::time::Instant::now();
    let mut found = state
        .detect_batch_on(
            &model.engine,
            permit,
            vec![Ok(source), Ok(target)],
            deadline,
        )
        .await?
        .into_iter();
    let (Some(s), Some(tg)) = (found.next(), found.next()) else {
        return Err(ServeError::Internal("two detections expected".into()));
    };
    let s = s.map_err(|e| e.within("source."))?.keypoints;
    let tg = tg.map_err(|e| e.within("target."))?.keypoints;
    let detect_seconds = t.elapsed().as_secs_f64();
    let (r, s, tg) = register_blocking(state, &model.info.name, s, tg, settings).await?;
    Ok((r, s, tg, detect_seconds))
}

/// [`register_detections`] on tokio's blocking pool, its stages recorded in the metrics under
/// the model that detected them.
pub async fn register_blocking(
    state: &super::state::AppState,
    model: &str,
    source: Keypoints,
    target: Keypoints,
    settings: PairSettings,
) -> Result<(Registration, Keypoints, Keypoints), ServeError> {
    let (r, source, target) = tokio::task::spawn_blocking(move || {
        (
            register_detections(&source, &target, &settings),
            source,
            target,
        )
    })
    .await
    .map_err(|e| ServeError::Internal(format!("registration task: {e}")))?;
    let r = r?;
    state.metrics.observe_registration(model, &r.timings);
    Ok((r, source, target))
}

/// Stored features from the protobuf message: keypoints and their descriptor rows.
pub fn features_from_proto(f: Option<pb::Features>, field: &str) -> Result<Keypoints, ServeError> {
    let f = f.ok_or_else(|| invalid(field, "missing"))?;
    let d = f
        .descriptors
        .ok_or_else(|| invalid(&format!("{field}.descriptors"), "missing"))?;
    let kind = match d.kind() {
        pb::Descriptor::Fpfh => DescriptorKind::Fpfh,
        pb::Descriptor::Shot => DescriptorKind::Shot,
        pb::Descriptor::Learned => DescriptorKind::Learned,
        pb::Descriptor::None => {
            return Err(invalid(
                &format!("{field}.descriptors.kind"),
                "must name FPFH, SHOT or LEARNED",
            ));
        }
    };
    let dim = kind.dim();
    if d.dim as usize != dim {
        return Err(invalid(
            &format!("{field}.descriptors.dim"),
            format!("{} for {}, which has {dim}", d.dim, kind.name()),
        ));
    }
    let expected = f.keypoints.len() * dim * 4;
    if d.data.len() != expected {
        return Err(invalid(
            &format!("{field}.descriptors.data"),
            format!(
                "{} bytes, expected {expected} ({} keypoints x {dim} float32)",
                d.data.len(),
                f.keypoints.len()
            ),
        ));
    }
    let data: Vec<f32> = d
        .data
        .chunks_exact(4)
        .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
        .collect();
    if let Some(i) = data.iter().position(|v| !v.is_finite()) {
        return Err(invalid(
            &format!("{field}.descriptors.data"),
            format!("value {i} is not finite"),
        ));
    }
    let points = f
        .keypoints
        .iter()
        .map(|k| crate::detect::Keypoint {
            position: [k.x, k.y, k.z],
            sigma: k.sigma,
        })
        .collect::<Vec<_>>();
    if let Some(i) = points
        .iter()
        .position(|k| !k.position.iter().all(|c| c.is_finite()))
    {
        return Err(invalid(&format!("{field}.keypoints[{i}]"), "not finite"));
    }
    Ok(Keypoints {
        points,
        descriptors: Some(Descriptors {
            kind,
            dim,
            radius: d.radius,
            data,
        }),
        ..Default::default()
    })
}

/// The protobuf answer.
pub fn to_proto(
    id: String,
    r: &Registration,
    detect_seconds: f64,
    describe_seconds: f64,
    counts: (usize, usize),
    model_version: &str,
) -> pb::RegisterResponse {
    pb::RegisterResponse {
        id,
        transform: r.transform.iter().flatten().copied().collect(),
        inliers: r.inliers as u32,
        inlier_ratio: r.inlier_ratio,
        correspondences: r.correspondences as u32,
        iterations: r.iterations as u32,
        fitness: r.fitness,
        rmse: r.rmse,
        information: r.information.iter().flatten().copied().collect(),
        converged: r.converged,
        reason: r.reason.clone(),
        timings: Some(timings_to_proto(
            &r.timings,
            detect_seconds,
            describe_seconds,
        )),
        model_version: model_version.to_string(),
        source_keypoints: counts.0 as u32,
        target_keypoints: counts.1 as u32,
    }
}

fn timings_to_proto(t: &RegisterTimings, detect: f64, describe: f64) -> pb::RegisterTimings {
    pb::RegisterTimings {
        detect,
        describe,
        matching: t.matching,
        ransac: t.ransac,
        refine: t.refine,
    }
}

/// The JSON answer of `POST /v1/register`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RegisterResponseBody {
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub id: Option<String>,
    #[serde(flatten)]
    pub registration: Registration,
    pub source_keypoints: usize,
    pub target_keypoints: usize,
    /// Seconds of both detections (one pass), descriptors included.
    pub detect_seconds: f64,
    pub model_version: String,
    /// Each of `inlier_pairs` as positions, (source keypoint in the source's frame, target
    /// keypoint), so a viewer can draw the matches without detecting again.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub inlier_points: Vec<[[f32; 3]; 2]>,
}

/// The positions of a registration's inlier pairs; a pair whose index is out of range (never
/// from [`register_pair`]) is left out.
pub fn inlier_points(
    r: &Registration,
    source: &Keypoints,
    target: &Keypoints,
) -> Vec<[[f32; 3]; 2]> {
    r.inlier_pairs
        .iter()
        .filter_map(|&[s, t]| {
            Some([
                source.points.get(s)?.position,
                target.points.get(t)?.position,
            ])
        })
        .collect()
}

/// `POST /v1/register` with JSON: two clouds as points, and the options.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RegisterRequestBody {
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub id: Option<String>,
    pub source: super::json::PointsBody,
    pub target: super::json::PointsBody,
    #[serde(default)]
    pub options: RegisterOptionsBody,
    /// The served model that detects both clouds; absent = the default model.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub model: Option<String>,
}

/// How candidates rank: RANSAC inliers of a converged registration, 0 otherwise.
pub fn candidate_score(r: &Registration) -> f64 {
    if r.converged { r.inliers as f64 } else { 0.0 }
}

/// The converged candidate with the highest score (the first among equals).
pub fn best_candidate<'a>(
    results: impl IntoIterator<Item = Option<&'a Registration>>,
) -> Option<usize> {
    let mut best: Option<(usize, f64)> = None;
    for (i, r) in results.into_iter().enumerate() {
        if let Some(r) = r.filter(|r| r.converged) {
            let score = candidate_score(r);
            if best.is_none_or(|(_, b)| score > b) {
                best = Some((i, score));
            }
        }
    }
    best.map(|(i, _)| i)
}

/// What [`register_candidates`] found: the source's detection, and for each candidate its
/// registration (or why it has none) with its keypoint count.
pub struct CandidateOutcomes {
    pub source: Keypoints,
    pub results: Vec<Result<(Registration, usize, f64), ServeError>>,
    pub detect_seconds: f64,
}

/// The source and every candidate detected in one pass of `model`, then the source registered
/// onto each candidate in parallel on the blocking pool; a refused or failed candidate fails alone.
pub async fn register_candidates(
    state: &super::state::AppState,
    model: &super::models::ServedModel,
    permit: super::admission::Permit,
    source: super::engine::Job,
    candidates: Vec<Result<super::engine::Job, ServeError>>,
    deadline: super::deadline::Deadline,
    settings: PairSettings,
) -> Result<CandidateOutcomes, ServeError> {
    use rayon::prelude::*;
    let t = std::time::Instant::now();
    let mut inputs = Vec::with_capacity(candidates.len() + 1);
    inputs.push(Ok(source));
    inputs.extend(candidates);
    let mut found = state
        .detect_batch_on(&model.engine, permit, inputs, deadline)
        .await?
        .into_iter();
    let source = found
        .next()
        .ok_or_else(|| ServeError::Internal("the source's detection is missing".into()))?
        .map_err(|e| e.within("source."))?
        .keypoints;
    let targets: Vec<Result<Keypoints, ServeError>> = found
        .enumerate()
        .map(|(i, d)| {
            d.map(|d| d.keypoints)
                .map_err(|e| e.within(&format!("candidates[{i}].")))
        })
        .collect();
    let detect_seconds = t.elapsed().as_secs_f64();
    let (source, results) = tokio::task::spawn_blocking(move || {
        let results: Vec<_> = targets
            .into_par_iter()
            .map(|t| {
                let t = t?;
                let r = register_detections(&source, &t, &settings)?;
                Ok((r, t.points.len(), t.timings.describe))
            })
            .collect();
        (source, results)
    })
    .await
    .map_err(|e| ServeError::Internal(format!("registration task: {e}")))?;
    for (r, _, _) in results.iter().flatten() {
        state
            .metrics
            .observe_registration(&model.info.name, &r.timings);
    }
    Ok(CandidateOutcomes {
        source,
        results,
        detect_seconds,
    })
}
