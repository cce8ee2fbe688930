"""`Client` (blocking) and `AsyncClient` (asyncio) for the usip keypoint detection service."""

from __future__ import annotations

import asyncio
from typing import (Any, AsyncIterable, AsyncIterator, Callable, Dict, Iterable, Iterator, List,
                    Literal, Optional, Sequence, Tuple, Union)

from . import _cloud, _grpc, _options
from ._cloud import CloudLike
from ._http import HttpTransport
from .errors import UsipError
from .types import Candidates, DetectResult, Limits, ModelInfo, OdometryStep, Registration

Transport = Literal["grpc", "http"]
Errors = Literal["raise", "return"]
Outcome = Union[DetectResult, UsipError]
Step = Union[OdometryStep, UsipError]

#: Bytes kept free under the server's max_body_bytes when a batch is split.
_BODY_MARGIN = 64 << 10


def plan_chunks(sizes: Sequence[int], max_items: int, max_bytes: int) -> List[List[int]]:
    """Consecutive runs of item indices, each at most `max_items` long and `max_bytes` big
    (an item bigger than that alone goes alone, for the server to refuse)."""
    chunks: List[List[int]] = []
    current: List[int] = []
    total = 0
    for i, size in enumerate(sizes):
        if current and (len(current) >= max_items or total + size > max_bytes):
            chunks.append(current)
            current, total = [], 0
        current.append(i)
        total += size
    if current:
        chunks.append(current)
    return chunks


def _settle(results: List[Outcome], errors: Errors) -> List[Any]:
    if errors == "raise":
        for r in results:
            if isinstance(r, UsipError):
                raise r
    return results


def _check_errors(errors: str) -> None:
    if errors not in ("raise", "return"):
        raise ValueError(f"errors must be 'raise' or 'return', got {errors!r}")


def _stream_id(names: Optional[Iterator[Any]], i: int) -> str:
    if names is None:
        return str(i)
    try:
        return str(next(names))
    except StopIteration:
        raise ValueError(f"ids ran out at cloud {i}") from None


def _settle_stream(answers: Iterator[Any], convert: Callable[[Any, int], Any],
                   errors: Errors) -> Iterator[Any]:
    """Each answer converted; with errors="raise" a failed one raises (and ends the stream)."""
    try:
        for i, answer in enumerate(answers):
            outcome = convert(answer, i)
            if errors == "raise" and isinstance(outcome, UsipError):
                raise outcome
            yield outcome
    finally:
        answers.close()  # type: ignore[attr-defined]


async def _settle_async_stream(answers: AsyncIterator[Any], convert: Callable[[Any, int], Any],
                               errors: Errors) -> AsyncIterator[Any]:
    try:
        i = 0
        async for answer in answers:
            outcome = convert(answer, i)
            if errors == "raise" and isinstance(outcome, UsipError):
                raise outcome
            yield outcome
            i += 1
    finally:
        await answers.aclose()  # type: ignore[attr-defined]


