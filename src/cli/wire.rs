//! The client side of the load commands (loadgen, soak, overload): real KITTI scans sent as is
//! over gRPC unary, gRPC streams and HTTP, one request a call, each ending classified.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Duration;

use anyhow::{Context, bail};
use http_body_util::{BodyExt, Full};
use hyper_util::client::legacy::Client;
use hyper_util::client::legacy::connect::HttpConnector;
use hyper_util::rt::TokioExecutor;
use prost::bytes::Bytes;
use tokio::sync::mpsc;
use tokio_stream::wrappers::ReceiverStream;
use tonic::transport::Channel;

use usip::cloud::PointCloud;
use usip::detect::DetectOptions;
use usip::serve::http::DEADLINE_HEADER;
use usip::serve::proto as pb;
use usip::serve::proto::keypoint_detector_client::KeypointDetectorClient;

use super::outcome::Failure;

/// A gRPC client of the detector on one connection.
pub type GrpcClient = KeypointDetectorClient<Channel>;

/// Where the server is and what to ask it.
#[derive(Debug, Clone, clap::Args)]
pub struct WireArgs {
    /// gRPC endpoint of the server.
    #[arg(
        long,
        env = "USIP_LOADGEN_GRPC",
        default_value = "http://127.0.0.1:50051"
    )]
    pub grpc: String,
    /// HTTP base URL of the server.
    #[arg(
        long,
        env = "USIP_LOADGEN_HTTP",
        default_value = "http://127.0.0.1:8080"
    )]
    pub http: String,
    /// Folder of KITTI Velodyne `.bin` scans, sent as is (XYZI).
    #[arg(long, default_value = "../shared/data/kitti-real")]
    pub scans: PathBuf,
    /// Keypoints per scan.
    #[arg(long, default_value_t = 128)]
    pub keypoints: u32,
    /// Seed of the detector's subsampling (the same for every request).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// API key of the server, if it requires one.
    #[arg(long, env = "USIP_API_KEY", hide_env_values = true)]
    pub api_key: Option<String>,
}

/// One scan: its file name, its bytes as sent, and the parsed cloud (for in-process baselines).
pub struct Scan {
    pub name: String,
    pub bytes: Bytes,
    pub cloud: PointCloud,
}

/// The KITTI `.bin` scans of a folder, in name order; none is an error.
pub fn bin_files(dir: &Path) -> anyhow::Result<Vec<PathBuf>> {
    let mut paths: Vec<PathBuf> = std::fs::read_dir(dir)
        .with_context(|| format!("cannot read scans folder {}", dir.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "bin"))
        .collect();
    paths.sort();
    if paths.is_empty() {
        bail!("no .bin scans in {}", dir.display());
    }
    Ok(paths)
}

fn load_scans(dir: &Path) -> anyhow::Result<Vec<Scan>> {
    bin_files(dir)?
        .into_iter()
        .map(|p| {
            let bytes = std::fs::read(&p).with_context(|| format!("reading {}", p.display()))?;
            let cloud = usip::cloud::from_bytes(&bytes, usip::cloud::CloudFormat::KittiBin)
                .with_context(|| format!("parsing {}", p.display()))?;
            Ok(Scan {
                name: p
                    .file_name()
                    .unwrap_or_default()
                    .to_string_lossy()
                    .into_owned(),
                bytes: Bytes::from(bytes),
                cloud,
            })
        })
        .collect()
}

/// The scans, the options and the HTTP client; gRPC connections are opened per caller.
pub struct Wire {
    pub scans: Arc<Vec<Scan>>,
    pub options: DetectOptions,
    grpc: String,
    http: String,
    http_client: Client<HttpConnector, Full<Bytes>>,
    api_key: Option<String>,
}

impl Wire {
    /// Reads the scans; connects nothing yet.
    pub fn new(args: &WireArgs) -> anyhow::Result<Self> {
        let mut connector = HttpConnector::new();
        connector.set_nodelay(true);
        Ok(Self {
            scans: Arc::new(load_scans(&args.scans)?),
            options: DetectOptions {
                keypoint_count: args.keypoints as usize,
                seed: args.seed,
                ..DetectOptions::default()
            },
            grpc: args.grpc.clone(),
            http: args.http.trim_end_matches('/').to_string(),
            http_client: Client::builder(TokioExecutor::new())
                .pool_max_idle_per_host(usize::MAX)
                .build(connector),
            api_key: args.api_key.clone(),
        })
    }

    /// Mean points a scan.
    pub fn mean_points(&self) -> usize {
        self.scans.iter().map(|s| s.cloud.len()).sum::<usize>() / self.scans.len().max(1)
    }

    /// A new gRPC connection (HTTP/2 multiplexes every call and stream of a client over it).
    pub async fn connect(&self) -> anyhow::Result<GrpcClient> {
        let channel = Channel::from_shared(self.grpc.clone())?
            .tcp_nodelay(true)
            .connect()
            .await
            .with_context(|| format!("cannot connect to {}", self.grpc))?;
        Ok(KeypointDetectorClient::new(channel).max_decoding_message_size(64 << 20))
    }

