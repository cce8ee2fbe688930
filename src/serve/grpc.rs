//! The gRPC transport (tonic): KeypointDetector, health and reflection on one listener.

use std::pin::Pin;
use std::sync::Arc;
use std::time::Duration;

use futures::{Stream, StreamExt};
use tokio::net::TcpListener;
use tokio::time::Instant;
use tonic::transport::server::TcpIncoming;
use tonic::{Request, Response, Status, Streaming};
use tower::ServiceBuilder;
use tower_http::request_id::{MakeRequestUuid, PropagateRequestIdLayer, SetRequestIdLayer};
use tower_http::trace::TraceLayer;

use super::ServeError;
use super::engine::Detection;
use super::gate::{Arrival, GateLayer, admitted};
use super::odometry::Odometry;
use super::proto as pb;
use super::proto::keypoint_detector_server::{KeypointDetector, KeypointDetectorServer};
use super::register::{self, RegisterOptionsBody};
use super::request::{job_from_proto, job_from_proto_cloud};
use super::state::AppState;

/// Largest HTTP/2 frame a client may send: 4 MiB holds a raw KITTI scan (2 MB) whole.
pub(super) const MAX_FRAME_BYTES: u32 = 4 << 20;

/// The KeypointDetector service.
#[derive(Clone)]
pub struct DetectorService {
    state: Arc<AppState>,
}

impl DetectorService {
    pub fn new(state: Arc<AppState>) -> Self {
        Self { state }
    }

    /// Counts and logs a call's outcome; `model` is the served model it ran on, "" when it
    /// was refused before one resolved or ran none ([`super::metrics::ModelLabel`]).
    fn finish<T>(
        &self,
        method: &str,
        model: &str,
        started: Instant,
        result: &Result<T, ServeError>,
    ) {
        let code = match result {
            Ok(_) => tonic::Code::Ok,
            Err(e) => {
                self.state.metrics.fail("grpc", e.reason());
                e.log("grpc", method);
                e.grpc_code()
            }
        };
        self.state
            .metrics
            .observe_grpc(method, model, code, started.elapsed().as_secs_f64());
    }

    /// A stream's message the codec refused, in the service's taxonomy and counted
    /// ([`super::gate::codec_refusal`]); other statuses (a cancelled stream) pass as they are.
    fn stream_refusal(&self, method: &str, status: Status) -> Status {
        match super::gate::codec_refusal(&status, self.state.limits.max_body_bytes) {
            Some(e) => {
                self.state.metrics.fail("grpc", e.reason());
                e.log("grpc", method);
                Status::from(e)
            }
            None => status,
        }
    }
}

fn arrival<T>(request: &Request<T>) -> Instant {
    request
        .extensions()
        .get::<Arrival>()
        .map_or_else(Instant::now, |a| a.0)
}

fn to_proto(id: String, d: Detection, model_version: &str) -> pb::DetectResponse {
    let t = d.keypoints.timings;
    pb::DetectResponse {
        id,
        keypoints: d
            .keypoints
            .points
            .iter()
            .map(|k| pb::Keypoint {
                x: k.position[0],
                y: k.position[1],
                z: k.position[2],
                sigma: k.sigma,
            })
            .collect(),
        proposals: u32::try_from(d.keypoints.proposals).unwrap_or(u32::MAX),
        timings: Some(pb::Timings {
            queue: d.queue_seconds,
            preprocess: t.preprocess,
            normals: t.normals,
            sampling: t.sampling,
            grouping: t.grouping,
            network: t.network,
            select: t.select,
            describe: t.describe,
        }),
        model_version: model_version.to_string(),
        error: None,
        descriptors: d.keypoints.descriptors.as_ref().map(descriptors_to_proto),
    }
}

