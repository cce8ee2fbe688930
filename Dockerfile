# syntax=docker/dockerfile:1.7
# usip serve: build with `docker build -t usip .` from the repository root (models/kitti-hdl64 must
# hold the shipped model: manifest.json + weights.bpk).

# ---- build: the release binary; no system packages needed (protox compiles the proto in Rust;
# ring's C and assembly build with the image's gcc) ----
FROM rust:1.95-slim-bookworm AS build
WORKDIR /src
COPY Cargo.toml Cargo.lock build.rs openapi.yaml ./
COPY proto ./proto
COPY src ./src
# The registry, git checkouts and target dir persist across builds; the binary is copied out of
# the cached target dir because cache mounts are not part of the image.
RUN --mount=type=cache,target=/usr/local/cargo/registry,sharing=locked \
    --mount=type=cache,target=/usr/local/cargo/git,sharing=locked \
    --mount=type=cache,target=/src/target,sharing=locked \
    cargo build --release --locked --bin usip \
    && install -D -m 0755 target/release/usip /out/usip

# ---- runtime: the binary and the shipped model, run as a non-root user ----
FROM debian:bookworm-slim AS runtime
# A fixed numeric uid/gid so Kubernetes `runAsNonRoot` can verify it without /etc/passwd lookups.
RUN groupadd --system --gid 10001 usip \
    && useradd --system --uid 10001 --gid usip --no-create-home --home-dir /nonexistent \
       --shell /usr/sbin/nologin usip
COPY --from=build /out/usip /usr/local/bin/usip
# The shipped models, one folder each (`--models /usr/share/usip/models`); default_model_dir()
# looks in models/default, an alias of the default model's folder, when USIP_MODEL is unset.
COPY models/kitti-hdl64 /usr/share/usip/models/kitti-hdl64
COPY models/lidar-spinning /usr/share/usip/models/lidar-spinning
COPY models/oxford-submap /usr/share/usip/models/oxford-submap
RUN ln -s kitti-hdl64 /usr/share/usip/models/default
# Nothing is written at run time: logs go to stdout, so the root filesystem may be read-only;
# /tmp is the only scratch place (mount an emptyDir there in Kubernetes).
ENV USIP_GRPC_ADDR=0.0.0.0:50051 \
    USIP_HTTP_ADDR=0.0.0.0:8080 \
    USIP_LOG_FORMAT=json \
    TMPDIR=/tmp
USER 10001:10001
WORKDIR /tmp
# 50051: gRPC (KeypointDetector, grpc.health.v1, reflection); 8080: HTTP API, /metrics, /health/*.
EXPOSE 50051 8080
# The gRPC health service of the detector itself (NOT_SERVING while loading and draining), probed
# by the binary: slim images have no curl, and installing one only for this would grow the image.
HEALTHCHECK --interval=10s --timeout=5s --start-period=60s --retries=3 \
    CMD ["usip", "probe", "--timeout-s", "4"]
ENTRYPOINT ["usip", "serve"]
