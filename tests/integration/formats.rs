//! One scan in every format the transports take gives the keypoints of its KITTI .bin: PCD
//! (binary, binary_compressed), PLY (little- and big-endian) and a ROS PointCloud2 built by the
//! rosbags package, over gRPC (`Cloud.format`) and HTTP (Content-Type); bytes in one format
//! sent as another are refused, naming the format to send.

use std::process::Command;

use usip::cloud::{pcd, ply};
use usip::detect::DetectOptions;
use usip::serve::json::{DetectResponse, PointCloud2Body};
use usip::serve::proto as pb;

use super::checks::{Kp, assert_same, from_json, from_pb};
use super::harness::{ServerProcess, repo};
use super::scans;

fn options() -> DetectOptions {
    DetectOptions {
        keypoint_count: 64,
        ..Default::default()
    }
}

type Client = pb::keypoint_detector_client::KeypointDetectorClient<tonic::transport::Channel>;

async fn grpc(client: &mut Client, cloud: pb::Cloud) -> Result<Vec<Kp>, tonic::Status> {
    let reply = client
        .detect(pb::DetectRequest {
            id: String::new(),
            cloud: Some(cloud),
            options: Some(scans::pb_options(&options())),
            ..Default::default()
        })
        .await?
        .into_inner();
    Ok(from_pb(&reply.keypoints))
}

async fn http(server: &ServerProcess, mime: &str, query: &str, body: Vec<u8>) -> (u16, String) {
    let r = reqwest::Client::new()
        .post(server.http_url(&format!("/v1/detect{query}")))
        .header("content-type", mime)
        .body(body)
        .send()
        .await
        .expect("HTTP request");
    (r.status().as_u16(), r.text().await.unwrap())
}

fn keypoints_of(body: &str) -> Vec<Kp> {
    let d: DetectResponse = serde_json::from_str(body).expect("a detection");
    from_json(&d.keypoints)
}

trait WithLayout {
    fn with_layout(self) -> Self;
}

impl WithLayout for pb::Cloud {
    /// Packed records name their layout: XYZI, a KITTI .bin as is.
    fn with_layout(mut self) -> Self {
        self.layout = pb::Layout::Xyzi as i32;
        self
    }
}

