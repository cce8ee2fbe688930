"""The gRPC transport (grpcio, sync and asyncio): requests, answers and retries."""

from __future__ import annotations

import asyncio
import json
import time
from pathlib import Path
from typing import (Any, AsyncIterator, Callable, Dict, Iterator, List, Optional, Sequence,
                    Tuple, Union)

import grpc
import numpy as np

from ._proto import detector_pb2 as pb
from ._proto import detector_pb2_grpc as pb_grpc
from .errors import UsipError
from .types import (CandidateResult, Candidates, DetectResult, Features, Limits, ModelInfo,
                    OdometryStep, Registration)

SERVICE = "usip.v1.KeypointDetector"

#: The server's pushback trailer (src/serve/error.rs): milliseconds to wait before a retry.
PUSHBACK_KEY = "grpc-retry-pushback-ms"
#: Longest pushback honoured, in seconds.
MAX_PUSHBACK_S = 30.0

_LAYOUTS = {"xyz": pb.LAYOUT_XYZ, "xyzi": pb.LAYOUT_XYZI}
_DESCRIPTORS = {"fpfh": pb.DESCRIPTOR_FPFH, "shot": pb.DESCRIPTOR_SHOT,
                "learned": pb.DESCRIPTOR_LEARNED}
_DESCRIPTOR_NAMES = {v: k for k, v in _DESCRIPTORS.items()}
_REFINES = {"icp": pb.REFINE_ICP, "none": pb.REFINE_NONE}


def service_config(max_attempts: int = 5) -> str:
    """The channel's retry policy: UNAVAILABLE (server loading, draining, a connection lost) is
    retried by grpcio itself, up to `max_attempts` attempts (gRPC caps it at 5), with
    exponential backoff, or after the server's pushback when it sends one.

    RESOURCE_EXHAUSTED is left out on purpose: grpcio would retry it whether or not the server
    asked for it (and a local message-size failure is RESOURCE_EXHAUSTED too). The client
    retries it itself, only when the server sent `grpc-retry-pushback-ms` (usip does on
    `overloaded` and `deadline_unreachable`), after the time it names.
    """
    method: Dict[str, Any] = {"name": [{"service": SERVICE}]}
    if max_attempts < 2:
        return json.dumps({"methodConfig": [method]})
    return json.dumps({
        "methodConfig": [{
            **method,
            "retryPolicy": {
                "maxAttempts": min(int(max_attempts), 5),
                "initialBackoff": "0.2s",
                "maxBackoff": "5s",
                "backoffMultiplier": 2,
                "retryableStatusCodes": ["UNAVAILABLE"],
            },
        }],
    })


def channel_options(max_attempts: int, extra: Optional[Sequence[Tuple[str, Any]]] = None
                    ) -> List[Tuple[str, Any]]:
    opts: Dict[str, Any] = {
        "grpc.service_config": service_config(max_attempts),
        "grpc.enable_retries": 1 if max_attempts > 1 else 0,
        # a KITTI scan is ~2 MB and a batch tens of MB: grpcio keeps at most this much of a
        # call's request to replay it; past it (256 KiB by default) the call is not retried
        "grpc.per_rpc_retry_buffer_size": 64 << 20,
        "grpc.retry_buffer_size": 256 << 20,
        "grpc.max_send_message_length": -1,
        "grpc.max_receive_message_length": 256 << 20,
    }
    for key, value in extra or ():
        opts[key] = value
    return list(opts.items())


def _pem(value: Union[None, bytes, str, Path]) -> Optional[bytes]:
    """PEM bytes, from bytes as they are or from a file path."""
    if value is None or isinstance(value, bytes):
        return value
    return Path(value).read_bytes()


def credentials(root_certificates: Any, private_key: Any, certificate_chain: Any
                ) -> grpc.ChannelCredentials:
    return grpc.ssl_channel_credentials(
        root_certificates=_pem(root_certificates),
        private_key=_pem(private_key),
        certificate_chain=_pem(certificate_chain),
    )


