//! The real USIP network (random weights, tiny shape) behind the server: batched passes give
//! the same keypoints as single passes and as in-process detection.

use std::path::PathBuf;
use std::sync::Arc;

use super::fixture::{cloud, settled_stats};
use crate::cloud::PointCloud;
use crate::detect::{DetectOptions, Detector, UsipDetector};
use crate::model::FpnConfig;
use crate::serve::proto as pb;
use crate::serve::proto::keypoint_detector_client::KeypointDetectorClient;
use crate::serve::wire::{Layout, encode_cloud};
use crate::serve::{ModelInfo, ServeConfig, Server};

fn scans() -> Vec<PointCloud> {
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../shared/data/kitti-real");
    let mut files: Vec<PathBuf> = std::fs::read_dir(&dir)
        .map(|d| d.filter_map(|e| e.ok().map(|e| e.path())).collect())
        .unwrap_or_default();
    files.retain(|p| p.extension().is_some_and(|x| x == "bin"));
    files.sort();
    if files.is_empty() {
        println!(
            "skipping the real KITTI scans: {} is absent; synthetic clouds only",
            dir.display()
        );
    }
    let mut clouds: Vec<PointCloud> = files
        .iter()
        .take(4)
        .map(|p| crate::cloud::read(p).expect("a readable KITTI scan"))
        .collect();
    clouds.extend((0..4).map(|i| cloud(3000, 100 + i)));
    clouds
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn usip_network_batched_equals_single_and_in_process() {
    let detector = Arc::new(UsipDetector::random(FpnConfig::tiny(), 7));
    let info = ModelInfo {
        name: detector.manifest().name.clone(),
        version: detector.manifest().version.clone(),
        config: serde_json::to_value(detector.config()).unwrap(),
        sha256: detector.manifest().weights_sha256.clone(),
        min_points: detector.min_points(),
        max_keypoints: detector.max_keypoints(),
        memory_bytes: 0,
        descriptors: ModelInfo::descriptors_of(detector.as_ref()),
    };
    let mut config = ServeConfig::local();
    config.batching.max_queue_delay_us = 300_000;
    let mut server = Server::start(&config, detector.clone(), info)
        .await
        .unwrap();
    server.wait_ready().await.unwrap();
    let channel = tonic::transport::Channel::from_shared(format!("http://{}", server.grpc_addr))
        .unwrap()
        .connect()
        .await
        .unwrap();
    let client = KeypointDetectorClient::new(channel).max_decoding_message_size(64 << 20);
    let clouds = scans();
    let options = |i: usize| DetectOptions {
        keypoint_count: 16 + i,
        seed: i as u64,
        ..DetectOptions::default()
    };
    let req = |i: usize, c: &PointCloud| pb::DetectRequest {
        id: i.to_string(),
        cloud: Some(pb::Cloud {
            layout: pb::Layout::Xyzi as i32,
            data: encode_cloud(c, Layout::Xyzi).into(),
            ..Default::default()
        }),
        options: Some(pb::DetectOptions {
            keypoint_count: Some(options(i).keypoint_count as u32),
            seed: Some(i as u64),
            ..Default::default()
        }),
        ..Default::default()
    };
    let batched = futures::future::join_all(clouds.iter().enumerate().map(|(i, c)| {
        let mut client = client.clone();
        let r = req(i, c);
        async move { client.detect(r).await.unwrap().into_inner() }
    }))
    .await;
    let stats = settled_stats(&server, 1 + clouds.len() as u64).await;
    assert_eq!(stats.clouds, 1 + clouds.len() as u64, "{stats:?}");
    assert!(stats.passes < 1 + clouds.len() as u64, "{stats:?}");
    for (i, c) in clouds.iter().enumerate() {
        let single = client.clone().detect(req(i, c)).await.unwrap().into_inner();
        let direct = detector.detect(c, &options(i)).unwrap();
        let flat = |r: &pb::DetectResponse| -> Vec<[f32; 4]> {
            r.keypoints
                .iter()
                .map(|k| [k.x, k.y, k.z, k.sigma])
                .collect()
        };
        let direct: Vec<[f32; 4]> = direct
            .points
            .iter()
            .map(|k| [k.position[0], k.position[1], k.position[2], k.sigma])
            .collect();
        assert_eq!(flat(&single).len(), 16 + i);
        // Batching may reorder float sums inside the network: equal to 1e-4 relative.
        for (a, b) in [
            (&flat(&batched[i]), &flat(&single)),
            (&flat(&single), &direct),
        ] {
            assert_eq!(a.len(), b.len(), "cloud {i}");
            for (x, y) in a.iter().zip(b.iter()) {
                for k in 0..4 {
                    assert!(
                        (x[k] - y[k]).abs() <= 1e-4 * (1.0 + y[k].abs()),
                        "cloud {i}: {x:?} vs {y:?}"
                    );
                }
            }
        }
    }
    let report = server.shutdown().await.unwrap();
    assert_eq!(report.left_over, 0);
}
