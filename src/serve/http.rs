//! The HTTP transport (axum): the REST API, health, metrics and the OpenAPI document.

use std::sync::Arc;
use std::time::Duration;

use axum::body::Body;
use axum::extract::{MatchedPath, Request, State};
use axum::middleware::{self, Next};
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post};
use axum::{Json, Router};
use futures::StreamExt;
use http::{HeaderMap, StatusCode, header};
use hyper_util::rt::{TokioExecutor, TokioIo, TokioTimer};
use hyper_util::server::conn::auto;
use hyper_util::server::graceful::GracefulShutdown;
use hyper_util::service::TowerToHyperService;
use tokio::net::TcpListener;
use tokio::time::Instant;
use tokio_rustls::TlsAcceptor;
use tower::ServiceBuilder;
use tower_http::request_id::{MakeRequestUuid, PropagateRequestIdLayer, SetRequestIdLayer};
use tower_http::timeout::RequestBodyTimeoutLayer;
use tower_http::trace::TraceLayer;

use super::ServeError;
use super::classical::DetectorChoice;
use super::engine::Detection;
use super::error::{ErrorBody, FailureReason};
use super::health::Phase;
use super::json;
use super::linger::linger;
use super::metrics::ModelLabel;
use super::multipart;
use super::request::{self, BinaryParams, parse_json};
use super::state::AppState;

/// Header carrying a request's deadline in milliseconds.
pub const DEADLINE_HEADER: &str = "x-request-timeout-ms";

/// The OpenAPI document at the repository root, served as is.
pub const OPENAPI_YAML: &str = include_str!("../../openapi.yaml");

/// The Content-Type of a ROS PointCloud2 as JSON (`json::PointCloud2Request`).
pub const POINTCLOUD2_JSON: &str = "application/vnd.ros.pointcloud2+json";

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum BodyKind {
    Binary,
    Json,
    File(super::wire::FileFormat),
    PointCloud2,
}

fn body_kind(headers: &HeaderMap, json_only: bool) -> Result<BodyKind, ServeError> {
    let raw = headers
        .get(header::CONTENT_TYPE)
        .and_then(|v| v.to_str().ok())
        .unwrap_or("");
    let essence = raw
        .split(';')
        .next()
        .unwrap_or("")
        .trim()
        .to_ascii_lowercase();
    match essence.as_str() {
        "application/json" => Ok(BodyKind::Json),
        "application/octet-stream" if !json_only => Ok(BodyKind::Binary),
        "application/x-pcd" if !json_only => Ok(BodyKind::File(super::wire::FileFormat::Pcd)),
        "application/x-ply" if !json_only => Ok(BodyKind::File(super::wire::FileFormat::Ply)),
        POINTCLOUD2_JSON if !json_only => Ok(BodyKind::PointCloud2),
        _ => Err(ServeError::UnsupportedMediaType {
            got: raw.to_string(),
            expected: if json_only {
                "application/json"
            } else {
                "application/octet-stream, application/x-pcd, application/x-ply, application/vnd.ros.pointcloud2+json or application/json"
            },
        }),
    }
}

fn requested_deadline(headers: &HeaderMap) -> Result<Option<Duration>, ServeError> {
    let Some(v) = headers.get(DEADLINE_HEADER) else {
        return Ok(None);
    };
    v.to_str()
        .ok()
        .and_then(|s| s.trim().parse::<u64>().ok())
        .filter(|ms| *ms > 0)
        .map(|ms| Some(Duration::from_millis(ms)))
        .ok_or_else(|| ServeError::Malformed {
            field: DEADLINE_HEADER.into(),
            detail: "expected a whole number of milliseconds, at least 1".into(),
        })
}