class _Common:
    _transport_kind: str

    def __init__(self, target: str, *, transport: Transport = "grpc", api_key: Optional[str] = None,
                 tls: bool = False, root_certificates: Any = None, private_key: Any = None,
                 certificate_chain: Any = None, timeout: Optional[float] = None,
                 max_retries: int = 4,
                 channel_options: Optional[Sequence[Tuple[str, Any]]] = None) -> None:
        if transport not in ("grpc", "http"):
            raise ValueError(f"transport must be 'grpc' or 'http', got {transport!r}")
        self.target = target
        self.transport = transport
        self.timeout = timeout
        self._kw: Dict[str, Any] = dict(
            api_key=api_key, tls=tls, root_certificates=root_certificates,
            private_key=private_key, certificate_chain=certificate_chain,
            max_retries=max_retries, channel_options_=channel_options)
        self._limits: Optional[Limits] = None

    def _timeout(self, timeout: Optional[float]) -> Optional[float]:
        return self.timeout if timeout is None else timeout

    def _prepare(self, clouds: Iterable[CloudLike], ids: Optional[Sequence[str]],
                 opts: Dict[str, Any]) -> Tuple[List[Any], List[int]]:
        items, sizes = [], []
        clouds = list(clouds)
        if ids is not None and len(ids) != len(clouds):
            raise ValueError(f"{len(ids)} ids for {len(clouds)} clouds")
        for i, c in enumerate(clouds):
            layout, data = _cloud.encode(c)
            id = str(ids[i]) if ids is not None else str(i)
            if self.transport == "grpc":
                item: Any = _grpc.detect_request(id, layout, data, opts)
                sizes.append(_grpc._Base.size(item))
            else:
                item = HttpTransport.batch_item(id, layout, data, opts)
                sizes.append(HttpTransport.size(item))
            items.append(item)
        return items, sizes

    def _grpc_only(self, method: str, rpc: str) -> None:
        if self.transport != "grpc":
            raise NotImplementedError(
                f"{method}: usip serves {rpc} over gRPC only (there is no HTTP route for it); "
                "use a client with transport='grpc' on the server's gRPC port")

    def _detect_stream_requests(self, clouds: Any, ids: Optional[Iterable[str]],
                                opts: Dict[str, Any], model: str = "") -> _grpc.Requests:
        names = None if ids is None else iter(ids)

        def build(i: int, cloud: CloudLike) -> Any:
            layout, data = _cloud.encode(cloud)
            return _grpc.detect_request(_stream_id(names, i), layout, data, opts, model)

        return _grpc.Requests(clouds, build)

    def _register_stream_requests(self, clouds: Any, ids: Optional[Iterable[str]],
                                  opts: Dict[str, Any], model: str = "") -> _grpc.Requests:
        names = None if ids is None else iter(ids)

        # the model on every cloud: the server allows repeating it and refuses a change
        def build(i: int, cloud: CloudLike) -> Any:
            layout, data = _cloud.encode(cloud)
            return _grpc.register_stream_request(_stream_id(names, i), layout, data, opts,
                                                 model)

        return _grpc.Requests(clouds, build)

    @staticmethod
    def _candidates_request(source: CloudLike, candidates: Iterable[CloudLike], id: str,
                            opts: Dict[str, Any], model: str = "") -> Any:
        clouds = [_grpc.cloud(*_cloud.encode(c)) for c in candidates]
        return _grpc.pb.RegisterCandidatesRequest(
            id=id, source=_grpc.cloud(*_cloud.encode(source)), candidates=clouds,
            options=_grpc.register_options(opts), model=model)

    @staticmethod
    def _features_request(source: Any, target: Any, id: str, options: Dict[str, Any]) -> Any:
        opts = _options.features_options(options)
        return _grpc.pb.RegisterFeaturesRequest(
            id=id, source=_grpc.features(source, "source"),
            target=_grpc.features(target, "target"), options=_grpc.register_options(opts))

    def _chunks(self, sizes: List[int], limits: Limits) -> List[List[int]]:
        max_bytes = max(limits.max_body_bytes - _BODY_MARGIN, 1)
        return plan_chunks(sizes, max(limits.max_batch, 1), max_bytes)

    @staticmethod
    def _merge(chunk: List[int], got: List[Outcome], out: List[Optional[Outcome]]) -> None:
        if len(got) != len(chunk):
            raise UsipError("INTERNAL", "internal",
                            f"the server answered {len(got)} results for {len(chunk)} clouds")
        for i, r in zip(chunk, got):
            out[i] = r.at(i) if isinstance(r, UsipError) else r