/// Descriptors as little-endian float32 rows.
pub fn descriptors_to_proto(d: &crate::register::Descriptors) -> pb::Descriptors {
    pb::Descriptors {
        kind: match d.kind {
            crate::register::DescriptorKind::Fpfh => pb::Descriptor::Fpfh,
            crate::register::DescriptorKind::Shot => pb::Descriptor::Shot,
            crate::register::DescriptorKind::Learned => pb::Descriptor::Learned,
        } as i32,
        dim: d.dim as u32,
        radius: d.radius,
        data: d.data.iter().flat_map(|v| v.to_le_bytes()).collect(),
    }
}

fn error_to_proto(id: String, e: &ServeError) -> pb::DetectResponse {
    pb::DetectResponse {
        id,
        error: Some(error_message(e)),
        ..Default::default()
    }
}

/// One scan of a stream: its own permit, deadline and answer (an error never ends the stream).
async fn stream_item(service: &DetectorService, request: pb::DetectRequest) -> pb::DetectResponse {
    let started = Instant::now();
    let state = &service.state;
    let deadline = state.deadline(started, None);
    let pb::DetectRequest {
        id,
        cloud,
        options,
        model,
    } = request;
    let mut ran_on = "";
    let result = async {
        let served = state.served(Some(&model), "model")?;
        ran_on = &served.info.name;
        let permit = state.admission.try_acquire(1, &deadline)?;
        let job = job_from_proto(&state.limits, &served.info, cloud, options)?;
        let d = served.engine.detect(permit, job, deadline).await?;
        Ok(to_proto(id.clone(), d, &served.info.version))
    }
    .await;
    service.finish("DetectStream", ran_on, started, &result);
    result.unwrap_or_else(|e| error_to_proto(id, &e))
}

/// GetModel's answer for one model's description.
fn model_to_proto(body: &super::json::ModelBody) -> pb::ModelInfo {
    let l = &body.limits;
    pb::ModelInfo {
        name: body.name.clone(),
        version: body.version.clone(),
        config: body.config.to_string(),
        sha256: body.sha256.clone(),
        limits: Some(pb::Limits {
            max_points: l.max_points as u64,
            min_points: l.min_points as u64,
            max_keypoints: l.max_keypoints as u32,
            max_batch: l.max_batch as u32,
            max_batch_clouds: l.max_batch_clouds as u32,
            max_batch_points: l.max_batch_points as u64,
            max_body_bytes: l.max_body_bytes as u64,
            max_concurrent: l.max_concurrent as u32,
            max_stream_in_flight: l.max_stream_in_flight as u32,
        }),
        descriptors: body.descriptors.clone(),
    }
}

fn error_message(e: &ServeError) -> pb::Error {
    pb::Error {
        code: e.grpc_code() as i32,
        message: e.to_string(),
        reason: e.reason().to_string(),
    }
}

/// One cloud of a `RegisterStream`: detected under its own permit and deadline, then registered
/// onto the last good cloud and placed in the first cloud's frame.
async fn odometry_item(
    service: &DetectorService,
    odometry: &mut Odometry,
    request: pb::RegisterStreamRequest,
) -> pb::RegisterStreamResponse {
    let started = Instant::now();
    let state = &service.state;
    let deadline = state.deadline(started, None);
    let pb::RegisterStreamRequest {
        id,
        cloud,
        options,
        model,
    } = request;
    let mut ran_on = "";
    let result = async {
        // the cloud's own model, else the stream's; one other than the stream's is refused
        let model = state.served(Some(odometry.requested(&model)), "model")?;
        ran_on = &model.info.name;
        odometry.check_model(&model.info.name)?;
        let permit = state.admission.try_acquire(1, &deadline)?;
        let (detect, settings) =
            RegisterOptionsBody::from_proto(options).settings(&state.limits, true, &model.info)?;
        let job = job_from_proto_cloud(&state.limits, &model.info, cloud, detect)?;
        let current = model.engine.detect(permit, job, deadline).await?.keypoints;
        let detect_seconds = started.elapsed().as_secs_f64();
        let Some(previous) = odometry.take_previous() else {
            return Ok((None, odometry.start(current, &model.info.name)));
        };
        let describe = current.timings.describe;
        let counts = (current.points.len(), previous.points.len());
        // a clone (the support cloud is shared) so a failed link can put the previous back
        match register::register_blocking(
            state,
            &model.info.name,
            current,
            previous.clone(),
            settings,
        )
        .await
        {
            Ok((r, current, _)) => {
                let placed = odometry.advance(current, &r);
                let reply = register::to_proto(
                    String::new(),
                    &r,
                    detect_seconds,
                    describe,
                    counts,
                    &model.info.version,
                );
                Ok((Some(reply), placed))
            }
            Err(e) => {
                odometry.restore(previous);
                Err(e)
            }
        }
    }
    .await;
    service.finish("RegisterStream", ran_on, started, &result);
    match result {
        Ok((registration, placed)) => pb::RegisterStreamResponse {
            id,
            registration,
            pose: placed.pose.iter().flatten().copied().collect(),
            extrapolated: placed.extrapolated,
            error: None,
        },
        Err(e) => pb::RegisterStreamResponse {
            id,
            error: Some(error_message(&e)),
            ..Default::default()
        },
    }
}

