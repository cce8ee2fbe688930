//! Prometheus metrics, served as text on the HTTP port's `/metrics`.

use prometheus::{
    Encoder, Histogram, HistogramOpts, HistogramVec, IntCounter, IntCounterVec, IntGauge,
    IntGaugeVec, Opts, Registry, TextEncoder, exponential_buckets,
};

use crate::detect::StageTimings;

use super::model_info::ModelInfo;

/// Every metric the server exports, on a registry of its own (so several servers can share a process).
#[derive(Clone)]
pub struct Metrics {
    registry: Registry,
    /// Labels transport (grpc|http), method, model, grpc_code (canonical name, gRPC only) and
    /// http_status (number, HTTP only): one vocabulary a label, never both in one. `model` is
    /// the served model that ran the request ([`ModelLabel`]), "" for one that ran none.
    pub request_duration: HistogramVec,
    /// Time from admission to the start of the forward pass.
    pub queue_duration: Histogram,
    /// Labels model and stage: preprocess, normals, sampling, grouping, network, select (per cloud) and batch (a whole pass).
    pub inference_duration: HistogramVec,
    /// Clouds per forward pass; its count is the number of passes.
    pub batch_clouds: Histogram,
    /// Points per cloud as received.
    pub cloud_points: Histogram,
    /// Clouds admitted and not yet answered.
    pub in_flight: IntGauge,
    /// Clouds waiting in the batcher's queue.
    pub queue_depth: IntGauge,
    /// Labels transport (grpc|http|engine) and reason ([`super::ServeError::reason`], or `cancelled`).
    pub failures: IntCounterVec,
    /// Constant 1, labelled name, version and sha256: one series per served model.
    pub model_info: IntGaugeVec,
    /// Bytes of each served model's weights (its weights file), labelled model.
    pub model_memory: IntGaugeVec,
    /// Times the idle server handed its freed heap memory back to the kernel (`--trim-after-idle-s`).
    pub heap_trims: IntCounter,
}

impl Default for Metrics {
    fn default() -> Self {
        Self::new()
    }
}

impl Metrics {
    pub fn new() -> Self {
        // Fine where detections fall (10-100 ms), so 10, 20, 30, 50 and 80 ms land apart; a
        // doubling series put 30-60 ms into two buckets.
        let seconds = vec![
            0.0005, 0.001, 0.002, 0.005, 0.01, 0.015, 0.02, 0.025, 0.03, 0.04, 0.05, 0.06, 0.07,
            0.08, 0.1, 0.125, 0.15, 0.2, 0.3, 0.5, 0.75, 1.0, 2.0, 5.0, 10.0, 30.0,
        ];
        let request_duration = HistogramVec::new(
            HistogramOpts::new(
                "usip_request_duration_seconds",
                "Time from request arrival to response",
            )
            .buckets(seconds.clone()),
            &["transport", "method", "model", "grpc_code", "http_status"],
        )
        .expect("static metric");
        let queue_duration = Histogram::with_opts(
            HistogramOpts::new(
                "usip_queue_duration_seconds",
                "Time a cloud waited in the batch queue",
            )
            .buckets(seconds.clone()),
        )
        .expect("static metric");
        let inference_duration = HistogramVec::new(
            HistogramOpts::new(
                "usip_inference_duration_seconds",
                "Time per detection stage; stage=batch is one whole forward pass",
            )
            .buckets(seconds),
            &["model", "stage"],
        )
        .expect("static metric");
        let batch_clouds = Histogram::with_opts(
            HistogramOpts::new("usip_batch_clouds", "Clouds per forward pass")
                .buckets(exponential_buckets(1.0, 2.0, 8).expect("static buckets")),
        )
        .expect("static metric");
        let cloud_points = Histogram::with_opts(
            HistogramOpts::new("usip_cloud_points", "Points per received cloud")
                .buckets(exponential_buckets(1024.0, 2.0, 10).expect("static buckets")),
        )
        .expect("static metric");
        let in_flight = IntGauge::new(
            "usip_requests_in_flight",
            "Clouds admitted and not yet answered",
        )
        .expect("static metric");
        let heap_trims = IntCounter::new(
            "usip_heap_trims_total",
            "Times the idle server handed its freed heap memory back to the kernel",
        )
        .expect("static metric");
        let queue_depth = IntGauge::new("usip_queue_depth", "Clouds waiting in the batch queue")
            .expect("static metric");
        let failures = IntCounterVec::new(
            Opts::new("usip_request_failures_total", "Failed requests by reason"),
            &["transport", "reason"],
        )
        .expect("static metric");
        let model_info = IntGaugeVec::new(
            Opts::new("usip_model_info", "The served model (value is always 1)"),
            &["name", "version", "sha256"],
        )
        .expect("static metric");
        let model_memory = IntGaugeVec::new(
            Opts::new(
                "usip_model_memory_bytes",
                "Bytes of a served model's weights (the size of its weights file)",
            ),
            &["model"],
        )
        .expect("static metric");
        let registry = Registry::new();
        for m in [
            Box::new(request_duration.clone()) as Box<dyn prometheus::core::Collector>,
            Box::new(queue_duration.clone()),
            Box::new(inference_duration.clone()),
            Box::new(batch_clouds.clone()),
            Box::new(cloud_points.clone()),
            Box::new(in_flight.clone()),
            Box::new(queue_depth.clone()),
            Box::new(failures.clone()),
            Box::new(model_info.clone()),
            Box::new(model_memory.clone()),
            Box::new(heap_trims.clone()),
        ] {
            registry.register(m).expect("metric names are unique");
        }
        Self {
            registry,
            request_duration,
            queue_duration,
            inference_duration,
            batch_clouds,
            cloud_points,
            in_flight,
            queue_depth,
            failures,
            model_info,
            model_memory,
            heap_trims,
        }
    }

