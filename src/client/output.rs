//! Result files: one per scan under `--out`, written atomically so that a file that exists is a
//! finished result and a rerun can skip it.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use super::ClientError;
use crate::atomic_file::write_atomic;
use crate::cloud::{self, CloudFormat, PointCloud};
use crate::serve::json;
use crate::serve::proto::DetectResponse;

/// How a result is stored.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, clap::ValueEnum)]
pub enum ResultFormat {
    /// Keypoints, proposal count, timings, model version and server, as JSON.
    #[default]
    Json,
    /// Binary PLY: x, y, z and sigma as the intensity property.
    Ply,
    /// KITTI-style float32 records x, y, z, sigma.
    Bin,
}

impl ResultFormat {
    pub fn extension(self) -> &'static str {
        match self {
            Self::Json => "json",
            Self::Ply => "ply",
            Self::Bin => "bin",
        }
    }
}

/// A JSON result file: the HTTP API's keypoint and timing objects, plus where it came from.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StoredResult {
    pub id: String,
    pub source: String,
    pub server: String,
    pub model_version: String,
    pub proposals: u32,
    /// Server-side seconds by stage.
    pub timings: Option<json::Timings>,
    pub keypoints: Vec<json::KeypointBody>,
}

/// Where the result of scan `name` goes.
pub fn result_path(out: &Path, name: &str, format: ResultFormat) -> PathBuf {
    out.join(format!("{name}.{}", format.extension()))
}

/// Encodes a response in `format`.
pub fn encode(
    response: &DetectResponse,
    source: &Path,
    server: &str,
    format: ResultFormat,
) -> Vec<u8> {
    let points: Vec<[f32; 3]> = response.keypoints.iter().map(|k| [k.x, k.y, k.z]).collect();
    let sigma: Vec<f32> = response.keypoints.iter().map(|k| k.sigma).collect();
    let as_cloud = || PointCloud {
        points: points.clone(),
        intensity: Some(sigma.clone()),
    };
    match format {
        ResultFormat::Json => {
            let stored = StoredResult {
                id: response.id.clone(),
                source: source.display().to_string(),
                server: server.to_string(),
                model_version: response.model_version.clone(),
                proposals: response.proposals,
                timings: response.timings.as_ref().map(|t| json::Timings {
                    queue: t.queue,
                    preprocess: t.preprocess,
                    normals: t.normals,
                    sampling: t.sampling,
                    grouping: t.grouping,
                    network: t.network,
                    select: t.select,
                    describe: t.describe,
                }),
                keypoints: response
                    .keypoints
                    .iter()
                    .map(|k| json::KeypointBody {
                        position: [k.x, k.y, k.z],
                        sigma: k.sigma,
                        descriptor: None,
                    })
                    .collect(),
            };
            let mut v = serde_json::to_vec_pretty(&stored).unwrap_or_default();
            v.push(b'\n');
            v
        }
        ResultFormat::Ply => cloud::to_bytes(&as_cloud(), CloudFormat::Ply),
        ResultFormat::Bin => cloud::to_bytes(&as_cloud(), CloudFormat::KittiBin),
    }
}

/// Writes a result whole (creating its folder), or not at all.
pub fn write_result(path: &Path, bytes: &[u8]) -> Result<(), ClientError> {
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir).map_err(|e| ClientError::io(dir, e))?;
    }
    write_atomic(path, bytes).map_err(|e| ClientError::io(path, e))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::serve::proto::Keypoint;

    fn response() -> DetectResponse {
        DetectResponse {
            id: "00/000001".into(),
            keypoints: vec![
                Keypoint {
                    x: 1.0,
                    y: 2.0,
                    z: 3.0,
                    sigma: 0.25,
                },
                Keypoint {
                    x: -1.0,
                    y: 0.5,
                    z: 0.0,
                    sigma: 0.5,
                },
            ],
            proposals: 9,
            model_version: "1.0.0".into(),
            ..Default::default()
        }
    }

    #[test]
    fn every_format_round_trips_the_keypoints() {
        let dir = tempfile::tempdir().unwrap();
        let r = response();
        let json = encode(&r, Path::new("s.bin"), "127.0.0.1:1", ResultFormat::Json);
        let back: StoredResult = serde_json::from_slice(&json).unwrap();
        assert_eq!(back.id, "00/000001");
        assert_eq!(back.proposals, 9);
        assert_eq!(back.server, "127.0.0.1:1");
        assert_eq!(back.keypoints[1].sigma, 0.5);
        for format in [ResultFormat::Ply, ResultFormat::Bin] {
            let path = result_path(dir.path(), "00/000001", format);
            write_result(&path, &encode(&r, Path::new("s"), "x", format)).unwrap();
            let c = cloud::read(&path).unwrap();
            assert_eq!(c.points, vec![[1.0, 2.0, 3.0], [-1.0, 0.5, 0.0]]);
            assert_eq!(c.intensity, Some(vec![0.25, 0.5]));
        }
        assert_eq!(
            result_path(Path::new("/o"), "00/000001", ResultFormat::Json),
            Path::new("/o/00/000001.json")
        );
    }
}
