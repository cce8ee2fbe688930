use std::sync::Arc;
use std::time::Instant;

use burn::tensor::Device;
use rand::SeedableRng;
use rand_pcg::Pcg64Mcg;
use rayon::prelude::*;

use crate::cloud::PointCloud;
use crate::descriptor::LearnedDescriptor;
use crate::geometry::greedy_nms;
use crate::inference::{FoldedFpn, Matmul};
use crate::model::{
    Fpn, FpnBatch, FpnConfig, ModelError, ModelFiles, ModelManifest, PreparedCloud, Provenance,
};
use crate::pipeline::{SampledCloud, VoxelSample, build_nodes, sample_points_keeping_voxels};
use crate::preprocess::estimate_normals;
use crate::register::describe::{DescriptorKind, SupportCloud, describe};

use super::{
    AUTO_DISTANCE, AUTO_SHARE, DetectError, DetectOptions, Detector, INT8_FILE, Int8Calibration,
    Keypoint, Keypoints, Precision, ProposalShift, StageTimings, calibration_scene, share_within,
};

/// Most points a single cloud may carry into detection (a full KITTI scan holds ~125,000).
pub const DEFAULT_MAX_POINTS: usize = 2_000_000;

/// The USIP network as a [`Detector`].
#[derive(Debug, Clone)]
pub struct UsipDetector {
    fpn: Fpn,
    /// The same weights, BN folded, for the CPU inference path.
    folded: FoldedFpn,
    /// The tiled proposals' difference from the f32 ones on the calibration scene, when
    /// [`Matmul::Auto`] measured it.
    tile_shift: Option<ProposalShift>,
    manifest: ModelManifest,
    device: Device,
    /// The model folder's learned descriptor, when it ships one.
    descriptor: Option<Arc<LearnedDescriptor>>,
    /// How the f32 products run (kept for a return from int8).
    matmul: Matmul,
}

impl UsipDetector {
    /// Loads a model directory onto the default compute device (BURN_DEVICE overrides it).
    pub fn load(dir: &std::path::Path) -> Result<Self, ModelError> {
        Self::load_with(dir, Matmul::Auto)
    }

    /// [`Self::load`] with the matrix products chosen by `matmul` (only auto calibrates).
    pub fn load_with(dir: &std::path::Path, matmul: Matmul) -> Result<Self, ModelError> {
        let device = Device::default();
        let (fpn, manifest) = ModelFiles::new(dir).load(&device)?;
        let descriptor = crate::descriptor::load_descriptor(dir, &manifest)?;
        let mut detector = Self::from_parts_with(fpn, manifest, device, matmul);
        detector.descriptor = descriptor.map(Arc::new);
        Ok(detector)
    }

    /// A randomly initialised network (tests, benchmarks); the seed fixes the weights.
    pub fn random(config: FpnConfig, seed: u64) -> Self {
        Self::random_with(config, seed, Matmul::Auto)
    }

    /// [`Self::random`] with the matrix products chosen by `matmul`.
    pub fn random_with(config: FpnConfig, seed: u64, matmul: Matmul) -> Self {
        let device = Device::default();
        device.seed(seed);
        let fpn = Fpn::new(&config, &device);
        let manifest = ModelManifest {
            format: crate::model::MANIFEST_FORMAT,
            name: format!("random-{}", config.name),
            version: "0.0.0".into(),
            config,
            provenance: Provenance::default(),
            weights_sha256: String::new(),
            descriptor: None,
        };
        Self::from_parts_with(fpn, manifest, device, matmul)
    }

    /// The detector of these weights, its matrix products chosen by [`Matmul::Auto`].
    pub fn from_parts(fpn: Fpn, manifest: ModelManifest, device: Device) -> Self {
        Self::from_parts_with(fpn, manifest, device, Matmul::Auto)
    }

    /// The detector of these weights, its matrix products chosen by `matmul`.
    pub fn from_parts_with(
        fpn: Fpn,
        manifest: ModelManifest,
        device: Device,
        matmul: Matmul,
    ) -> Self {
        let mut detector = Self {
            folded: FoldedFpn::from_fpn(&fpn, &manifest.config),
            tile_shift: None,
            fpn,
            manifest,
            device,
            descriptor: None,
            matmul,
        };
        detector.set_matmul(matmul);
        detector
    }

    /// Chooses how the CPU path computes its matrix products (see [`Matmul`]), in f32.
    pub fn set_matmul(&mut self, matmul: Matmul) {
        self.matmul = matmul;
        // every layer's form is set anew: tiles or f32, whatever ran before
        self.folded.set_tiles(matmul != Matmul::F32);
        self.tile_shift = None;
        if matmul == Matmul::Auto && self.folded.tiled_layers > 0 {
            let shift = self.calibrate_tiles();
            self.tile_shift = Some(shift);
            // NaN (a diverging scene) fails the check too.
            if !shift.within_tile_tolerance() {
                self.folded.set_tiles(false);
            }
        }
    }