type ResponseStream = Pin<Box<dyn Stream<Item = Result<pb::DetectResponse, Status>> + Send>>;
type OdometryStream =
    Pin<Box<dyn Stream<Item = Result<pb::RegisterStreamResponse, Status>> + Send>>;

#[tonic::async_trait]
impl KeypointDetector for DetectorService {
    async fn detect(
        &self,
        request: Request<pb::DetectRequest>,
    ) -> Result<Response<pb::DetectResponse>, Status> {
        let started = arrival(&request);
        let state = &self.state;
        let mut ran_on = "";
        let result = async {
            let gate = admitted(&request)?;
            let (permit, deadline) = (gate.take_permit()?, gate.deadline);
            let pb::DetectRequest {
                id,
                cloud,
                options,
                model,
            } = request.into_inner();
            let served = state.served(Some(&model), "model")?;
            ran_on = &served.info.name;
            let job = job_from_proto(&state.limits, &served.info, cloud, options)?;
            let d = served.engine.detect(permit, job, deadline).await?;
            Ok(to_proto(id, d, &served.info.version))
        }
        .await;
        self.finish("Detect", ran_on, started, &result);
        result.map(Response::new).map_err(Status::from)
    }

    async fn detect_batch(
        &self,
        request: Request<pb::DetectBatchRequest>,
    ) -> Result<Response<pb::DetectBatchResponse>, Status> {
        let started = arrival(&request);
        let state = &self.state;
        let mut ran_on = "";
        let result = async {
            let gate = admitted(&request)?;
            let (permit, deadline) = (gate.take_permit()?, gate.deadline);
            let pb::DetectBatchRequest { requests, model } = request.into_inner();
            let served = state.served(Some(&model), "model")?;
            ran_on = &served.info.name;
            if requests.len() > state.limits.max_batch {
                return Err(ServeError::BatchTooLarge {
                    got: requests.len(),
                    max: state.limits.max_batch,
                });
            }
            let mut ids = Vec::with_capacity(requests.len());
            let mut inputs = Vec::with_capacity(requests.len());
            for r in requests {
                ids.push(r.id);
                inputs.push(
                    super::request::same_model(&r.model, &served.info.name).and_then(|()| {
                        job_from_proto(&state.limits, &served.info, r.cloud, r.options)
                    }),
                );
            }
            let outcomes = state
                .detect_batch_on(&served.engine, permit, inputs, deadline)
                .await?;
            let results = ids
                .into_iter()
                .zip(outcomes)
                .map(|(id, outcome)| match outcome {
                    Ok(d) => to_proto(id, d, &served.info.version),
                    Err(e) => error_to_proto(id, &e),
                })
                .collect();
            Ok(pb::DetectBatchResponse { results })
        }
        .await;
        self.finish("DetectBatch", ran_on, started, &result);
        result.map(Response::new).map_err(Status::from)
    }

    type DetectStreamStream = ResponseStream;