    /// Request `i`: scan `i` modulo the scans, with the run's options.
    pub fn proto_request(&self, i: usize) -> pb::DetectRequest {
        let scan = &self.scans[i % self.scans.len()];
        pb::DetectRequest {
            id: format!("{i}:{}", scan.name),
            cloud: Some(pb::Cloud {
                layout: pb::Layout::Xyzi as i32,
                data: scan.bytes.clone(),
                ..Default::default()
            }),
            options: Some(pb::DetectOptions {
                keypoint_count: Some(self.options.keypoint_count as u32),
                sigma_threshold: None,
                nms_radius: Some(0.0),
                seed: Some(self.options.seed),
                ..Default::default()
            }),
            ..Default::default()
        }
    }

    fn authorize<T>(&self, mut r: tonic::Request<T>) -> tonic::Request<T> {
        if let Some(key) = &self.api_key
            && let Ok(v) = format!("Bearer {key}").parse()
        {
            r.metadata_mut().insert("authorization", v);
        }
        r
    }

    fn check(&self, r: &pb::DetectResponse) -> Result<(), Failure> {
        if let Some(e) = &r.error {
            return Err(Failure::from_grpc_code(e.code, e.message.clone()));
        }
        if r.keypoints.len() != self.options.keypoint_count {
            return Err(Failure::error(format!(
                "{} keypoints, asked {}",
                r.keypoints.len(),
                self.options.keypoint_count
            )));
        }
        Ok(())
    }

    /// One unary `Detect` of request `i`, with a deadline the server is told (grpc-timeout).
    pub async fn grpc_once(
        &self,
        client: &mut GrpcClient,
        i: usize,
        deadline: Option<Duration>,
    ) -> Result<(), Failure> {
        let mut request = self.authorize(tonic::Request::new(self.proto_request(i)));
        if let Some(d) = deadline {
            request.set_timeout(d);
        }
        let response = client
            .detect(request)
            .await
            .map_err(|s| Failure::from_status(&s))?;
        self.check(response.get_ref())
    }

    /// Opens a `DetectStream` on `client`.
    pub async fn open_stream(&self, client: &mut GrpcClient) -> Result<WireStream, Failure> {
        let (tx, rx) = mpsc::channel(1);
        let responses = client
            .detect_stream(self.authorize(tonic::Request::new(ReceiverStream::new(rx))))
            .await
            .map_err(|s| Failure::from_status(&s))?
            .into_inner();
        Ok(WireStream { tx, responses })
    }

    /// One scan over an open stream: send request `i`, await its response.
    pub async fn stream_once(&self, stream: &mut WireStream, i: usize) -> Result<(), Failure> {
        stream
            .tx
            .send(self.proto_request(i))
            .await
            .map_err(|_| Failure::error("stream closed by the server"))?;
        match stream.responses.message().await {
            Ok(Some(r)) => self.check(&r),
            Ok(None) => Err(Failure::error("stream ended")),
            Err(s) => Err(Failure::from_status(&s)),
        }
    }

    /// One `POST /v1/detect` of request `i` as octet-stream, with a deadline header.
    pub async fn http_once(&self, i: usize, deadline: Option<Duration>) -> Result<(), Failure> {
        let scan = &self.scans[i % self.scans.len()];
        let uri = format!(
            "{}/v1/detect?keypoints={}&seed={}&layout=xyzi",
            self.http, self.options.keypoint_count, self.options.seed
        );
        let mut req = http::Request::post(uri).header("content-type", "application/octet-stream");
        if let Some(key) = &self.api_key {
            req = req.header("authorization", format!("Bearer {key}"));
        }
        if let Some(d) = deadline {
            req = req.header(DEADLINE_HEADER, d.as_millis().to_string());
        }
        let req = req
            .body(Full::new(scan.bytes.clone()))
            .map_err(|e| Failure::error(e.to_string()))?;
        let resp = self
            .http_client
            .request(req)
            .await
            .map_err(|e| Failure::error(e.to_string()))?;
        let status = resp.status();
        let body = resp
            .into_body()
            .collect()
            .await
            .map_err(|e| Failure::error(e.to_string()))?
            .to_bytes();
        if !status.is_success() {
            return Err(Failure::from_http(status, &body));
        }
        let parsed: usip::serve::json::DetectResponse =
            serde_json::from_slice(&body).map_err(|e| Failure::error(e.to_string()))?;
        if parsed.keypoints.len() != self.options.keypoint_count {
            return Err(Failure::error(format!(
                "{} keypoints",
                parsed.keypoints.len()
            )));
        }
        Ok(())
    }
}

/// An open `DetectStream`, one scan in flight at a time.
pub struct WireStream {
    tx: mpsc::Sender<pb::DetectRequest>,
    responses: tonic::Streaming<pb::DetectResponse>,
}