    /// The tiled path's proposals against the f32 path's on the calibration scene (infinite
    /// where the scene cannot be detected on, which keeps the model in f32).
    fn calibrate_tiles(&self) -> ProposalShift {
        let Some(prepared) = self.prepared_calibration_scene() else {
            return ProposalShift {
                moved: f32::INFINITY,
                sigma: f32::INFINITY,
            };
        };
        let mut plain = self.folded.clone();
        plain.set_tiles(false);
        ProposalShift::between(
            &self.folded.forward(&[&prepared])[0],
            &plain.forward(&[&prepared])[0],
        )
    }

    /// The calibration scene prepared for this model's network (None where it cannot be
    /// detected on): what the tile and int8 checks compare kernels on.
    fn prepared_calibration_scene(&self) -> Option<PreparedCloud> {
        let config = &self.manifest.config;
        let scene = calibration_scene(config.points.max(4 * config.nodes));
        let options = DetectOptions {
            keypoint_count: config.nodes,
            ..Default::default()
        };
        self.prepare(&scene, &options)
            .ok()
            .map(|(prepared, _)| prepared)
    }

    /// Each layer's input range over the network's f32 forwards on `clouds` (each prepared
    /// with the default options, seed 0): what `usip quantize` records for int8.
    pub fn calibrate_int8(
        &self,
        clouds: &[PointCloud],
    ) -> Result<Vec<Option<(f32, f32)>>, DetectError> {
        let options = DetectOptions {
            keypoint_count: self.manifest.config.nodes,
            ..Default::default()
        };
        let prepared = clouds
            .iter()
            .map(|c| self.prepare(c, &options).map(|p| p.0))
            .collect::<Result<Vec<_>, _>>()?;
        let refs: Vec<&PreparedCloud> = prepared.iter().collect();
        Ok(self.folded.calibrate_int8(|probe| {
            for batch in refs.chunks(4) {
                probe.forward(batch);
            }
        }))
    }

    /// Runs the network at `precision` ([`Precision`]; int8 on the model folder's
    /// `calibration`), and returns, for every precision but f32, the share of the calibration
    /// scene's proposals it keeps within [`AUTO_DISTANCE`] of f32's. [`Precision::Auto`] keeps
    /// int16 only at [`AUTO_SHARE`] or more, and not where AMX tiles already run the network.
    pub fn set_precision(
        &mut self,
        precision: Precision,
        calibration: Option<&Int8Calibration>,
    ) -> Result<Option<f64>, String> {
        let matmul = self.matmul;
        // back to f32 (and its tile choice) only from a quantised form: set_matmul re-measures
        // the tiles
        if self.folded.int8_layers > 0 || self.folded.int16_layers > 0 {
            self.set_matmul(matmul);
        }
        let int16 = |f: &mut FoldedFpn| {
            f.set_int16(true);
            Ok(())
        };
        match precision {
            Precision::F32 => Ok(None),
            // The tiles take the network to about 0.6 of its f32 time, int16 to about 0.8
            // (docs/performance.md): the tiles are kept.
            Precision::Auto if self.folded.tiled_layers > 0 => Ok(None),
            Precision::Int16 => self.quantised_share(int16).map(Some),
            Precision::Auto => {
                let share = self.quantised_share(int16)?;
                if share < AUTO_SHARE {
                    self.set_matmul(matmul);
                }
                Ok(Some(share))
            }
            Precision::Int8 => {
                let Some(calibration) = calibration else {
                    return Err(format!(
                        "int8: the model folder has no {INT8_FILE} (make one with usip quantize)"
                    ));
                };
                if calibration.weights_sha256 != self.manifest.weights_sha256 {
                    return Err(format!(
                        "{INT8_FILE} was calibrated for weights {}, not these ({})",
                        calibration.weights_sha256, self.manifest.weights_sha256
                    ));
                }
                self.quantised_share(|f| f.set_int8(Some(&calibration.ranges)))
                    .map(Some)
            }
        }
    }

    /// Applies `quantise` to the network and returns the share of the calibration scene's
    /// proposals that stay within [`AUTO_DISTANCE`] of f32's (0 where the scene cannot be
    /// detected on). The f32 proposals are taken first, so no copy of the network is kept.
    fn quantised_share(
        &mut self,
        quantise: impl FnOnce(&mut FoldedFpn) -> Result<(), String>,
    ) -> Result<f64, String> {
        let scene = self.prepared_calibration_scene();
        let reference = scene.as_ref().map(|p| self.folded.forward(&[p]));
        quantise(&mut self.folded)?;
        Ok(match (&scene, reference) {
            (Some(prepared), Some(f32_out)) => share_within(
                &self.folded.forward(&[prepared])[0],
                &f32_out[0],
                AUTO_DISTANCE,
            ),
            _ => 0.0,
        })
    }