def pushback_seconds(error: Any) -> Optional[float]:
    """The server's retry pushback of a failed call in seconds; None when absent or negative
    (gRPC: a negative pushback means do not retry)."""
    try:
        md = error.trailing_metadata() or ()
    except Exception:  # noqa: BLE001 - a call without trailers
        return None
    for item in md:
        if str(item[0]).lower() == PUSHBACK_KEY:
            try:
                ms = int(item[1])
            except (TypeError, ValueError):
                return None
            return None if ms < 0 else min(ms / 1000.0, MAX_PUSHBACK_S)
    return None


# ---- requests ----

def cloud(layout: str, data: bytes) -> pb.Cloud:
    return pb.Cloud(layout=_LAYOUTS[layout], data=data)


def detect_options(opts: Dict[str, Any]) -> pb.DetectOptions:
    o = pb.DetectOptions()
    for key in ("keypoint_count", "sigma_threshold", "nms_radius", "seed", "descriptor_radius"):
        if key in opts:
            setattr(o, key, opts[key])
    if "descriptor" in opts:
        o.descriptor = _DESCRIPTORS[opts["descriptor"]]
    if "viewpoint" in opts:
        x, y, z = opts["viewpoint"]
        o.viewpoint.CopyFrom(pb.Viewpoint(x=x, y=y, z=z))
    return o


def detect_request(id: str, layout: str, data: bytes, opts: Dict[str, Any],
                   model: str = "") -> pb.DetectRequest:
    return pb.DetectRequest(id=id, cloud=cloud(layout, data), options=detect_options(opts),
                            model=model)


def register_options(opts: Dict[str, Any]) -> pb.RegisterOptions:
    keys = ("sigma_threshold", "nms_radius", "seed", "descriptor", "descriptor_radius", "viewpoint")
    d: Dict[str, Any] = {k: opts[k] for k in keys if k in opts}
    if "keypoints" in opts:
        d["keypoint_count"] = opts["keypoints"]
    o = pb.RegisterOptions(detect=detect_options(d))
    for key in ("inlier_threshold", "max_iterations", "confidence", "mutual", "ratio",
                "yaw_only", "prior_max_translation", "prior_max_rotation_deg"):
        if key in opts:
            setattr(o, key, opts[key])
    if "refine" in opts:
        o.refine = _REFINES[opts["refine"]]
    if "prior" in opts:
        o.prior.matrix.extend(v for row in opts["prior"] for v in row)
    return o


def register_stream_request(id: str, layout: str, data: bytes, opts: Dict[str, Any],
                            model: str = "") -> pb.RegisterStreamRequest:
    return pb.RegisterStreamRequest(id=id, cloud=cloud(layout, data),
                                    options=register_options(opts), model=model)


def features(f: Any, name: str) -> pb.Features:
    """A stored detection (`Features`, or a `DetectResult` with descriptors) as the message."""
    if isinstance(f, DetectResult):
        f = f.features()
    if not isinstance(f, Features):
        raise TypeError(f"{name} must be Features or a DetectResult with descriptors, "
                        f"got {type(f).__name__}")
    positions = np.asarray(f.positions, dtype=np.float32)
    descriptors = np.asarray(f.descriptors, dtype="<f4")
    k = positions.shape[0] if positions.ndim == 2 else -1
    if positions.ndim != 2 or positions.shape[1] != 3:
        raise ValueError(f"{name}.positions must be (K, 3), got shape {positions.shape}")
    if descriptors.ndim != 2 or descriptors.shape[0] != k:
        raise ValueError(f"{name}.descriptors must be ({k}, D), got shape {descriptors.shape}")
    sigmas = (np.zeros(k, dtype=np.float32) if f.sigmas is None
              else np.asarray(f.sigmas, dtype=np.float32).reshape(-1))
    if sigmas.shape != (k,):
        raise ValueError(f"{name}.sigmas must be ({k},), got shape {sigmas.shape}")
    if f.kind not in _DESCRIPTORS:
        raise ValueError(f"{name}.kind must be one of {tuple(_DESCRIPTORS)}, got {f.kind!r}")
    keypoints = [pb.Keypoint(x=p[0], y=p[1], z=p[2], sigma=s)
                 for p, s in zip(positions.tolist(), sigmas.tolist())]
    return pb.Features(keypoints=keypoints, descriptors=pb.Descriptors(
        kind=_DESCRIPTORS[f.kind], dim=int(descriptors.shape[1]), radius=float(f.radius),
        data=np.ascontiguousarray(descriptors).tobytes()))