    pub fn set_model(&self, model: &ModelInfo) {
        self.model_info
            .with_label_values(&[&model.name, &model.version, &model.sha256])
            .set(1);
        self.model_memory
            .with_label_values(&[&model.name])
            .set(i64::try_from(model.memory_bytes).unwrap_or(i64::MAX));
    }

    /// One finished gRPC call, labelled by its served model (see [`ModelLabel`]) and its
    /// canonical code name (`OK`, `INVALID_ARGUMENT`).
    pub fn observe_grpc(&self, method: &str, model: &str, code: tonic::Code, seconds: f64) {
        self.request_duration
            .with_label_values(&["grpc", method, model, grpc_code_name(code), ""])
            .observe(seconds);
    }

    /// One finished HTTP request, labelled by its served model and its status number.
    pub fn observe_http(&self, route: &str, model: &str, status: http::StatusCode, seconds: f64) {
        self.request_duration
            .with_label_values(&["http", route, model, "", status.as_str()])
            .observe(seconds);
    }

    pub fn fail(&self, transport: &str, reason: &str) {
        self.failures.with_label_values(&[transport, reason]).inc();
    }

    /// Records one cloud's stage times under its model's name.
    pub fn observe_stages(&self, model: &str, t: &StageTimings) {
        for (stage, s) in [
            ("preprocess", t.preprocess),
            ("normals", t.normals),
            ("sampling", t.sampling),
            ("grouping", t.grouping),
            ("network", t.network),
            ("select", t.select),
        ] {
            self.inference_duration
                .with_label_values(&[model, stage])
                .observe(s);
        }
        // Only detections that asked for descriptors spent time describing.
        if t.describe > 0.0 {
            self.inference_duration
                .with_label_values(&[model, "describe"])
                .observe(t.describe);
        }
    }

    /// Records a registration's stages after the detections.
    pub fn observe_registration(&self, model: &str, t: &crate::register::RegisterTimings) {
        for (stage, s) in [
            ("matching", t.matching),
            ("ransac", t.ransac),
            ("refine", t.refine),
        ] {
            self.inference_duration
                .with_label_values(&[model, stage])
                .observe(s);
        }
    }

