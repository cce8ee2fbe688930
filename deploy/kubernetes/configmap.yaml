# The `usip serve` and `usip client` options (each flag's USIP_* variable; see `usip serve --help`).
apiVersion: v1
kind: ConfigMap
metadata:
  name: usip-serve
data:
  USIP_GRPC_ADDR: "0.0.0.0:50051"
  USIP_HTTP_ADDR: "0.0.0.0:8080"
  USIP_LOG_FORMAT: "json"
  # One compute thread per requested core: the container sees every node core, not its quota.
  USIP_COMPUTE_THREADS: "2"
  USIP_MAX_POINTS: "200000"
  USIP_MAX_BODY_BYTES: "33554432"
  USIP_MAX_BATCH: "16"
  USIP_MAX_CONCURRENT: "64"
  USIP_MAX_STREAM_IN_FLIGHT: "4"
  USIP_MAX_CONCURRENT_STREAMS: "128"
  USIP_MAX_BATCH_CLOUDS: "8"
  USIP_MAX_BATCH_POINTS: "2000000"
  USIP_MAX_QUEUE_DELAY_US: "0"
  USIP_DEFAULT_DEADLINE_MS: "30000"
  USIP_BODY_TIMEOUT_MS: "10000"
  # Close gRPC connections after 5 minutes so clients behind a ClusterIP Service spread again.
  USIP_MAX_CONNECTION_AGE_S: "300"
  # terminationGracePeriodSeconds in deployment.yaml covers preStop (10 s) + this + margin.
  USIP_DRAIN_TIMEOUT_S: "30"
---
apiVersion: v1
kind: ConfigMap
metadata:
  name: usip-client
data:
  # The headless Service: every ready pod's address, balanced by the client itself.
  USIP_SERVER: "usip-grpc:50051"
  USIP_KITTI: "/data/kitti"
  USIP_OUT: "/data/results"
  USIP_KEYPOINTS: "128"
  USIP_CONCURRENCY: "8"
  USIP_WINDOW: "4"
  USIP_RETRIES: "8"
  USIP_RESOLVE_INTERVAL_S: "15"
  # Must equal the Job's completions (job.yaml).
  USIP_SHARD_COUNT: "4"