class Client(_Common):
    """A blocking client of `usip serve`.

    target:     "host:port" (gRPC) or "host:port" / "http(s)://host:port" (HTTP).
    transport:  "grpc" (default) or "http" (the JSON API, standard library only).
    api_key:    sent as `authorization: Bearer <key>` (the server's --api-key).
    tls:        TLS on (implied by an https:// target, root_certificates or certificate_chain);
                root_certificates, private_key, certificate_chain: PEM bytes or file paths
                (the latter two for mutual TLS); without root_certificates the system's CAs.
    timeout:    default deadline of each call in seconds (None: the server's default deadline);
                every method also takes `timeout=`.
    max_retries: retries of a call: UNAVAILABLE (gRPC, via grpcio's retry policy; at most 4
                because gRPC caps attempts at 5), RESOURCE_EXHAUSTED with server pushback;
                HTTP 502/503/504, 429 with Retry-After, refused connections.
    channel_options: extra grpcio channel options, e.g. [("grpc.ssl_target_name_override", "usip")].

    Errors the server answers raise `UsipError(code, reason, message)`; bad arguments raise
    TypeError / ValueError before anything is sent.
    """

    def __init__(self, target: str, **kw: Any) -> None:
        super().__init__(target, **kw)
        if self.transport == "grpc":
            self._t: Any = _grpc.GrpcTransport(target, **self._kw)
        else:
            self._t = HttpTransport(target, **self._kw)

    @property
    def stub(self) -> Any:
        """The generated `KeypointDetectorStub` (gRPC only), for calling the RPCs directly."""
        if self.transport != "grpc":
            raise AttributeError("stub: only the gRPC transport has one")
        return self._t.stub

    def close(self) -> None:
        self._t.close()

    def __enter__(self) -> "Client":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def model(self, name: str = "", *, timeout: Optional[float] = None) -> ModelInfo:
        """A served model (`name`, "" = the server's default), the descriptors it serves and
        the server's limits."""
        info = self._t.model(self._timeout(timeout), name)
        self._limits = info.limits
        return info

    def detect(self, cloud: CloudLike, keypoints: Optional[int] = None,
               sigma_threshold: Optional[float] = None, nms_radius: Optional[float] = None,
               seed: Optional[int] = None, descriptor: Optional[str] = None, *,
               descriptor_radius: Optional[float] = None,
               viewpoint: Optional[Sequence[float]] = None, id: str = "",
               model: str = "", timeout: Optional[float] = None) -> DetectResult:
        """Keypoints of one cloud: an (N, 3) / (N, 4) float array, or a KITTI `.bin` path/bytes.

        keypoints: 1..=max_keypoints (server default 128); sigma_threshold: keep sigma below it;
        nms_radius: metres (0 off); seed: equal inputs and seeds give equal keypoints;
        descriptor: None, "fpfh", "shot" or "learned" (a model that ships one: `model().
        descriptors`; descriptor_radius in metres, default 1.5); viewpoint: the sensor's
        (x, y, z) in the cloud's frame, which normals face (default the origin); model: the
        served model that detects ("" = the server's default; an unknown name raises NOT_FOUND
        `unknown_model`).
        """
        opts = _options.detect_options(keypoints, sigma_threshold, nms_radius, seed, descriptor,
                                       descriptor_radius, viewpoint)
        layout, data = _cloud.encode(cloud)
        t = self._timeout(timeout)
        if self.transport == "grpc":
            return self._t.detect(_grpc.detect_request(id, layout, data, opts, model), t)
        return self._t.detect(layout, data, opts, id, t, model)

    def detect_many(self, clouds: Iterable[CloudLike], keypoints: Optional[int] = None,
                    sigma_threshold: Optional[float] = None, nms_radius: Optional[float] = None,
                    seed: Optional[int] = None, descriptor: Optional[str] = None, *,
                    descriptor_radius: Optional[float] = None,
                    viewpoint: Optional[Sequence[float]] = None, ids: Optional[Sequence[str]] = None,
                    errors: Errors = "raise", model: str = "",
                    timeout: Optional[float] = None) -> List[Any]:
        """Keypoints of several clouds with the same options, in input order, by DetectBatch
        (HTTP: POST /v1/detect/batch, which takes x, y, z: intensities are not sent), split into
        as many requests as the server's max_batch and max_body_bytes need (`timeout` is each
        request's).

        One bad cloud does not fail the others: with errors="raise" (default) the first failed
        item raises its UsipError (`.index` is its position); with errors="return" the list
        holds a UsipError in that item's place. Request-level failures always raise. `model`
        detects every cloud, as in `detect`.
        """
        _check_errors(errors)
        opts = _options.detect_options(keypoints, sigma_threshold, nms_radius, seed, descriptor,
                                       descriptor_radius, viewpoint)
        items, sizes = self._prepare(clouds, ids, opts)
        if not items:
            return []
        t = self._timeout(timeout)
        limits = self._limits or self.model(timeout=t).limits
        out: List[Optional[Outcome]] = [None] * len(items)
        for chunk in self._chunks(sizes, limits):
            self._merge(chunk, self._t.detect_batch([items[i] for i in chunk], t, model), out)
        return _settle([r for r in out if r is not None], errors)

    def register(self, source: CloudLike, target: CloudLike, *, id: str = "",
                 model: str = "", timeout: Optional[float] = None,
                 **options: Any) -> Registration:
        """The pose of `source` in `target`'s frame (both detected in one pass, descriptors
        matched, RANSAC, point-to-plane ICP), both detected by the served `model` ("" = the
        server's default; an unknown name raises NOT_FOUND `unknown_model`). Options (all
        optional): keypoints (default 256), sigma_threshold, nms_radius, seed, descriptor
        (default: the model's learned one where it ships one, else "fpfh"; "shot"), descriptor_radius, inlier_threshold, max_iterations,
        confidence, mutual, ratio, refine ("icp" / "none"), yaw_only, prior (4x4),
        prior_max_translation, prior_max_rotation_deg, viewpoint (x, y, z).
        """
        opts = _options.register_options(options)
        s, tg = _cloud.encode(source), _cloud.encode(target)
        return self._t.register(s, tg, opts, id, self._timeout(timeout), model)

    def detect_stream(self, clouds: Iterable[CloudLike], keypoints: Optional[int] = None,
                      sigma_threshold: Optional[float] = None, nms_radius: Optional[float] = None,
                      seed: Optional[int] = None, descriptor: Optional[str] = None, *,
                      descriptor_radius: Optional[float] = None,
                      viewpoint: Optional[Sequence[float]] = None,
                      ids: Optional[Iterable[str]] = None, errors: Errors = "raise",
                      model: str = "", timeout: Optional[float] = None) -> Iterator[Outcome]:
        """Keypoints of a sequence of clouds over one DetectStream (gRPC only): an iterator of
        `DetectResult`, one per cloud in order, each as soon as the server answers it, while
        `clouds` (any iterable, read as the server takes them: at most max_stream_in_flight
        unanswered) is still being sent. Each answer equals `detect` of that cloud.

        ids default to "0", "1", ...; `timeout` is the whole stream's deadline. A cloud the
        server refuses does not end the stream: with errors="raise" its UsipError (`.index`)
        is raised there, with errors="return" it is yielded in its place. A cloud that cannot
        be sent (a bad array) ends the stream after the answers before it, then raises.
        Stopping the iteration early cancels the stream. `model` detects every cloud, as in
        `detect`.
        """
        self._grpc_only("detect_stream", "DetectStream")
        _check_errors(errors)
        opts = _options.detect_options(keypoints, sigma_threshold, nms_radius, seed, descriptor,
                                       descriptor_radius, viewpoint)
        requests = self._detect_stream_requests(clouds, ids, opts, model)
        answers = self._t.stream("DetectStream", requests, self._timeout(timeout))
        return _settle_stream(answers, _grpc.stream_outcome, errors)

    def register_stream(self, clouds: Iterable[CloudLike], *, ids: Optional[Iterable[str]] = None,
                        model: str = "", errors: Errors = "raise",
                        timeout: Optional[float] = None, **options: Any) -> Iterator[Step]:
        """Odometry over one RegisterStream (gRPC only): consecutive clouds in, an iterator of
        `OdometryStep` out, one per cloud in order: its `pose` (4x4) in the first cloud's frame
        and its `registration` onto the cloud before it (None for the first). Options are
        `register`'s, sent with every cloud (the descriptor must not change along a stream);
        `model` detects every cloud ("" = the server's default; one stream keeps one model).

        A refused cloud is skipped by the server (the next registers onto the last good one):
        with errors="raise" its UsipError is raised there, with errors="return" it is yielded
        in its place. `ids` and `timeout` as in `detect_stream`.
        """
        self._grpc_only("register_stream", "RegisterStream")
        _check_errors(errors)
        opts = _options.register_options(options)
        requests = self._register_stream_requests(clouds, ids, opts, model)
        answers = self._t.stream("RegisterStream", requests, self._timeout(timeout))
        return _settle_stream(answers, _grpc.odometry_outcome, errors)

    def register_candidates(self, source: CloudLike, candidates: Iterable[CloudLike], *,
                            id: str = "", model: str = "", timeout: Optional[float] = None,
                            **options: Any) -> Candidates:
        """`source` registered onto each candidate (loop-closure verification; gRPC only):
        every cloud detected in one pass, one `CandidateResult` per candidate in order (its
        `registration`, or the `error` of a refused candidate, and its `score`: RANSAC inliers
        when converged, else 0), and `best`, the converged candidate with the highest score.
        At most the server's max_batch - 1 candidates. `model` and options as `register`.
        """
        self._grpc_only("register_candidates", "RegisterCandidates")
        request = self._candidates_request(source, candidates, id,
                                           _options.register_options(options), model)
        return self._t.register_candidates(request, self._timeout(timeout))

    def register_features(self, source: Any, target: Any, *, id: str = "",
                          timeout: Optional[float] = None, **options: Any) -> Registration:
        """The pose of `source` in `target`'s frame from stored detections (gRPC only): each a
        `Features` or a `DetectResult` that carries descriptors (`detect(..., descriptor=
        "fpfh")`), of the same kind on both sides. Matching and RANSAC as `register`, without
        ICP (the clouds are not sent), so `fitness` and `rmse` are None. Options: `register`'s
        but the detection ones (keypoints, sigma_threshold, nms_radius, seed, descriptor,
        descriptor_radius), which raise TypeError.
        """
        self._grpc_only("register_features", "RegisterFeatures")
        request = self._features_request(source, target, id, options)
        return self._t.register_features(request, self._timeout(timeout))