    async fn detect_stream(
        &self,
        request: Request<Streaming<pb::DetectRequest>>,
    ) -> Result<Response<Self::DetectStreamStream>, Status> {
        self.state.admission.check_open().map_err(Status::from)?;
        let inbound = request.into_inner();
        let service = self.clone();
        let in_flight = self.state.limits.max_stream_in_flight;
        // Reads the next scan only while fewer than `in_flight` are unanswered; answers in order.
        let out = inbound
            .take_until(self.state.stop.wait())
            .map(move |item| {
                let service = service.clone();
                async move {
                    let request = item.map_err(|s| service.stream_refusal("DetectStream", s))?;
                    Ok(stream_item(&service, request).await)
                }
            })
            .buffered(in_flight);
        Ok(Response::new(Box::pin(out)))
    }

    async fn register(
        &self,
        request: Request<pb::RegisterRequest>,
    ) -> Result<Response<pb::RegisterResponse>, Status> {
        let started = arrival(&request);
        let state = &self.state;
        let mut ran_on = "";
        let result = async {
            let gate = admitted(&request)?;
            let (permit, deadline) = (gate.take_permit()?, gate.deadline);
            let pb::RegisterRequest {
                id,
                source,
                target,
                options,
                model,
            } = request.into_inner();
            let served = state.served(Some(&model), "model")?;
            ran_on = &served.info.name;
            let (detect, settings) = RegisterOptionsBody::from_proto(options).settings(
                &state.limits,
                true,
                &served.info,
            )?;
            let job = |cloud, side: &str| {
                job_from_proto_cloud(&state.limits, &served.info, cloud, detect)
                    .map_err(|e| e.within(&format!("{side}.")))
            };
            let (source, target) = (job(source, "source")?, job(target, "target")?);
            let (r, s, t, detect_seconds) = register::register_clouds(
                state,
                served,
                permit,
                (source, target),
                deadline,
                settings,
            )
            .await?;
            Ok(register::to_proto(
                id,
                &r,
                detect_seconds,
                s.timings.describe + t.timings.describe,
                (s.points.len(), t.points.len()),
                &served.info.version,
            ))
        }
        .await;
        self.finish("Register", ran_on, started, &result);
        result.map(Response::new).map_err(Status::from)
    }

    async fn register_features(
        &self,
        request: Request<pb::RegisterFeaturesRequest>,
    ) -> Result<Response<pb::RegisterResponse>, Status> {
        let started = arrival(&request);
        let state = &self.state;
        let result = async {
            let gate = admitted(&request)?;
            let _permit = gate.take_permit()?;
            let pb::RegisterFeaturesRequest {
                id,
                source,
                target,
                options,
            } = request.into_inner();
            let model = state.default_model();
            let (_, settings) = RegisterOptionsBody::from_proto(options).settings(
                &state.limits,
                false,
                &model.info,
            )?;
            let s = register::features_from_proto(source, "source")?;
            let t = register::features_from_proto(target, "target")?;
            let (r, s, t) =
                register::register_blocking(state, &model.info.name, s, t, settings).await?;
            let counts = (s.points.len(), t.points.len());
            Ok(register::to_proto(
                id,
                &r,
                0.0,
                0.0,
                counts,
                &model.info.version,
            ))
        }
        .await;
        // stored features run no model: no model label
        self.finish("RegisterFeatures", "", started, &result);
        result.map(Response::new).map_err(Status::from)
    }