fn file_cloud(format: pb::CloudFormat, data: Vec<u8>) -> pb::Cloud {
    pb::Cloud {
        format: format as i32,
        data: data.into(),
        ..Default::default()
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn every_format_of_a_scan_gives_the_keypoints_of_its_kitti_bin() {
    let seq = scans::kitti().unwrap_or_else(|| scans::simulated(1));
    let scan = &seq.scans[0];
    let server = ServerProcess::start(&[]).await;
    let mut client = server.client().await;
    let want = grpc(
        &mut client,
        file_cloud(pb::CloudFormat::Records, scan.bytes.to_vec()).with_layout(),
    )
    .await
    .expect("the .bin detects");
    let query = "?keypoints=64";

    let files: Vec<(&str, pb::CloudFormat, &str, Vec<u8>)> = vec![
        (
            "PCD binary",
            pb::CloudFormat::Pcd,
            "application/x-pcd",
            pcd::to_bytes(&scan.cloud, pcd::PcdEncoding::Binary),
        ),
        (
            "PCD binary_compressed",
            pb::CloudFormat::Pcd,
            "application/x-pcd",
            pcd::to_bytes(&scan.cloud, pcd::PcdEncoding::BinaryCompressed),
        ),
        (
            "PLY little-endian",
            pb::CloudFormat::Ply,
            "application/x-ply",
            ply::to_bytes(&scan.cloud, ply::PlyEncoding::BinaryLittleEndian),
        ),
        (
            "PLY big-endian",
            pb::CloudFormat::Ply,
            "application/x-ply",
            ply::to_bytes(&scan.cloud, ply::PlyEncoding::BinaryBigEndian),
        ),
        (
            "KITTI bin",
            pb::CloudFormat::KittiBin,
            "application/octet-stream",
            scan.bytes.to_vec(),
        ),
    ];
    for (name, format, mime, bytes) in files {
        let got = grpc(&mut client, file_cloud(format, bytes.clone()))
            .await
            .unwrap_or_else(|e| panic!("{name} over gRPC: {e}"));
        assert_same(&format!("{name} over gRPC"), &got, &want);
        let (status, body) = http(&server, mime, query, bytes).await;
        assert_eq!(status, 200, "{name} over HTTP: {body}");
        assert_same(&format!("{name} over HTTP"), &keypoints_of(&body), &want);
    }

    // A ROS 2 PointCloud2 built by rosbags (through ROS's own CDR serialisation), 32-byte points.
    let Ok(python) = std::env::var("USIP_PYTHON") else {
        return usip::require::skip(
            "rosbags",
            "USIP_PYTHON is not set (pip install -r .ci/requirements.txt)",
        );
    };
    let dir = tempfile::tempdir().unwrap();
    let bin = dir.path().join("scan.bin");
    std::fs::write(&bin, &scan.bytes).unwrap();
    let out = Command::new(&python)
        .arg(repo().join("tests/python/rosbags_pointcloud2.py"))
        .arg(&bin)
        .output()
        .expect("python runs");
    if !out.status.success() {
        let why = String::from_utf8_lossy(&out.stderr);
        return usip::require::skip(
            "rosbags",
            &format!(
                "{python} could not build the message: {}",
                why.lines().last().unwrap_or("")
            ),
        );
    }
    let (status, body) = http(&server, "application/vnd.ros.pointcloud2+json", "", {
        // the script's body with this test's options
        let mut v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
        v["options"] = serde_json::json!({"keypoint_count": 64});
        serde_json::to_vec(&v).unwrap()
    })
    .await;
    assert_eq!(status, 200, "PointCloud2 over HTTP: {body}");
    assert_same("PointCloud2 over HTTP", &keypoints_of(&body), &want);
    let message: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let message: PointCloud2Body = serde_json::from_value(message["cloud"].clone()).unwrap();
    let message = message.decode().unwrap();
    assert_eq!(message.point_step, 32, "padded records");
    let cloud = pb::Cloud {
        format: pb::CloudFormat::Pointcloud2 as i32,
        pointcloud2: Some(pb::PointCloud2 {
            height: message.height,
            width: message.width,
            fields: message
                .fields
                .iter()
                .map(|f| pb::PointField {
                    name: f.name.clone(),
                    offset: f.offset,
                    datatype: f.datatype as u32,
                    count: f.count,
                })
                .collect(),
            is_bigendian: message.is_bigendian,
            point_step: message.point_step,
            row_step: message.row_step,
            data: message.data.clone(),
            is_dense: message.is_dense,
        }),
        ..Default::default()
    };
    let got = grpc(&mut client, cloud)
        .await
        .expect("PointCloud2 over gRPC");
    assert_same("PointCloud2 over gRPC", &got, &want);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_file_sent_as_records_is_refused_naming_its_format() {
    let seq = scans::simulated(1);
    let cloud = &seq.scans[0].cloud;
    let server = ServerProcess::start(&[]).await;
    let mut client = server.client().await;
    let pcd_bytes = pcd::to_bytes(cloud, pcd::PcdEncoding::Binary);
    let (status, body) = http(&server, "application/octet-stream", "", pcd_bytes.clone()).await;
    assert_eq!(status, 400, "{body}");
    assert!(
        body.contains("wrong_format") && body.contains("application/x-pcd"),
        "{body}"
    );
    let records = pb::Cloud {
        layout: pb::Layout::Xyzi as i32,
        data: ply::to_bytes(cloud, ply::PlyEncoding::BinaryLittleEndian).into(),
        ..Default::default()
    };
    let e = grpc(&mut client, records).await.unwrap_err();
    assert_eq!(e.code(), tonic::Code::InvalidArgument);
    assert!(
        e.message().contains("PLY") && e.message().contains("CLOUD_FORMAT_PLY"),
        "{}",
        e.message()
    );
    // a PCD named as PLY fails in the PLY parser, naming it
    let (status, body) = http(&server, "application/x-ply", "", pcd_bytes).await;
    assert_eq!(status, 400, "{body}");
    assert!(body.contains("PLY"), "{body}");
    // a layout means nothing to a file format, and a query means nothing to a JSON body
    let (status, body) = http(&server, "application/x-pcd", "?layout=xyz", vec![]).await;
    assert_eq!(status, 400, "{body}");
    assert!(body.contains("layout"), "{body}");
    let json = serde_json::json!({"points": [[1.0, 2.0, 3.0]]})
        .to_string()
        .into_bytes();
    let (status, body) = http(&server, "application/json", "?keypoints=5", json).await;
    assert_eq!(status, 400, "{body}");
    assert!(body.contains("query") && body.contains("options"), "{body}");
}

/// The bytes of `bytes` (a PCD from `pcd::to_bytes`) with its VIEWPOINT moved to `at`.
fn with_viewpoint(bytes: &[u8], at: &str) -> Vec<u8> {
    let needle = b"VIEWPOINT 0 0 0 1 0 0 0\n";
    let i = bytes
        .windows(needle.len())
        .position(|w| w == needle)
        .expect("the writer's VIEWPOINT line");
    let mut out = bytes[..i].to_vec();
    out.extend_from_slice(format!("VIEWPOINT {at} 1 0 0 0\n").as_bytes());
    out.extend_from_slice(&bytes[i + needle.len()..]);
    out
}

/// Normals face the sensor: a PCD's VIEWPOINT, or the request's viewpoint option, moves it
/// from the origin; both transports, both ways of saying it, give the same keypoints, an
/// explicit option beats the file's header, and a bad viewpoint is refused naming the field.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_viewpoint_of_a_pcd_or_the_request_turns_the_normals() {
    let seq = scans::kitti().unwrap_or_else(|| scans::simulated(1));
    let scan = &seq.scans[0];
    let server = ServerProcess::start(&[]).await;
    let mut client = server.client().await;
    let records = || file_cloud(pb::CloudFormat::Records, scan.bytes.to_vec()).with_layout();
    let at_origin = grpc(&mut client, records())
        .await
        .expect("the .bin detects");
    // below the road: every ground normal turns over
    let (vx, vy, vz) = (0.0f32, 0.0f32, -40.0f32);
    let moved = {
        let mut o = scans::pb_options(&options());
        o.viewpoint = Some(pb::Viewpoint {
            x: vx,
            y: vy,
            z: vz,
        });
        let reply = client
            .detect(pb::DetectRequest {
                id: String::new(),
                cloud: Some(records()),
                options: Some(o),
                ..Default::default()
            })
            .await
            .expect("a viewpoint option detects")
            .into_inner();
        from_pb(&reply.keypoints)
    };
    let differs = moved
        .iter()
        .zip(&at_origin)
        .any(|(a, b)| (0..3).any(|j| (a[j] - b[j]).abs() > 1e-3));
    assert!(differs, "normals turned over yet the same keypoints");

    let pcd_moved = with_viewpoint(
        &pcd::to_bytes(&scan.cloud, pcd::PcdEncoding::Binary),
        &format!("{vx} {vy} {vz}"),
    );
    let got = grpc(
        &mut client,
        file_cloud(pb::CloudFormat::Pcd, pcd_moved.clone()),
    )
    .await
    .expect("the PCD detects");
    assert_same("PCD VIEWPOINT over gRPC", &got, &moved);
    let (status, body) = http(
        &server,
        "application/x-pcd",
        "?keypoints=64",
        pcd_moved.clone(),
    )
    .await;
    assert_eq!(status, 200, "{body}");
    assert_same("PCD VIEWPOINT over HTTP", &keypoints_of(&body), &moved);
    let query = format!("?keypoints=64&viewpoint={vx},{vy},{vz}");
    let (status, body) = http(
        &server,
        "application/octet-stream",
        &query,
        scan.bytes.to_vec(),
    )
    .await;
    assert_eq!(status, 200, "{body}");
    assert_same("viewpoint query over HTTP", &keypoints_of(&body), &moved);
    // the request's own option wins over the file's header
    let (status, body) = http(
        &server,
        "application/x-pcd",
        "?keypoints=64&viewpoint=0,0,0",
        pcd_moved,
    )
    .await;
    assert_eq!(status, 200, "{body}");
    assert_same("option over header", &keypoints_of(&body), &at_origin);

    let (status, body) = http(
        &server,
        "application/octet-stream",
        "?viewpoint=1,2",
        scan.bytes.to_vec(),
    )
    .await;
    assert_eq!(status, 400, "{body}");
    assert!(body.contains("query.viewpoint: expected three"), "{body}");
    let mut o = scans::pb_options(&options());
    o.viewpoint = Some(pb::Viewpoint {
        x: f32::NAN,
        y: 0.0,
        z: 0.0,
    });
    let e = client
        .detect(pb::DetectRequest {
            id: String::new(),
            cloud: Some(records()),
            options: Some(o),
            ..Default::default()
        })
        .await
        .unwrap_err();
    assert_eq!(e.code(), tonic::Code::InvalidArgument, "{e:?}");
    assert_eq!(e.metadata().get("x-usip-error-type").unwrap(), "viewpoint");
    assert!(e.message().contains("viewpoint"), "{e:?}");
}