class Requests:
    """The requests of a stream, built from the caller's items as grpcio asks for them: an
    item that cannot be sent (a bad cloud, ids that run out) ends the stream there, so the
    server answers the ones sent, and is raised after their answers (`raise_error`)."""

    def __init__(self, items: Any, build: Callable[[int, Any], Any]) -> None:
        self._items = items
        self._build = build
        self.sent = 0
        self.error: Optional[BaseException] = None

    def _next(self, item: Any) -> Any:
        request = self._build(self.sent, item)
        self.sent += 1
        return request

    def __iter__(self) -> Iterator[Any]:
        try:
            for item in self._items:
                yield self._next(item)
        except Exception as e:  # noqa: BLE001 - kept for the caller, after the answers
            self.error = e

    async def __aiter__(self) -> AsyncIterator[Any]:
        try:
            if hasattr(self._items, "__aiter__"):
                async for item in self._items:
                    yield self._next(item)
            else:
                for item in self._items:
                    yield self._next(item)
        except Exception as e:  # noqa: BLE001 - as __iter__
            self.error = e

    def raise_error(self) -> None:
        if self.error is not None:
            raise self.error


# ---- answers ----

def detect_result(r: pb.DetectResponse) -> DetectResult:
    n = len(r.keypoints)
    k = np.array([(p.x, p.y, p.z, p.sigma) for p in r.keypoints], dtype=np.float32).reshape(n, 4)
    descriptors = kind = radius = None
    if r.HasField("descriptors") and r.descriptors.kind != pb.DESCRIPTOR_NONE:
        d = r.descriptors
        descriptors = np.frombuffer(d.data, dtype="<f4").reshape(n, d.dim).astype(np.float32)
        kind, radius = _DESCRIPTOR_NAMES.get(d.kind), float(d.radius)
    return DetectResult(
        positions=np.ascontiguousarray(k[:, :3]),
        sigmas=np.ascontiguousarray(k[:, 3]),
        descriptors=descriptors,
        proposals=int(r.proposals),
        timings={f.name: float(getattr(r.timings, f.name)) for f in pb.Timings.DESCRIPTOR.fields},
        model_version=r.model_version,
        id=r.id,
        descriptor_kind=kind,
        descriptor_radius=radius,
    )


def batch_results(r: pb.DetectBatchResponse) -> List[Union[DetectResult, UsipError]]:
    return [UsipError.from_proto_error(item.error, index=i) if item.HasField("error")
            else detect_result(item) for i, item in enumerate(r.results)]


def registration(r: pb.RegisterResponse) -> Registration:
    info = np.array(r.information, dtype=np.float64)
    return Registration(
        transform=np.array(r.transform, dtype=np.float64).reshape(4, 4),
        inliers=int(r.inliers),
        inlier_ratio=float(r.inlier_ratio),
        correspondences=int(r.correspondences),
        iterations=int(r.iterations),
        fitness=float(r.fitness) if r.HasField("fitness") else None,
        rmse=float(r.rmse) if r.HasField("rmse") else None,
        information=info.reshape(6, 6) if info.size == 36 else np.zeros((6, 6)),
        converged=bool(r.converged),
        reason=r.reason,
        timings={f.name: float(getattr(r.timings, f.name))
                 for f in pb.RegisterTimings.DESCRIPTOR.fields},
        model_version=r.model_version,
        source_keypoints=int(r.source_keypoints),
        target_keypoints=int(r.target_keypoints),
        id=r.id,
    )


def stream_outcome(r: pb.DetectResponse, index: int) -> Union[DetectResult, UsipError]:
    return UsipError.from_proto_error(r.error, index=index) if r.HasField("error") \
        else detect_result(r)


def odometry_outcome(r: pb.RegisterStreamResponse, index: int
                     ) -> Union[OdometryStep, UsipError]:
    if r.HasField("error"):
        return UsipError.from_proto_error(r.error, index=index)
    link = None
    if r.HasField("registration"):
        link = registration(r.registration)
        link.id = r.id
    return OdometryStep(pose=np.array(r.pose, dtype=np.float64).reshape(4, 4), registration=link,
                        extrapolated=bool(r.extrapolated), id=r.id, index=index)