    /// The Prometheus text exposition of every metric.
    pub fn render(&self) -> String {
        let mut out = Vec::new();
        // Encoding our own well-formed families into a Vec cannot fail.
        TextEncoder::new()
            .encode(&self.registry.gather(), &mut out)
            .ok();
        String::from_utf8(out).unwrap_or_default()
    }
}

/// The served model a request runs on, for the request histogram's `model` label: a handler
/// sets it as soon as the request's name (or the default) resolves to a served model, so the
/// label holds served names only and nothing a caller typed (bounded cardinality). A request
/// refused before that (admission, an unknown name, a body that does not parse) or that runs no
/// model (health, ListModels, RegisterFeatures) keeps "": labelling it with the default model
/// would mix refusals that cost microseconds into that model's latencies.
#[derive(Debug, Clone, Default)]
pub struct ModelLabel(std::sync::Arc<std::sync::OnceLock<String>>);

impl ModelLabel {
    /// The first model set wins (a request runs on one).
    pub fn set(&self, model: &str) {
        let _ = self.0.set(model.to_string());
    }

    pub fn get(&self) -> &str {
        self.0.get().map_or("", String::as_str)
    }
}

/// The canonical upper-case name of a gRPC code, as grpc-status documents and other gRPC
/// servers' metrics spell it (tonic's Debug form is `InvalidArgument`).
pub fn grpc_code_name(code: tonic::Code) -> &'static str {
    use tonic::Code::*;
    match code {
        Ok => "OK",
        Cancelled => "CANCELLED",
        Unknown => "UNKNOWN",
        InvalidArgument => "INVALID_ARGUMENT",
        DeadlineExceeded => "DEADLINE_EXCEEDED",
        NotFound => "NOT_FOUND",
        AlreadyExists => "ALREADY_EXISTS",
        PermissionDenied => "PERMISSION_DENIED",
        ResourceExhausted => "RESOURCE_EXHAUSTED",
        FailedPrecondition => "FAILED_PRECONDITION",
        Aborted => "ABORTED",
        OutOfRange => "OUT_OF_RANGE",
        Unimplemented => "UNIMPLEMENTED",
        Internal => "INTERNAL",
        Unavailable => "UNAVAILABLE",
        DataLoss => "DATA_LOSS",
        Unauthenticated => "UNAUTHENTICATED",
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_model_label_keeps_the_first_model_and_starts_empty() {
        let l = ModelLabel::default();
        assert_eq!(l.get(), "");
        let shared = l.clone();
        shared.set("alpha");
        l.set("beta");
        assert_eq!(l.get(), "alpha");
    }

    #[test]
    fn renders_every_family_with_labels() {
        let m = Metrics::new();
        m.set_model(&ModelInfo::for_tests(1, 8));
        m.observe_grpc("Detect", "test-echo", tonic::Code::InvalidArgument, 0.01);
        m.observe_http("/v1/detect", "", http::StatusCode::PAYLOAD_TOO_LARGE, 0.01);
        m.fail("http", "overloaded");
        m.batch_clouds.observe(3.0);
        m.observe_stages("test-echo", &StageTimings::default());
        let text = m.render();
        for needle in [
            "usip_request_duration_seconds_bucket{grpc_code=\"INVALID_ARGUMENT\",http_status=\"\",method=\"Detect\",model=\"test-echo\",transport=\"grpc\"",
            "usip_request_duration_seconds_bucket{grpc_code=\"\",http_status=\"413\",method=\"/v1/detect\",model=\"\",transport=\"http\"",
            "usip_request_failures_total{reason=\"overloaded\",transport=\"http\"} 1",
            "usip_batch_clouds_count 1",
            "usip_inference_duration_seconds_count{model=\"test-echo\",stage=\"network\"} 1",
            "usip_model_info{name=\"test-echo\"",
            "usip_model_memory_bytes{model=\"test-echo\"} 0",
            "usip_requests_in_flight 0",
            "usip_queue_depth 0",
            "usip_heap_trims_total 0",
        ] {
            assert!(text.contains(needle), "missing {needle} in\n{text}");
        }
    }
}