    /// Layers of the CPU path that run in 16-bit integers (0: none).
    pub fn int16_layers(&self) -> usize {
        self.folded.int16_layers
    }

    /// Layers of the CPU path that run in int8 (0: all f32).
    pub fn int8_layers(&self) -> usize {
        self.folded.int8_layers
    }

    /// What [`Matmul::Auto`] measured on the calibration scene (see [`super::TILE_MOVE`]).
    pub fn tile_shift(&self) -> Option<ProposalShift> {
        self.tile_shift
    }

    /// Layers of the CPU path whose products run on AMX tiles (0: all f32).
    pub fn tiled_layers(&self) -> usize {
        self.folded.tiled_layers
    }

    /// The learned descriptor shipped with the model, if any.
    pub fn learned_descriptor(&self) -> Option<&LearnedDescriptor> {
        self.descriptor.as_deref()
    }

    /// Sets (or removes) the learned descriptor, as `usip train-descriptor` does while training.
    pub fn set_learned_descriptor(&mut self, descriptor: Option<Arc<LearnedDescriptor>>) {
        self.descriptor = descriptor;
    }

    pub fn manifest(&self) -> &ModelManifest {
        &self.manifest
    }

    pub fn config(&self) -> &FpnConfig {
        &self.manifest.config
    }

    /// Fewest raw points a cloud must have: one per node.
    pub fn min_points(&self) -> usize {
        self.manifest.config.nodes
    }

    /// CPU stages for one cloud: validation, sampling, normals, FPS, grouping.
    pub fn prepare(
        &self,
        cloud: &PointCloud,
        options: &DetectOptions,
    ) -> Result<(PreparedCloud, StageTimings), DetectError> {
        self.prepare_keeping_voxels(cloud, options)
            .map(|(prepared, timings, _)| (prepared, timings))
    }

    /// [`Self::prepare`], also handing back the whole voxel cloud.
    pub fn prepare_keeping_voxels(
        &self,
        cloud: &PointCloud,
        options: &DetectOptions,
    ) -> Result<(PreparedCloud, StageTimings, Vec<[f32; 3]>), DetectError> {
        let config = &self.manifest.config;
        options.validate(config.nodes)?;
        cloud.check_size(self.min_points(), DEFAULT_MAX_POINTS)?;
        let mut rng = Pcg64Mcg::seed_from_u64(options.seed);
        // Checks the coordinates are finite as the voxel grid reads them.
        let VoxelSample {
            points,
            voxels,
            seconds: t_sample,
        } = sample_points_keeping_voxels(cloud, config.voxel, config.points, &mut rng)?;
        let source_points = voxels.len();
        if source_points < config.nodes {
            return Err(DetectError::TooFewAfterVoxel {
                got: source_points,
                min: config.nodes,
                voxel: config.voxel,
            });
        }
        // The normals and the nodes both need only the points: they share the cores.
        let ((normals, t_normals), (graph, [t_fps, t_group])) = rayon::join(
            || {
                let t = Instant::now();
                let normals = estimate_normals(
                    &points,
                    config.normal_neighbors,
                    options.viewpoint_or_origin(),
                );
                (normals, t.elapsed().as_secs_f64())
            },
            || build_nodes(&points, config, &mut rng, |_| {}),
        );
        let t = Instant::now();
        let prepared = graph.into_prepared(&SampledCloud::new(points, &normals, source_points));
        let t_group = t_group + t.elapsed().as_secs_f64();
        Ok((
            prepared,
            StageTimings {
                preprocess: t_sample,
                normals: t_normals,
                sampling: t_fps,
                grouping: t_group,
                ..Default::default()
            },
            voxels,
        ))
    }

    /// Network forward over prepared clouds in one batch: per cloud, M (keypoint, sigma).
    /// Runs the folded CPU path; [`Self::propose_reference`] is burn's forward of the same weights.
    pub fn propose(&self, prepared: &[&PreparedCloud]) -> Result<Vec<Vec<Keypoint>>, DetectError> {
        Ok(self.folded.forward(prepared))
    }

    /// The proposals through burn's `Fpn::forward` (the model's reference definition).
    pub fn propose_reference(
        &self,
        prepared: &[&PreparedCloud],
    ) -> Result<Vec<Vec<Keypoint>>, DetectError> {
        let batch = FpnBatch::new(prepared, &self.device);
        let out = self.fpn.forward(&batch);
        let kp = read_f32(out.keypoints)?;
        let sg = read_f32(out.sigmas)?;
        let m = batch.nodes;
        Ok((0..prepared.len())
            .map(|b| {
                (0..m)
                    .map(|j| {
                        let r = b * m + j;
                        Keypoint {
                            position: [kp[3 * r], kp[3 * r + 1], kp[3 * r + 2]],
                            sigma: sg[r],
                        }
                    })
                    .collect()
            })
            .collect())
    }
}