def candidates(r: pb.RegisterCandidatesResponse) -> Candidates:
    results = [CandidateResult(
        registration=registration(c.registration) if c.HasField("registration") else None,
        error=UsipError.from_proto_error(c.error, index=i) if c.HasField("error") else None,
        score=float(c.score), index=i) for i, c in enumerate(r.results)]
    return Candidates(results=results, best=int(r.best) if r.HasField("best") else None, id=r.id)


def model_info(m: pb.ModelInfo) -> ModelInfo:
    try:
        config = json.loads(m.config) if m.config else {}
    except ValueError:
        config = {"raw": m.config}
    limits = Limits(**{f.name: int(getattr(m.limits, f.name)) for f in pb.Limits.DESCRIPTOR.fields})
    return ModelInfo(name=m.name, version=m.version, config=config, sha256=m.sha256, limits=limits,
                     descriptors=list(m.descriptors))


# ---- transports ----

class _Base:
    def __init__(self, target: str, *, api_key: Optional[str], tls: bool,
                 root_certificates: Any, private_key: Any, certificate_chain: Any,
                 max_retries: int, channel_options_: Optional[Sequence[Tuple[str, Any]]],
                 aio: bool) -> None:
        if target.startswith("https://"):
            tls, target = True, target[len("https://"):]
        elif target.startswith(("http://", "grpc://")):
            target = target.split("://", 1)[1]
        target = target.rstrip("/")
        self.target = target
        self.max_retries = max(0, int(max_retries))
        self.metadata: Tuple[Tuple[str, str], ...] = (
            (("authorization", f"Bearer {api_key}"),) if api_key else ())
        opts = channel_options(self.max_retries + 1, channel_options_)
        mod: Any = grpc.aio if aio else grpc
        if tls or root_certificates is not None or certificate_chain is not None:
            creds = credentials(root_certificates, private_key, certificate_chain)
            self.channel = mod.secure_channel(target, creds, options=opts)
        else:
            self.channel = mod.insecure_channel(target, options=opts)
        self.stub = pb_grpc.KeypointDetectorStub(self.channel)

    def _retry_wait(self, error: Any, attempt: int, deadline: Optional[float]) -> Optional[float]:
        """Seconds to wait before retrying a failed call, or None to give up."""
        if error.code() != grpc.StatusCode.RESOURCE_EXHAUSTED or attempt >= self.max_retries:
            return None
        wait = pushback_seconds(error)
        if wait is None or (deadline is not None and time.monotonic() + wait >= deadline):
            return None
        return wait

    @staticmethod
    def _remaining(deadline: Optional[float]) -> Optional[float]:
        return None if deadline is None else max(deadline - time.monotonic(), 0.001)

    @staticmethod
    def size(request: pb.DetectRequest) -> int:
        return request.ByteSize() + 8


class GrpcTransport(_Base):
    """Blocking calls on one grpcio channel."""

    def __init__(self, target: str, **kw: Any) -> None:
        super().__init__(target, aio=False, **kw)

    def _call(self, method: Callable[..., Any], request: Any, timeout: Optional[float]) -> Any:
        deadline = None if timeout is None else time.monotonic() + timeout
        attempt = 0
        while True:
            try:
                return method(request, timeout=self._remaining(deadline), metadata=self.metadata)
            except grpc.RpcError as e:
                wait = self._retry_wait(e, attempt, deadline)
                if wait is None:
                    raise UsipError.from_rpc_error(e) from None
            attempt += 1
            time.sleep(wait)

    def detect(self, request: pb.DetectRequest, timeout: Optional[float]) -> DetectResult:
        return detect_result(self._call(self.stub.Detect, request, timeout))

    def detect_batch(self, requests: List[pb.DetectRequest], timeout: Optional[float],
                     model: str = "") -> List[Union[DetectResult, UsipError]]:
        r = self._call(self.stub.DetectBatch,
                       pb.DetectBatchRequest(requests=requests, model=model), timeout)
        return batch_results(r)

    def register(self, source: Tuple[str, bytes], target: Tuple[str, bytes],
                 opts: Dict[str, Any], id: str, timeout: Optional[float],
                 model: str = "") -> Registration:
        request = pb.RegisterRequest(id=id, source=cloud(*source), target=cloud(*target),
                                     options=register_options(opts), model=model)
        return registration(self._call(self.stub.Register, request, timeout))

    def model(self, timeout: Optional[float], name: str = "") -> ModelInfo:
        request = pb.GetModelRequest(name=name) if name else pb.GetModelRequest()
        return model_info(self._call(self.stub.GetModel, request, timeout))

    def register_features(self, request: pb.RegisterFeaturesRequest, timeout: Optional[float]
                          ) -> Registration:
        return registration(self._call(self.stub.RegisterFeatures, request, timeout))

    def register_candidates(self, request: pb.RegisterCandidatesRequest,
                            timeout: Optional[float]) -> Candidates:
        return candidates(self._call(self.stub.RegisterCandidates, request, timeout))

    def stream(self, rpc: str, requests: Requests, timeout: Optional[float]) -> Iterator[Any]:
        """The answers of a bidirectional stream, one per request, as they arrive; closing the
        iterator early cancels the call."""
        call = getattr(self.stub, rpc)(iter(requests), timeout=timeout, metadata=self.metadata)
        try:
            yield from call
        except grpc.RpcError as e:
            raise UsipError.from_rpc_error(e) from None
        finally:
            call.cancel()
        requests.raise_error()

    def close(self) -> None:
        self.channel.close()