    async fn register_candidates(
        &self,
        request: Request<pb::RegisterCandidatesRequest>,
    ) -> Result<Response<pb::RegisterCandidatesResponse>, Status> {
        let started = arrival(&request);
        let state = &self.state;
        let mut ran_on = "";
        let result = async {
            let gate = admitted(&request)?;
            let (permit, deadline) = (gate.take_permit()?, gate.deadline);
            let pb::RegisterCandidatesRequest {
                id,
                source,
                candidates,
                options,
                model,
            } = request.into_inner();
            // before the candidates' count, so an unknown model is NOT_FOUND whatever they are
            let served = state.served(Some(&model), "model")?;
            ran_on = &served.info.name;
            // the source shares the pass, so it counts against the batch limit
            let max = state.limits.max_batch.saturating_sub(1);
            if candidates.is_empty() || candidates.len() > max {
                return Err(ServeError::Malformed {
                    field: "candidates".into(),
                    detail: format!(
                        "{} candidates, expected 1..={max} (--max-batch minus the source)",
                        candidates.len()
                    ),
                });
            }
            let (detect, settings) = RegisterOptionsBody::from_proto(options).settings(
                &state.limits,
                true,
                &served.info,
            )?;
            let job = |cloud| job_from_proto_cloud(&state.limits, &served.info, cloud, detect);
            let source = job(source).map_err(|e| e.within("source."))?;
            let candidates = candidates.into_iter().map(|c| job(Some(c))).collect();
            let found = register::register_candidates(
                state, served, permit, source, candidates, deadline, settings,
            )
            .await?;
            let best = register::best_candidate(
                found
                    .results
                    .iter()
                    .map(|r| r.as_ref().ok().map(|(r, _, _)| r)),
            );
            let source_describe = found.source.timings.describe;
            let source_count = found.source.points.len();
            let results = found
                .results
                .iter()
                .map(|r| match r {
                    Ok((r, count, describe)) => pb::CandidateResult {
                        registration: Some(register::to_proto(
                            String::new(),
                            r,
                            found.detect_seconds,
                            source_describe + describe,
                            (source_count, *count),
                            &served.info.version,
                        )),
                        error: None,
                        score: register::candidate_score(r),
                    },
                    Err(e) => pb::CandidateResult {
                        registration: None,
                        error: Some(error_message(e)),
                        score: 0.0,
                    },
                })
                .collect();
            Ok(pb::RegisterCandidatesResponse {
                id,
                results,
                best: best.map(|b| b as u32),
            })
        }
        .await;
        self.finish("RegisterCandidates", ran_on, started, &result);
        result.map(Response::new).map_err(Status::from)
    }

    type RegisterStreamStream = OdometryStream;

    async fn register_stream(
        &self,
        request: Request<Streaming<pb::RegisterStreamRequest>>,
    ) -> Result<Response<Self::RegisterStreamStream>, Status> {
        self.state.admission.check_open().map_err(Status::from)?;
        let inbound = request.into_inner().take_until(self.state.stop.wait());
        let service = self.clone();
        // One cloud at a time: each registers onto the one before it.
        let out = futures::stream::unfold(
            (Box::pin(inbound), Odometry::new(), service),
            |(mut inbound, mut odometry, service)| async move {
                let item = match inbound.next().await? {
                    Ok(request) => Ok(odometry_item(&service, &mut odometry, request).await),
                    Err(status) => Err(service.stream_refusal("RegisterStream", status)),
                };
                Some((item, (inbound, odometry, service)))
            },
        );
        Ok(Response::new(Box::pin(out)))
    }

    async fn get_model(
        &self,
        request: Request<pb::GetModelRequest>,
    ) -> Result<Response<pb::ModelInfo>, Status> {
        let started = arrival(&request);
        let name = request.into_inner().name;
        let served = self.state.served(name.as_deref(), "name");
        let ran_on = served.as_ref().map_or("", |m| m.info.name.as_str());
        let result = served.map(|m| model_to_proto(&self.state.body_of(&m.info)));
        self.finish("GetModel", ran_on, started, &result);
        result.map(Response::new).map_err(Status::from)
    }

    async fn list_models(
        &self,
        request: Request<pb::ListModelsRequest>,
    ) -> Result<Response<pb::ListModelsResponse>, Status> {
        let started = arrival(&request);
        let state = &self.state;
        let models = state
            .models
            .iter()
            .map(|m| pb::ServedModel {
                info: Some(model_to_proto(&state.body_of(&m.info))),
                default: m.info.name == state.models.default_name(),
                memory_bytes: m.info.memory_bytes,
            })
            .collect();
        self.finish("ListModels", "", started, &Ok::<_, ServeError>(()));
        Ok(Response::new(pb::ListModelsResponse { models }))
    }
}