/// One cloud's preparation: the network's input, the stage times, the voxel cloud.
type PrepareResult = Result<(PreparedCloud, StageTimings, Vec<[f32; 3]>), DetectError>;

/// Adds descriptors of `kind` at the keypoints, taken on the voxel cloud `voxels`, and keeps
/// that cloud (with its normals) for a registration's refinement.
pub fn describe_keypoints(
    keypoints: &mut Keypoints,
    voxels: Vec<[f32; 3]>,
    kind: DescriptorKind,
    radius: f32,
    viewpoint: [f32; 3],
    learned: Option<&LearnedDescriptor>,
) -> Result<(), DetectError> {
    let t = Instant::now();
    let support = SupportCloud::new(voxels, viewpoint);
    let at: Vec<[f32; 3]> = keypoints.points.iter().map(|k| k.position).collect();
    let descriptors =
        describe(&support, &at, kind, radius, learned).map_err(DetectError::Describe)?;
    keypoints.descriptors = Some(descriptors);
    keypoints.support = Some(std::sync::Arc::new(support));
    keypoints.timings.describe = t.elapsed().as_secs_f64();
    Ok(())
}

/// Sorts proposals by sigma, then applies the threshold, NMS and the count.
pub fn select_keypoints(mut proposals: Vec<Keypoint>, options: &DetectOptions) -> Vec<Keypoint> {
    proposals.sort_by(|a, b| a.sigma.total_cmp(&b.sigma));
    if let Some(t) = options.sigma_threshold {
        proposals.retain(|k| k.sigma < t);
    }
    let mut kept = greedy_nms(&proposals, options.nms_radius);
    kept.truncate(options.keypoint_count);
    kept
}

fn read_f32(t: burn::tensor::Tensor<2>) -> Result<Vec<f32>, DetectError> {
    t.into_data()
        .convert::<f32>()
        .try_into_vec::<f32>()
        .map_err(|e| DetectError::Inference(format!("{e:?}")))
}

impl Detector for UsipDetector {
    fn name(&self) -> &str {
        "usip"
    }

    fn learned_descriptor(&self) -> Option<&LearnedDescriptor> {
        self.descriptor.as_deref()
    }

    fn max_keypoints(&self) -> usize {
        self.manifest.config.nodes
    }

    fn detect(
        &self,
        cloud: &PointCloud,
        options: &DetectOptions,
    ) -> Result<Keypoints, DetectError> {
        self.detect_batch(&[cloud], std::slice::from_ref(options))
            .pop()
            .expect("one result per cloud")
    }

    fn detect_batch(
        &self,
        clouds: &[&PointCloud],
        options: &[DetectOptions],
    ) -> Vec<Result<Keypoints, DetectError>> {
        let prepared: Vec<PrepareResult> = clouds
            .par_iter()
            .zip(options.par_iter())
            .map(|(c, o)| self.prepare_keeping_voxels(c, o))
            .collect();
        let ok: Vec<&PreparedCloud> = prepared
            .iter()
            .filter_map(|r| r.as_ref().ok().map(|p| &p.0))
            .collect();
        // Every cloud refused: nothing to run, each keeps its own error.
        if ok.is_empty() {
            return prepared
                .into_iter()
                .map(|r| r.map(|_| Keypoints::default()))
                .collect();
        }
        let t0 = Instant::now();
        let proposals = self.propose(&ok);
        let network = t0.elapsed().as_secs_f64();
        let mut proposals = match proposals {
            Ok(p) => p.into_iter(),
            Err(e) => return prepared.iter().map(|_| Err(e.clone())).collect(),
        };
        prepared
            .into_iter()
            .zip(options)
            .map(|(r, o)| {
                let (_, mut timings, voxels) = r?;
                let props = proposals
                    .next()
                    .expect("one proposal set per prepared cloud");
                let t1 = Instant::now();
                let count = props.len();
                let points = select_keypoints(props, o);
                timings.network = network;
                timings.select = t1.elapsed().as_secs_f64();
                let mut keypoints = Keypoints {
                    points,
                    proposals: count,
                    timings,
                    ..Default::default()
                };
                if let Some((kind, radius)) = o.descriptor_settings() {
                    describe_keypoints(
                        &mut keypoints,
                        voxels,
                        kind,
                        radius,
                        o.viewpoint_or_origin(),
                        self.descriptor.as_deref(),
                    )?;
                }
                Ok(keypoints)
            })
            .collect()
    }
}
