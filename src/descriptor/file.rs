//! The descriptor's weights in a model folder (`descriptor.bpk`), recorded in the model's
//! manifest beside the detector's, which stay byte for byte as they were.

use std::path::Path;

use burn::module::Module;
use burn::tensor::Device;
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

use super::cluster::{CLUSTER_POINTS, POINT_FEATURES};
use super::network::{DescriptorNet, MIX_WIDTHS, POINT_WIDTHS};
use super::{DESCRIPTOR_DIM, LearnedDescriptor};
use crate::model::{
    MANIFEST_FILE, ModelError, ModelFiles, ModelManifest, Provenance, read_verified,
};

pub const DESCRIPTOR_FILE: &str = "descriptor.bpk";

/// The manifest's `descriptor` section.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DescriptorManifest {
    pub file: String,
    pub sha256: String,
    pub dim: usize,
    pub radius: f32,
    pub cluster_points: usize,
    pub point_features: usize,
    pub point_widths: Vec<usize>,
    pub mix_widths: Vec<usize>,
    pub provenance: Provenance,
}

impl DescriptorManifest {
    /// What this build's network is, for a file to be checked against.
    fn expected(radius: f32, sha256: String, provenance: Provenance) -> Self {
        Self {
            file: DESCRIPTOR_FILE.into(),
            sha256,
            dim: DESCRIPTOR_DIM,
            radius,
            cluster_points: CLUSTER_POINTS,
            point_features: POINT_FEATURES,
            point_widths: POINT_WIDTHS.to_vec(),
            mix_widths: MIX_WIDTHS.to_vec(),
            provenance,
        }
    }
}

/// Writes the weights, then the model's manifest with its `descriptor` section, each through a
/// temporary file and a rename.
pub fn save_descriptor(
    model_dir: &Path,
    net: &DescriptorNet,
    radius: f32,
    provenance: Provenance,
) -> Result<ModelManifest, ModelError> {
    let files = ModelFiles::new(model_dir);
    let mut manifest = files.read_manifest()?;
    let path = model_dir.join(DESCRIPTOR_FILE);
    let bytes = net
        .clone()
        .into_record()
        .into_bytes()
        .map_err(|e| io_error(&path, e.to_string()))?;
    let bytes: &[u8] = &bytes;
    crate::atomic_file::write_atomic(&path, bytes).map_err(|e| io_error(&path, e.to_string()))?;
    manifest.descriptor = Some(DescriptorManifest::expected(
        radius,
        hex::encode(Sha256::digest(bytes)),
        provenance,
    ));
    let json = serde_json::to_vec_pretty(&manifest).expect("manifest serialises");
    let mpath = model_dir.join(MANIFEST_FILE);
    crate::atomic_file::write_atomic(&mpath, &json).map_err(|e| io_error(&mpath, e.to_string()))?;
    Ok(manifest)
}

/// The burn network of a model folder's descriptor, checked against its manifest.
pub fn load_descriptor_net(
    model_dir: &Path,
    section: &DescriptorManifest,
    device: &Device,
) -> Result<DescriptorNet, ModelError> {
    let path = model_dir.join(&section.file);
    let expected = DescriptorManifest::expected(
        section.radius,
        section.sha256.clone(),
        section.provenance.clone(),
    );
    if *section != expected {
        return Err(ModelError::Mismatch {
            path,
            config: "descriptor".into(),
            reason: format!(
                "this build runs a {DESCRIPTOR_DIM}-float descriptor of {CLUSTER_POINTS} points, \
                 widths {POINT_WIDTHS:?} / {MIX_WIDTHS:?}"
            ),
        });
    }
    let bytes = read_verified(&path, &section.sha256)?;
    let record = burn::store::ModuleRecord::from_bytes(burn::tensor::Bytes::from_bytes_vec(bytes))
        .map_err(|e| mismatch(&path, e.to_string()))?;
    DescriptorNet::new(device)
        .try_load_record(record)
        .map_err(|e| mismatch(&path, e.to_string()))
}

/// The model folder's learned descriptor for the CPU path, if its manifest names one.
pub fn load_descriptor(
    model_dir: &Path,
    manifest: &ModelManifest,
) -> Result<Option<LearnedDescriptor>, ModelError> {
    let Some(section) = &manifest.descriptor else {
        return Ok(None);
    };
    let net = load_descriptor_net(model_dir, section, &Device::default())?;
    Ok(Some(LearnedDescriptor::from_net(&net, section.radius)))
}

fn io_error(path: &Path, reason: String) -> ModelError {
    ModelError::Io {
        path: path.to_path_buf(),
        reason,
    }
}

fn mismatch(path: &Path, reason: String) -> ModelError {
    ModelError::Mismatch {
        path: path.to_path_buf(),
        config: "descriptor".into(),
        reason,
    }
}