fn is_body_timeout(e: &(dyn std::error::Error + 'static)) -> bool {
    let mut cur = Some(e);
    while let Some(err) = cur {
        if err.is::<tower_http::timeout::TimeoutError>() {
            return true;
        }
        cur = err.source();
    }
    false
}

/// Reads at most `--max-body-bytes`: a declared length past it is refused unread, a longer
/// stream is cut off; `--body-timeout-ms` names the limit of a body that stalls.
async fn read_body(
    headers: &HeaderMap,
    body: Body,
    limits: &super::limits::Limits,
) -> Result<Vec<u8>, ServeError> {
    let mut out = Vec::with_capacity(declared_length(headers).unwrap_or(0));
    read_chunks(headers, body, limits, |chunk| out.extend_from_slice(chunk)).await?;
    Ok(out)
}

/// Packed records of `layout`, parsed chunk by chunk as [`read_body`] would read them
/// (the same limits), into the cloud `decode_cloud` gives the whole body; `declared` is the
/// body's length where it is known and within the limit.
async fn read_records(
    headers: &HeaderMap,
    body: Body,
    limits: &super::limits::Limits,
    layout: super::wire::Layout,
    declared: Option<usize>,
) -> Result<crate::cloud::PointCloud, ServeError> {
    let mut reader = super::records::RecordReader::new(layout, limits.max_points, declared);
    read_chunks(headers, body, limits, |chunk| reader.push(chunk)).await?;
    reader.finish("body")
}

fn declared_length(headers: &HeaderMap) -> Option<usize> {
    headers
        .get(header::CONTENT_LENGTH)
        .and_then(|v| v.to_str().ok())
        .and_then(|s| s.parse::<usize>().ok())
}

/// The body's chunks to `each`, within `--max-body-bytes` and `--body-timeout-ms`.
async fn read_chunks(
    headers: &HeaderMap,
    body: Body,
    limits: &super::limits::Limits,
    mut each: impl FnMut(&[u8]),
) -> Result<(), ServeError> {
    let (limit, timeout_ms) = (limits.max_body_bytes, limits.body_timeout_ms);
    if declared_length(headers).is_some_and(|n| n > limit) {
        return Err(ServeError::BodyTooLarge { max: limit });
    }
    let mut read = 0;
    let mut stream = body.into_data_stream();
    while let Some(chunk) = stream.next().await {
        let chunk = chunk.map_err(|e| {
            let inner = e.into_inner();
            if is_body_timeout(inner.as_ref()) {
                ServeError::BodyTimeout { timeout_ms }
            } else {
                ServeError::Malformed {
                    field: "body".into(),
                    detail: format!("could not read the body: {inner}"),
                }
            }
        })?;
        read += chunk.len();
        if read > limit {
            return Err(ServeError::BodyTooLarge { max: limit });
        }
        each(&chunk);
    }
    Ok(())
}

async fn detect(State(state): State<Arc<AppState>>, request: Request) -> Response {
    match detect_one(&state, request).await {
        Ok(body) => Json(body).into_response(),
        Err(e) => e.into_response(),
    }
}

async fn detect_one(
    state: &AppState,
    request: Request,
) -> Result<json::DetectResponse, ServeError> {
    let arrived = Instant::now();
    let label = model_label(&request);
    let served_as = |name: Option<&str>, field: &str| {
        state
            .served(name, field)
            .inspect(|m| label.set(&m.info.name))
    };
    let deadline = state.deadline(arrived, requested_deadline(request.headers())?);
    let permit = state.admission.try_acquire(1, &deadline)?;
    let (parts, body) = request.into_parts();
    let limits = &state.limits;
    // `detector=` (binary bodies) puts a classical baseline in the model's place
    let mut detector = DetectorChoice::Usip;
    let (id, job, served) = match body_kind(&parts.headers, false)? {
        BodyKind::Binary => {
            let params = BinaryParams::from_query(parts.uri.query().unwrap_or(""))?;
            let served = served_as(params.model.as_deref(), "query.model")?;
            detector = params.detector.unwrap_or_default();
            let layout = params.layout()?;
            // Refuse an oversized cloud from its declared length, before reading a byte of it.
            let declared = declared_length(&parts.headers).filter(|&n| n <= limits.max_body_bytes);
            if let Some(Err(
                e @ ServeError::Cloud {
                    source: crate::cloud::CloudError::TooManyPoints { .. },
                    ..
                },
            )) = declared.map(|len| layout.check_len(len, limits.max_points, "body"))
            {
                return Err(e);
            }
            // A length that is no whole number of records is often a file: the reader names
            // its format if the bytes open with its header.
            let cloud = read_records(&parts.headers, body, limits, layout, declared).await?;
            (
                None,
                request::job_from_binary(limits, &served.info, &params, cloud)?,
                served,
            )
        }
        BodyKind::File(format) => {
            let params = BinaryParams::from_query(parts.uri.query().unwrap_or(""))?;
            let served = served_as(params.model.as_deref(), "query.model")?;
            detector = params.detector.unwrap_or_default();
            if params.layout.is_some() {
                return Err(ServeError::Malformed {
                    field: "layout".into(),
                    detail: format!(
                        "{} names its own fields; layout is for application/octet-stream",
                        format.name()
                    ),
                });
            }
            let bytes = read_body(&parts.headers, body, limits).await?;
            let (cloud, file_viewpoint) =
                super::wire::decode_file(&bytes, format, limits.max_points, "body")?;
            let mut options = params.options();
            options.viewpoint = options.viewpoint.or(file_viewpoint);
            (
                None,
                request::checked_job(limits, &served.info, cloud, options, "body")?,
                served,
            )
        }
        BodyKind::Json | BodyKind::PointCloud2 => {
            let kind = body_kind(&parts.headers, false)?;
            // options of a JSON body live in it: a query would be ignored, so it is refused
            if parts.uri.query().is_some_and(|q| !q.is_empty()) {
                return Err(ServeError::Malformed {
                    field: "query".into(),
                    detail: "a JSON body carries its options in its \"options\" object; query options are for binary bodies".into(),
                });
            }
            let bytes = read_body(&parts.headers, body, limits).await?;
            if kind == BodyKind::PointCloud2 {
                let request: json::PointCloud2Request = parse_json(&bytes)?;
                let served = served_as(request.model.as_deref(), "model")?;
                let message = request.cloud.decode()?;
                let cloud = super::wire::decode_pointcloud2(&message, limits.max_points, "cloud")?;
                (
                    request.id,
                    request::checked_job(limits, &served.info, cloud, request.options, "cloud")?,
                    served,
                )
            } else {
                let request: json::DetectRequest = parse_json(&bytes)?;
                let served = served_as(request.model.as_deref(), "model")?;
                let id = request.id.clone();
                (
                    id,
                    request::job_from_json(limits, &served.info, request)?,
                    served,
                )
            }
        }
    };
    let d: Detection = match detector {
        DetectorChoice::Usip => served.engine.detect(permit, job, deadline).await?,
        classical => super::classical::detect(classical, permit, job, deadline).await?,
    };
    let mut response = json::DetectResponse::new(id, d, &served.info.version);
    if detector != DetectorChoice::Usip {
        response.detector = Some(detector.name().to_string());
    }
    Ok(response)
}

async fn detect_batch(State(state): State<Arc<AppState>>, request: Request) -> Response {
    match detect_many(&state, request).await {
        Ok(body) => Json(body).into_response(),
        Err(e) => e.into_response(),
    }
}

async fn detect_many(
    state: &AppState,
    request: Request,
) -> Result<json::DetectBatchResponse, ServeError> {
    let arrived = Instant::now();
    let label = model_label(&request);
    let deadline = state.deadline(arrived, requested_deadline(request.headers())?);
    let permit = state.admission.try_acquire(1, &deadline)?;
    let (parts, body) = request.into_parts();
    body_kind(&parts.headers, true)?;
    let limits = &state.limits;
    let bytes = read_body(&parts.headers, body, limits).await?;
    let batch: json::DetectBatchRequest = parse_json(&bytes)?;
    let served = state.served(batch.model.as_deref(), "model")?;
    label.set(&served.info.name);
    if batch.requests.len() > limits.max_batch {
        return Err(ServeError::BatchTooLarge {
            got: batch.requests.len(),
            max: limits.max_batch,
        });
    }
    let mut ids = Vec::with_capacity(batch.requests.len());
    let mut inputs = Vec::with_capacity(batch.requests.len());
    for r in batch.requests {
        ids.push(r.id.clone());
        let same = request::same_model(r.model.as_deref().unwrap_or(""), &served.info.name);
        inputs.push(same.and_then(|()| request::job_from_json(limits, &served.info, r)));
    }
    let outcomes = state
        .detect_batch_on(&served.engine, permit, inputs, deadline)
        .await?;
    let results = ids
        .into_iter()
        .zip(outcomes)
        .map(|(id, outcome)| match outcome {
            Ok(d) => json::BatchItem {
                response: Some(json::DetectResponse::new(
                    id.clone(),
                    d,
                    &served.info.version,
                )),
                id,
                error: None,
            },
            Err(e) => json::BatchItem {
                id,
                response: None,
                error: Some(ErrorBody::from(&e)),
            },
        })
        .collect();
    Ok(json::DetectBatchResponse { results })
}

async fn register(State(state): State<Arc<AppState>>, request: Request) -> Response {
    match register_one(&state, request).await {
        Ok(body) => Json(body).into_response(),
        Err(e) => e.into_response(),
    }
}

async fn register_one(
    state: &AppState,
    request: Request,
) -> Result<super::register::RegisterResponseBody, ServeError> {
    let arrived = Instant::now();
    let label = model_label(&request);
    let deadline = state.deadline(arrived, requested_deadline(request.headers())?);
    let permit = state.admission.try_acquire(1, &deadline)?;
    let (parts, body) = request.into_parts();
    let content_type = parts
        .headers
        .get(header::CONTENT_TYPE)
        .and_then(|v| v.to_str().ok())
        .unwrap_or("");
    let boundary = match multipart::boundary(content_type) {
        Some(b) => Some(b?),
        None => {
            body_kind(&parts.headers, true).map_err(|_| ServeError::UnsupportedMediaType {
                got: content_type.to_string(),
                expected: "application/json or multipart/form-data",
            })?;
            None
        }
    };
    let limits = &state.limits;
    let bytes = read_body(&parts.headers, body, limits).await?;
    // either body kind may name its model: JSON's "model", multipart's `model` part
    let input = match boundary {
        Some(boundary) => multipart::register_input(bytes, boundary, limits.max_points).await?,
        None => {
            let r: super::register::RegisterRequestBody = parse_json(&bytes)?;
            let too_many = |n: usize, field: &str| ServeError::Cloud {
                field: field.into(),
                source: crate::cloud::CloudError::TooManyPoints {
                    got: n,
                    max: limits.max_points,
                },
            };
            for (n, field) in [
                (r.source.points.len(), "source.points"),
                (r.target.points.len(), "target.points"),
            ] {
                if n > limits.max_points {
                    return Err(too_many(n, field));
                }
            }
            multipart::RegisterInput {
                id: r.id,
                source: crate::cloud::PointCloud::new(r.source.points),
                target: crate::cloud::PointCloud::new(r.target.points),
                options: r.options,
                model: r.model,
                fields: ["source.points".into(), "target.points".into()],
            }
        }
    };
    let served = state.served(input.model.as_deref(), "model")?;
    label.set(&served.info.name);
    let (detect, settings) = input.options.settings(limits, true, &served.info)?;
    let [source_field, target_field] = &input.fields;
    let source = request::checked_job(limits, &served.info, input.source, detect, source_field)?;
    let target = request::checked_job(limits, &served.info, input.target, detect, target_field)?;
    let (registration, s, tg, detect_seconds) = super::register::register_clouds(
        state,
        served,
        permit,
        (source, target),
        deadline,
        settings,
    )
    .await?;
    let counts = (s.points.len(), tg.points.len());
    Ok(super::register::RegisterResponseBody {
        id: input.id,
        inlier_points: super::register::inlier_points(&registration, &s, &tg),
        registration,
        source_keypoints: counts.0,
        target_keypoints: counts.1,
        detect_seconds,
        model_version: served.info.version.clone(),
    })
}

/// 404 with the Error body the spec promises, naming the path.
async fn not_found(uri: http::Uri) -> Response {
    routing_error(
        StatusCode::NOT_FOUND,
        "not_found",
        format!("path: no route {}", uri.path()),
    )
}

/// 405 with the Error body, naming the method (the `allow` header is axum's).
async fn method_not_allowed(method: http::Method, uri: http::Uri) -> Response {
    routing_error(
        StatusCode::METHOD_NOT_ALLOWED,
        "method_not_allowed",
        format!("method: {method} is not allowed on {}", uri.path()),
    )
}

fn routing_error(status: StatusCode, reason: &'static str, error: String) -> Response {
    let body = ErrorBody {
        error,
        error_type: reason.to_string(),
        status: status.as_u16(),
    };
    (
        status,
        [(super::error::ERROR_TYPE_HEADER, reason)],
        Json(body),
    )
        .into_response()
}

/// The default model, or the one `?name=` names.
async fn model(State(state): State<Arc<AppState>>, request: Request) -> Response {
    let label = model_label(&request);
    let query = request.uri().query().unwrap_or("");
    let name = form_urlencoded::parse(query.as_bytes())
        .find(|(k, _)| k == "name")
        .map(|(_, v)| v.into_owned());
    match state.served(name.as_deref(), "query.name") {
        Ok(m) => {
            label.set(&m.info.name);
            Json(state.body_of(&m.info)).into_response()
        }
        Err(e) => e.into_response(),
    }
}

/// Every served model, in name order, the default one flagged.
async fn models(State(state): State<Arc<AppState>>) -> Json<json::ModelsBody> {
    let models = state
        .models
        .iter()
        .map(|m| json::ServedModelBody {
            model: state.body_of(&m.info),
            default: m.info.name == state.models.default_name(),
            memory_bytes: m.info.memory_bytes,
        })
        .collect();
    Json(json::ModelsBody { models })
}

async fn live() -> Json<json::HealthBody> {
    Json(json::HealthBody {
        status: "alive".into(),
    })
}

async fn ready(State(state): State<Arc<AppState>>) -> Response {
    let phase = state.readiness.phase();
    let status = if phase == Phase::Serving {
        StatusCode::OK
    } else {
        StatusCode::SERVICE_UNAVAILABLE
    };
    (
        status,
        Json(json::HealthBody {
            status: phase.as_str().into(),
        }),
    )
        .into_response()
}

async fn metrics(State(state): State<Arc<AppState>>) -> Response {
    (
        [(header::CONTENT_TYPE, "text/plain; version=0.0.4")],
        state.metrics.render(),
    )
        .into_response()
}

async fn openapi() -> Response {
    ([(header::CONTENT_TYPE, "application/yaml")], OPENAPI_YAML).into_response()
}

async fn require_api_key(
    State(state): State<Arc<AppState>>,
    request: Request,
    next: Next,
) -> Response {
    match state.auth.check(
        request
            .headers()
            .get(header::AUTHORIZATION)
            .map(|v| v.as_bytes()),
    ) {
        Ok(()) => next.run(request).await,
        Err(e) => e.into_response(),
    }
}

/// The slot `track` gave this request for the model it runs on (a fresh one outside `track`).
fn model_label(request: &Request) -> ModelLabel {
    request
        .extensions()
        .get::<ModelLabel>()
        .cloned()
        .unwrap_or_default()
}

/// Records every response in the request histogram, labelled by the model its handler resolved
/// (`ModelLabel`), and failures by reason.
async fn track(State(state): State<Arc<AppState>>, mut request: Request, next: Next) -> Response {
    let started = Instant::now();
    let method = request
        .extensions()
        .get::<MatchedPath>()
        .map_or_else(|| "unmatched".to_string(), |p| p.as_str().to_string());
    let label = ModelLabel::default();
    request.extensions_mut().insert(label.clone());
    let response = next.run(request).await;
    if let Some(failure) = response.extensions().get::<FailureReason>() {
        state.metrics.fail("http", failure.reason);
        failure.log(&method);
    }
    state.metrics.observe_http(
        &method,
        label.get(),
        response.status(),
        started.elapsed().as_secs_f64(),
    );
    response
}

/// The HTTP API; detection and model routes sit behind the API key, health, metrics, the document
/// and the viewer page (whose own calls carry the key) do not.
pub fn router(state: Arc<AppState>) -> Router {
    let guarded = Router::new()
        .route("/v1/detect", post(detect))
        .route("/v1/detect/batch", post(detect_batch))
        .route("/v1/register", post(register))
        .route("/v1/model", get(model))
        .route("/v1/models", get(models))
        .route_layer(middleware::from_fn_with_state(
            state.clone(),
            require_api_key,
        ));
    let body_timeout = Duration::from_millis(state.limits.body_timeout_ms);
    Router::new()
        .merge(guarded)
        .route("/health/live", get(live))
        .route("/health/ready", get(ready))
        .route("/metrics", get(metrics))
        .route("/openapi.yaml", get(openapi))
        .merge(super::viewer::routes())
        .fallback(not_found)
        .method_not_allowed_fallback(method_not_allowed)
        .layer(middleware::from_fn_with_state(state.clone(), linger))
        .layer(middleware::from_fn_with_state(state.clone(), track))
        .layer(
            ServiceBuilder::new()
                .layer(SetRequestIdLayer::x_request_id(MakeRequestUuid))
                .layer(TraceLayer::new_for_http().make_span_with(|r: &http::Request<Body>| {
                    let id = r
                        .headers()
                        .get("x-request-id")
                        .and_then(|v| v.to_str().ok())
                        .unwrap_or("-");
                    tracing::info_span!("http", request_id = %id, method = %r.method(), path = %r.uri().path())
                })
                // 5xx would be logged at ERROR without the message; `track` logs each refusal.
                .on_failure(()))
                .layer(PropagateRequestIdLayer::x_request_id())
                .layer(RequestBodyTimeoutLayer::new(body_timeout)),
        )
        .with_state(state)
}

/// Serves the HTTP API on `listener` until the server's stop signal, then lets open connections
/// finish. hyper's own connection builder rather than `axum::serve`, which sets no header
/// timeout and no HTTP/2 keepalive, so slow or half-open clients could hold connections forever.
pub async fn serve(
    state: Arc<AppState>,
    listener: TcpListener,
    tls: Option<TlsAcceptor>,
) -> Result<(), String> {
    let app = router(state.clone());
    let mut builder = auto::Builder::new(TokioExecutor::new());
    builder
        .http1()
        .timer(TokioTimer::new())
        .header_read_timeout(Duration::from_millis(state.limits.header_timeout_ms));
    builder
        .http2()
        .timer(TokioTimer::new())
        .max_concurrent_streams(state.limits.max_concurrent_streams)
        .keep_alive_interval(Some(Duration::from_secs(30)))
        .keep_alive_timeout(Duration::from_secs(10));
    let graceful = GracefulShutdown::new();
    let stop = state.stop.wait();
    tokio::pin!(stop);
    loop {
        let tcp = tokio::select! {
            accepted = listener.accept() => match accepted {
                Ok((tcp, _)) => tcp,
                Err(e) => {
                    // Out of file descriptors and the like: back off instead of spinning.
                    tracing::warn!(error = %e, "HTTP accept failed");
                    tokio::time::sleep(Duration::from_millis(50)).await;
                    continue;
                }
            },
            () = &mut stop => break,
        };
        // Small JSON answers go out at once rather than waiting on Nagle's algorithm.
        let _ = tcp.set_nodelay(true);
        let service = TowerToHyperService::new(app.clone());
        let (builder, watcher) = (builder.clone(), graceful.watcher());
        let handshake = Duration::from_millis(state.limits.header_timeout_ms);
        let tls = tls.clone();
        tokio::spawn(async move {
            let result = match tls {
                None => {
                    let connection =
                        builder.serve_connection_with_upgrades(TokioIo::new(tcp), service);
                    watcher.watch(connection.into_owned()).await
                }
                // The handshake shares the header timeout, so a silent client cannot hold it open.
                Some(acceptor) => match tokio::time::timeout(handshake, acceptor.accept(tcp)).await
                {
                    Ok(Ok(stream)) => {
                        let connection =
                            builder.serve_connection_with_upgrades(TokioIo::new(stream), service);
                        watcher.watch(connection.into_owned()).await
                    }
                    Ok(Err(e)) => Err(e.into()),
                    Err(_) => Err("TLS handshake timed out".into()),
                },
            };
            if let Err(e) = result {
                tracing::debug!(error = %e, "HTTP connection ended with an error");
            }
        });
    }
    drop(listener);
    graceful.shutdown().await;
    Ok(())
}