class AsyncGrpcTransport(_Base):
    """Coroutines on one grpc.aio channel."""

    def __init__(self, target: str, **kw: Any) -> None:
        super().__init__(target, aio=True, **kw)

    async def _call(self, method: Callable[..., Any], request: Any, timeout: Optional[float]) -> Any:
        deadline = None if timeout is None else time.monotonic() + timeout
        attempt = 0
        while True:
            try:
                return await method(request, timeout=self._remaining(deadline),
                                    metadata=self.metadata)
            except grpc.aio.AioRpcError as e:
                wait = self._retry_wait(e, attempt, deadline)
                if wait is None:
                    raise UsipError.from_rpc_error(e) from None
            attempt += 1
            await asyncio.sleep(wait)

    async def detect(self, request: pb.DetectRequest, timeout: Optional[float]) -> DetectResult:
        return detect_result(await self._call(self.stub.Detect, request, timeout))

    async def detect_batch(self, requests: List[pb.DetectRequest], timeout: Optional[float],
                           model: str = "") -> List[Union[DetectResult, UsipError]]:
        r = await self._call(self.stub.DetectBatch,
                             pb.DetectBatchRequest(requests=requests, model=model), timeout)
        return batch_results(r)

    async def register(self, source: Tuple[str, bytes], target: Tuple[str, bytes],
                       opts: Dict[str, Any], id: str, timeout: Optional[float],
                       model: str = "") -> Registration:
        request = pb.RegisterRequest(id=id, source=cloud(*source), target=cloud(*target),
                                     options=register_options(opts), model=model)
        return registration(await self._call(self.stub.Register, request, timeout))

    async def model(self, timeout: Optional[float], name: str = "") -> ModelInfo:
        request = pb.GetModelRequest(name=name) if name else pb.GetModelRequest()
        return model_info(await self._call(self.stub.GetModel, request, timeout))

    async def register_features(self, request: pb.RegisterFeaturesRequest,
                                timeout: Optional[float]) -> Registration:
        return registration(await self._call(self.stub.RegisterFeatures, request, timeout))

    async def register_candidates(self, request: pb.RegisterCandidatesRequest,
                                  timeout: Optional[float]) -> Candidates:
        return candidates(await self._call(self.stub.RegisterCandidates, request, timeout))

    async def stream(self, rpc: str, requests: Requests, timeout: Optional[float]
                     ) -> AsyncIterator[Any]:
        """As `GrpcTransport.stream`, on the grpc.aio channel."""
        call = getattr(self.stub, rpc)(requests.__aiter__(), timeout=timeout,
                                       metadata=self.metadata)
        try:
            async for response in call:
                yield response
        except grpc.aio.AioRpcError as e:
            raise UsipError.from_rpc_error(e) from None
        finally:
            call.cancel()
        requests.raise_error()

    async def close(self) -> None:
        await self.channel.close()