class AsyncClient(_Common):
    """The asyncio client: the methods of `Client` as coroutines.

    gRPC runs on a grpc.aio channel (create the client inside the running event loop); the HTTP
    transport runs the blocking client in a worker thread (asyncio.to_thread).
    """

    def __init__(self, target: str, **kw: Any) -> None:
        super().__init__(target, **kw)
        if self.transport == "grpc":
            self._t: Any = _grpc.AsyncGrpcTransport(target, **self._kw)
        else:
            self._t = HttpTransport(target, **self._kw)

    @property
    def stub(self) -> Any:
        """The generated stub on the grpc.aio channel (gRPC only)."""
        if self.transport != "grpc":
            raise AttributeError("stub: only the gRPC transport has one")
        return self._t.stub

    async def _run(self, name: str, *args: Any) -> Any:
        fn = getattr(self._t, name)
        if self.transport == "grpc":
            return await fn(*args)
        return await asyncio.to_thread(fn, *args)

    async def close(self) -> None:
        if self.transport == "grpc":
            await self._t.close()

    async def __aenter__(self) -> "AsyncClient":
        return self

    async def __aexit__(self, *exc: Any) -> None:
        await self.close()

    async def model(self, name: str = "", *, timeout: Optional[float] = None) -> ModelInfo:
        info = await self._run("model", self._timeout(timeout), name)
        self._limits = info.limits
        return info

    async def detect(self, cloud: CloudLike, keypoints: Optional[int] = None,
                     sigma_threshold: Optional[float] = None, nms_radius: Optional[float] = None,
                     seed: Optional[int] = None, descriptor: Optional[str] = None, *,
                     descriptor_radius: Optional[float] = None,
                     viewpoint: Optional[Sequence[float]] = None, id: str = "",
                     model: str = "", timeout: Optional[float] = None) -> DetectResult:
        opts = _options.detect_options(keypoints, sigma_threshold, nms_radius, seed, descriptor,
                                       descriptor_radius, viewpoint)
        layout, data = _cloud.encode(cloud)
        t = self._timeout(timeout)
        if self.transport == "grpc":
            return await self._t.detect(_grpc.detect_request(id, layout, data, opts, model), t)
        return await self._run("detect", layout, data, opts, id, t, model)

    async def detect_many(self, clouds: Iterable[CloudLike], keypoints: Optional[int] = None,
                          sigma_threshold: Optional[float] = None,
                          nms_radius: Optional[float] = None, seed: Optional[int] = None,
                          descriptor: Optional[str] = None, *,
                          descriptor_radius: Optional[float] = None,
                          viewpoint: Optional[Sequence[float]] = None,
                          ids: Optional[Sequence[str]] = None, errors: Errors = "raise",
                          model: str = "", timeout: Optional[float] = None) -> List[Any]:
        _check_errors(errors)
        opts = _options.detect_options(keypoints, sigma_threshold, nms_radius, seed, descriptor,
                                       descriptor_radius, viewpoint)
        items, sizes = self._prepare(clouds, ids, opts)
        if not items:
            return []
        t = self._timeout(timeout)
        limits = self._limits or (await self.model(timeout=t)).limits
        out: List[Optional[Outcome]] = [None] * len(items)
        for chunk in self._chunks(sizes, limits):
            got = await self._run("detect_batch", [items[i] for i in chunk], t, model)
            self._merge(chunk, got, out)
        return _settle([r for r in out if r is not None], errors)

    async def register(self, source: CloudLike, target: CloudLike, *, id: str = "",
                       model: str = "", timeout: Optional[float] = None,
                       **options: Any) -> Registration:
        opts = _options.register_options(options)
        s, tg = _cloud.encode(source), _cloud.encode(target)
        return await self._run("register", s, tg, opts, id, self._timeout(timeout), model)

    def detect_stream(self, clouds: Union[Iterable[CloudLike], AsyncIterable[CloudLike]],
                      keypoints: Optional[int] = None, sigma_threshold: Optional[float] = None,
                      nms_radius: Optional[float] = None, seed: Optional[int] = None,
                      descriptor: Optional[str] = None, *,
                      descriptor_radius: Optional[float] = None,
                      viewpoint: Optional[Sequence[float]] = None,
                      ids: Optional[Iterable[str]] = None, errors: Errors = "raise",
                      model: str = "", timeout: Optional[float] = None) -> AsyncIterator[Outcome]:
        """`Client.detect_stream` as an async iterator (`async for r in a.detect_stream(...)`);
        `clouds` may be an async iterable too."""
        self._grpc_only("detect_stream", "DetectStream")
        _check_errors(errors)
        opts = _options.detect_options(keypoints, sigma_threshold, nms_radius, seed, descriptor,
                                       descriptor_radius, viewpoint)
        requests = self._detect_stream_requests(clouds, ids, opts, model)
        answers = self._t.stream("DetectStream", requests, self._timeout(timeout))
        return _settle_async_stream(answers, _grpc.stream_outcome, errors)

    def register_stream(self, clouds: Union[Iterable[CloudLike], AsyncIterable[CloudLike]], *,
                        ids: Optional[Iterable[str]] = None, model: str = "",
                        errors: Errors = "raise", timeout: Optional[float] = None,
                        **options: Any) -> AsyncIterator[Step]:
        """`Client.register_stream` as an async iterator; `clouds` may be an async iterable."""
        self._grpc_only("register_stream", "RegisterStream")
        _check_errors(errors)
        opts = _options.register_options(options)
        requests = self._register_stream_requests(clouds, ids, opts, model)
        answers = self._t.stream("RegisterStream", requests, self._timeout(timeout))
        return _settle_async_stream(answers, _grpc.odometry_outcome, errors)

    async def register_candidates(self, source: CloudLike, candidates: Iterable[CloudLike], *,
                                  id: str = "", model: str = "",
                                  timeout: Optional[float] = None,
                                  **options: Any) -> Candidates:
        self._grpc_only("register_candidates", "RegisterCandidates")
        request = self._candidates_request(source, candidates, id,
                                           _options.register_options(options), model)
        return await self._t.register_candidates(request, self._timeout(timeout))

    async def register_features(self, source: Any, target: Any, *, id: str = "",
                                timeout: Optional[float] = None, **options: Any) -> Registration:
        self._grpc_only("register_features", "RegisterFeatures")
        request = self._features_request(source, target, id, options)
        return await self._t.register_features(request, self._timeout(timeout))
