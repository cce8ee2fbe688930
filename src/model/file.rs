use std::path::{Path, PathBuf};

use burn::module::Module;
use burn::tensor::Device;
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};
use thiserror::Error;

use super::{Fpn, FpnConfig};

pub const MANIFEST_FILE: &str = "manifest.json";
pub const WEIGHTS_FILE: &str = "weights.bpk";
/// Manifest format version this build reads and writes.
pub const MANIFEST_FORMAT: u32 = 1;

/// How a model was made.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct Provenance {
    /// The exact command line that produced the weights.
    pub command: String,
    pub data: String,
    pub data_seed: u64,
    pub steps: u64,
    pub wall_seconds: f64,
    /// Final metrics (loss terms, validation repeatability), free-form.
    pub metrics: serde_json::Value,
    /// How the run's starting point was made, for a chain of fine-tunings.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub lineage: Option<String>,
}

/// The JSON file beside the weights.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ModelManifest {
    pub format: u32,
    pub name: String,
    pub version: String,
    pub config: FpnConfig,
    pub provenance: Provenance,
    /// sha256 of the weights file, hex.
    pub weights_sha256: String,
    /// The learned descriptor shipped beside the detector (`usip train-descriptor`), if any.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub descriptor: Option<crate::descriptor::DescriptorManifest>,
}

/// Why a model could not be loaded or saved.
#[derive(Debug, Error)]
pub enum ModelError {
    #[error("model directory {0} not found (pass --model or set USIP_MODEL)")]
    Missing(PathBuf),
    #[error("cannot read {path}: {reason}")]
    Io { path: PathBuf, reason: String },
    #[error("manifest {path} is not valid: {reason}")]
    Manifest { path: PathBuf, reason: String },
    #[error(
        "weights {path} are corrupt or truncated: sha256 {actual} does not match the manifest's {expected}"
    )]
    Checksum {
        path: PathBuf,
        expected: String,
        actual: String,
    },
    #[error("manifest format {got} is not supported (this build reads {MANIFEST_FORMAT})")]
    Format { got: u32 },
    #[error("invalid configuration in {path}: {reason}")]
    Config { path: PathBuf, reason: String },
    #[error("weights {path} do not fit the configuration {config}: {reason}")]
    Mismatch {
        path: PathBuf,
        config: String,
        reason: String,
    },
}

/// A model directory: `manifest.json` + `weights.bpk`.
#[derive(Debug, Clone)]
pub struct ModelFiles {
    pub dir: PathBuf,
}

impl ModelFiles {
    pub fn new(dir: impl Into<PathBuf>) -> Self {
        Self { dir: dir.into() }
    }

    pub fn manifest_path(&self) -> PathBuf {
        self.dir.join(MANIFEST_FILE)
    }

    pub fn weights_path(&self) -> PathBuf {
        self.dir.join(WEIGHTS_FILE)
    }

    /// Writes weights then the manifest (with their checksum), each through a temporary file so
    /// a crash never leaves a half-written model.
    pub fn save(
        &self,
        fpn: &Fpn,
        name: &str,
        version: &str,
        config: &FpnConfig,
        provenance: Provenance,
    ) -> Result<ModelManifest, ModelError> {
        std::fs::create_dir_all(&self.dir).map_err(|e| io(&self.dir, e))?;
        let bytes = fpn
            .clone()
            .into_record()
            .into_bytes()
            .map_err(|e| ModelError::Io {
                path: self.weights_path(),
                reason: e.to_string(),
            })?;
        let bytes: &[u8] = &bytes;
        write_atomic(&self.weights_path(), bytes)?;
        let manifest = ModelManifest {
            format: MANIFEST_FORMAT,
            name: name.into(),
            version: version.into(),
            config: config.clone(),
            provenance,
            weights_sha256: hex::encode(Sha256::digest(bytes)),
            descriptor: None,
        };
        let json = serde_json::to_vec_pretty(&manifest).expect("manifest serialises");
        write_atomic(&self.manifest_path(), &json)?;
        Ok(manifest)
    }

    pub fn read_manifest(&self) -> Result<ModelManifest, ModelError> {
        if !self.dir.is_dir() {
            return Err(ModelError::Missing(self.dir.clone()));
        }
        let path = self.manifest_path();
        let text = std::fs::read(&path).map_err(|e| io(&path, e))?;
        let manifest: ModelManifest =
            serde_json::from_slice(&text).map_err(|e| ModelError::Manifest {
                path: path.clone(),
                reason: e.to_string(),
            })?;
        if manifest.format != MANIFEST_FORMAT {
            return Err(ModelError::Format {
                got: manifest.format,
            });
        }
        manifest.config.validate().map_err(|e| ModelError::Config {
            path: path.clone(),
            reason: e.to_string(),
        })?;
        Ok(manifest)
    }

    /// Reads and verifies the manifest and weights and builds the network on `device`.
    pub fn load(&self, device: &Device) -> Result<(Fpn, ModelManifest), ModelError> {
        let manifest = self.read_manifest()?;
        let path = self.weights_path();
        let bytes = read_verified(&path, &manifest.weights_sha256)?;
        let mismatch = |reason: String| ModelError::Mismatch {
            path: path.clone(),
            config: manifest.config.name.clone(),
            reason,
        };
        let record =
            burn::store::ModuleRecord::from_bytes(burn::tensor::Bytes::from_bytes_vec(bytes))
                .map_err(|e| mismatch(e.to_string()))?;
        let fpn = Fpn::new(&manifest.config, device)
            .try_load_record(record)
            .map_err(|e| mismatch(e.to_string()))?;
        Ok((fpn, manifest))
    }
}

/// Where the shipped model is looked for, first hit wins: `$USIP_MODEL`; `models/default` next to
/// the executable, or two levels up from it (a cargo `target/<profile>` build); the repository
/// this binary was built from; `/usr/share/usip/models/default` (the container image).
pub fn default_model_dir() -> PathBuf {
    if let Some(p) = std::env::var_os("USIP_MODEL") {
        return PathBuf::from(p);
    }
    let mut candidates = Vec::new();
    if let Ok(exe) = std::env::current_exe()
        && let Some(dir) = exe.parent()
    {
        candidates.push(dir.join("models/default"));
        if let Some(up) = dir.parent().and_then(Path::parent) {
            candidates.push(up.join("models/default"));
        }
    }
    candidates.push(Path::new(env!("CARGO_MANIFEST_DIR")).join("models/default"));
    candidates.push(PathBuf::from("/usr/share/usip/models/default"));
    candidates
        .iter()
        .find(|c| c.join(MANIFEST_FILE).is_file())
        .cloned()
        .unwrap_or_else(|| candidates[candidates.len() - 2].clone())
}

/// A file's bytes, refused unless their SHA-256 is `expected` (hex).
pub fn read_verified(path: &Path, expected: &str) -> Result<Vec<u8>, ModelError> {
    let bytes = std::fs::read(path).map_err(|e| io(path, e))?;
    let actual = hex::encode(Sha256::digest(&bytes));
    if actual != expected {
        return Err(ModelError::Checksum {
            path: path.to_path_buf(),
            expected: expected.to_string(),
            actual,
        });
    }
    Ok(bytes)
}

fn io(path: &Path, e: std::io::Error) -> ModelError {
    ModelError::Io {
        path: path.to_path_buf(),
        reason: e.to_string(),
    }
}

fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), ModelError> {
    crate::atomic_file::write_atomic(path, bytes).map_err(|e| io(path, e))
}