/// Serves KeypointDetector (behind the API key), grpc.health.v1 and reflection v1 + v1alpha on `listener`
/// until the server's stop signal.
pub async fn serve(
    state: Arc<AppState>,
    listener: TcpListener,
    tls: Option<tonic::transport::ServerTlsConfig>,
) -> Result<(), String> {
    let health = tonic_health::pb::health_server::HealthServer::new(
        tonic_health::server::HealthService::from_health_reporter(state.readiness.reporter()),
    );
    let reflection = || {
        tonic_reflection::server::Builder::configure()
            .register_encoded_file_descriptor_set(pb::FILE_DESCRIPTOR_SET)
            .register_encoded_file_descriptor_set(tonic_health::pb::FILE_DESCRIPTOR_SET)
    };
    let reflection_v1 = reflection().build_v1().map_err(|e| e.to_string())?;
    let reflection_v1alpha = reflection().build_v1alpha().map_err(|e| e.to_string())?;
    // The gate checks the API key (health and reflection are exempt) and admits unary calls
    // before their message is read.
    let detector = ServiceBuilder::new()
        .layer(GateLayer::new(state.clone()))
        .service(
            KeypointDetectorServer::new(DetectorService::new(state.clone()))
                .max_decoding_message_size(state.limits.max_body_bytes),
        );
    let layers = ServiceBuilder::new()
        .map_request(|mut r: http::Request<tonic::body::Body>| {
            r.extensions_mut().insert(Arrival(Instant::now()));
            r
        })
        .layer(SetRequestIdLayer::x_request_id(MakeRequestUuid))
        .layer(
            TraceLayer::new_for_grpc()
                .make_span_with(|r: &http::Request<tonic::body::Body>| {
                    let id = r
                        .headers()
                        .get("x-request-id")
                        .and_then(|v| v.to_str().ok())
                        .unwrap_or("-");
                    tracing::info_span!("grpc", request_id = %id, method = %r.uri().path())
                })
                // Its default logs every non-OK code at ERROR without the message; ServeError::log
                // logs each refusal at its own level, with the message.
                .on_failure(()),
        )
        .layer(PropagateRequestIdLayer::x_request_id());
    let mut builder = tonic::transport::Server::builder();
    if let Some(tls) = tls {
        builder = builder
            .tls_config(tls)
            .map_err(|e| format!("gRPC TLS: {e}"))?;
    }
    if state.limits.max_connection_age_s > 0 {
        builder =
            builder.max_connection_age(Duration::from_secs(state.limits.max_connection_age_s));
    }
    builder
        .tcp_nodelay(true)
        // A scan in one HTTP/2 frame instead of 128 of 16 KiB: the I/O threads' CPU a 2 MB
        // request fell from 2.1 to 1.5 ms (docs/performance.md). A frame may not exceed the
        // stream's window, so both windows grow with it.
        .max_frame_size(MAX_FRAME_BYTES)
        .initial_stream_window_size(2 * MAX_FRAME_BYTES)
        .initial_connection_window_size(2 * MAX_FRAME_BYTES)
        .max_concurrent_streams(state.limits.max_concurrent_streams)
        .http2_keepalive_interval(Some(Duration::from_secs(30)))
        .http2_keepalive_timeout(Some(Duration::from_secs(10)))
        .layer(layers)
        .add_service(health)
        .add_service(reflection_v1)
        .add_service(reflection_v1alpha)
        .add_service(detector)
        .serve_with_incoming_shutdown(
            // The builder's tcp_nodelay covers only sockets tonic binds itself; without it on
            // ours, Nagle's algorithm held small responses back (+14 ms p50 measured).
            TcpIncoming::from(listener)
                .with_nodelay(Some(true))
                .with_keepalive(Some(Duration::from_secs(60))),
            state.stop.wait(),
        )
        .await
        .map_err(|e| format!("gRPC server: {e}"))
}
