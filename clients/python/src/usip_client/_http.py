"""The HTTP transport (standard library only): the JSON / octet-stream API of openapi.yaml."""

from __future__ import annotations

import email.utils
import http.client
import json
import math
import random
import ssl
import tempfile
import time
import urllib.error
import urllib.parse
import urllib.request
import uuid
from pathlib import Path
from typing import Any, Dict, List, Mapping, Optional, Sequence, Tuple, Union

import numpy as np

from . import _cloud
from ._options import query
from .errors import UsipError
from .types import DetectResult, Limits, ModelInfo, Registration

#: Statuses retried (bounded): 502/503/504 always, 429 only with a Retry-After header.
RETRY_STATUSES = (502, 503, 504)
#: Longest Retry-After honoured, in seconds.
MAX_RETRY_AFTER_S = 30.0
#: Socket timeout when the caller sets no deadline (the server's own default is 30 s).
DEFAULT_SOCKET_TIMEOUT_S = 300.0
#: Extra seconds the socket waits past the deadline for the server's own 504.
SLACK_S = 5.0


def retry_after_seconds(value: Optional[str]) -> Optional[float]:
    """A Retry-After header (seconds or an HTTP date) in seconds, capped; None when absent."""
    if value is None:
        return None
    value = value.strip()
    try:
        seconds = float(value)
    except ValueError:
        try:
            when = email.utils.parsedate_to_datetime(value)
        except (TypeError, ValueError):
            return None
        seconds = when.timestamp() - time.time()
    return min(max(seconds, 0.0), MAX_RETRY_AFTER_S)


def _backoff(attempt: int) -> float:
    return min(0.2 * 2 ** attempt, 5.0) * (0.5 + random.random() / 2)


def _pem_text(value: Union[None, bytes, str, Path]) -> Optional[str]:
    if value is None:
        return None
    if isinstance(value, bytes):
        return value.decode("ascii")
    return Path(value).read_text()


def ssl_context(root_certificates: Any, private_key: Any, certificate_chain: Any) -> ssl.SSLContext:
    ctx = ssl.create_default_context(cadata=_pem_text(root_certificates)) \
        if root_certificates is not None else ssl.create_default_context()
    if certificate_chain is not None:
        # load_cert_chain reads files: write PEM given as bytes to private temporary files
        with tempfile.TemporaryDirectory(prefix="usip-tls-") as tmp:
            def as_file(v: Any, name: str) -> Optional[str]:
                if v is None or not isinstance(v, bytes):
                    return None if v is None else str(v)
                f = Path(tmp) / name
                f.write_bytes(v)
                return str(f)
            ctx.load_cert_chain(as_file(certificate_chain, "chain.pem") or "",
                                as_file(private_key, "key.pem"))
    return ctx


def multipart(fields: Sequence[Tuple[str, Optional[str], str, bytes]]) -> Tuple[bytes, str]:
    """A multipart/form-data body of (name, filename, content type, data) parts, and its type."""
    boundary = f"usip-{uuid.uuid4().hex}"
    out = bytearray()
    for name, filename, ctype, data in fields:
        disposition = f'form-data; name="{name}"' + (f'; filename="{filename}"' if filename else "")
        out += (f"--{boundary}\r\nContent-Disposition: {disposition}\r\n"
                f"Content-Type: {ctype}\r\n\r\n").encode()
        out += data + b"\r\n"
    out += f"--{boundary}--\r\n".encode()
    return bytes(out), f"multipart/form-data; boundary={boundary}"


# ---- answers ----

def detect_result(body: Mapping[str, Any]) -> DetectResult:
    kps = body.get("keypoints") or []
    n = len(kps)
    positions = np.array([k["position"] for k in kps], dtype=np.float32).reshape(n, 3)
    sigmas = np.array([k["sigma"] for k in kps], dtype=np.float32).reshape(n)
    info = body.get("descriptor")
    descriptors = None
    if info:
        descriptors = np.array([k.get("descriptor") or [] for k in kps],
                               dtype=np.float32).reshape(n, int(info["dim"]))
    timings = {k: float(v) for k, v in (body.get("timings") or {}).items()}
    timings.setdefault("describe", 0.0)
    return DetectResult(
        positions=positions, sigmas=sigmas, descriptors=descriptors,
        proposals=int(body.get("proposals", 0)), timings=timings,
        model_version=str(body.get("model_version", "")), id=str(body.get("id") or ""),
        descriptor_kind=info["kind"] if info else None,
        descriptor_radius=float(info["radius"]) if info else None,
    )


def registration(body: Mapping[str, Any]) -> Registration:
    pairs = body.get("inlier_pairs")
    timings = {k: float(v) for k, v in (body.get("timings") or {}).items()}
    timings["detect"] = float(body.get("detect_seconds", 0.0))
    fitness, rmse = body.get("fitness"), body.get("rmse")
    return Registration(
        transform=np.array(body["transform"], dtype=np.float64).reshape(4, 4),
        inliers=int(body["inliers"]),
        inlier_ratio=float(body["inlier_ratio"]),
        correspondences=int(body.get("correspondences", 0)),
        iterations=int(body.get("iterations", 0)),
        fitness=None if fitness is None else float(fitness),
        rmse=None if rmse is None else float(rmse),
        information=np.array(body["information"], dtype=np.float64).reshape(6, 6),
        converged=bool(body["converged"]),
        reason=str(body.get("reason", "")),
        timings=timings,
        model_version=str(body.get("model_version", "")),
        source_keypoints=int(body.get("source_keypoints", 0)),
        target_keypoints=int(body.get("target_keypoints", 0)),
        id=str(body.get("id") or ""),
        inlier_pairs=None if pairs is None else np.array(pairs, dtype=np.int64).reshape(-1, 2),
    )


def model_info(body: Mapping[str, Any]) -> ModelInfo:
    fields = Limits.__dataclass_fields__
    limits = Limits(**{k: int(body["limits"].get(k, 0)) for k in fields})
    return ModelInfo(name=str(body["name"]), version=str(body["version"]),
                     config=dict(body.get("config") or {}), sha256=str(body.get("sha256", "")),
                     limits=limits, descriptors=[str(d) for d in body.get("descriptors") or []])


class HttpTransport:
    """Blocking requests with urllib; each call its own connection."""

    def __init__(self, target: str, *, api_key: Optional[str], tls: bool, root_certificates: Any,
                 private_key: Any, certificate_chain: Any, max_retries: int,
                 channel_options_: Any = None) -> None:
        if "://" not in target:
            tls = tls or root_certificates is not None or certificate_chain is not None
            target = ("https://" if tls else "http://") + target
        self.base = target.rstrip("/")
        self.max_retries = max(0, int(max_retries))
        self.headers: Dict[str, str] = {"accept": "application/json",
                                        "user-agent": "usip-client-python"}
        if api_key:
            self.headers["authorization"] = f"Bearer {api_key}"
        handlers: List[Any] = []
        if self.base.startswith("https://"):
            ctx = ssl_context(root_certificates, private_key, certificate_chain)
            handlers.append(urllib.request.HTTPSHandler(context=ctx))
        self.opener = urllib.request.build_opener(*handlers)

    def request(self, method: str, path: str, *, body: Optional[bytes] = None,
                content_type: Optional[str] = None, params: Optional[Sequence[Tuple[str, str]]] = None,
                timeout: Optional[float] = None) -> Any:
        """The JSON answer of one request, retried on 502/503/504, on 429 with Retry-After and
        on a refused or dropped connection, at most `max_retries` times and within `timeout`."""
        url = self.base + path + (("?" + urllib.parse.urlencode(params)) if params else "")
        deadline = None if timeout is None else time.monotonic() + timeout
        attempt = 0
        while True:
            headers = dict(self.headers)
            if content_type:
                headers["content-type"] = content_type
            socket_timeout = DEFAULT_SOCKET_TIMEOUT_S
            if deadline is not None:
                left = max(deadline - time.monotonic(), 0.001)
                headers["x-request-timeout-ms"] = str(max(1, math.ceil(left * 1000)))
                socket_timeout = left + SLACK_S
            req = urllib.request.Request(url, data=body, headers=headers, method=method)
            wait: Optional[float]
            try:
                with self.opener.open(req, timeout=socket_timeout) as resp:
                    raw = resp.read()
                try:
                    return json.loads(raw)
                except ValueError:
                    raise UsipError("UNKNOWN", "malformed_response",
                                    f"{method} {url}: the answer is not JSON: {raw[:200]!r}") from None
            except urllib.error.HTTPError as e:
                data = e.read()
                error = UsipError.from_http(e.code, data, dict(e.headers.items()))
                after = retry_after_seconds(e.headers.get("retry-after"))
                if e.code == 504 and error.reason == "deadline_too_short":
                    wait = None  # the work itself outlasts the deadline: a retry fails the same way
                elif e.code in RETRY_STATUSES:
                    wait = after if after is not None else _backoff(attempt)
                elif e.code == 429 and after is not None:
                    wait = after
                else:
                    wait = None
            except http.client.HTTPException as e:
                # RemoteDisconnected (the connection dropped) may pass; an answer that is not
                # HTTP (plain HTTP to a TLS port) will not
                error = UsipError("UNAVAILABLE", "unavailable", f"{method} {url}: {e!r}")
                wait = _backoff(attempt) if isinstance(e, ConnectionError) else None
            except (urllib.error.URLError, OSError) as e:
                reason = getattr(e, "reason", e)
                timed_out = isinstance(reason, TimeoutError) or "timed out" in str(reason)
                code = "DEADLINE_EXCEEDED" if timed_out else "UNAVAILABLE"
                error = UsipError(code, code.lower(), f"{method} {url}: {reason}")
                # a refused or dropped connection may come back; a certificate will not
                wait = None if timed_out or isinstance(reason, ssl.SSLError) else _backoff(attempt)
            if (wait is None or attempt >= self.max_retries
                    or (deadline is not None and time.monotonic() + wait >= deadline)):
                raise error
            attempt += 1
            time.sleep(wait)

    # ---- API ----

    def detect(self, layout: str, data: bytes, opts: Dict[str, Any], id: str,
               timeout: Optional[float], model: str = "") -> DetectResult:
        params = query(opts, layout) + ([("model", model)] if model else [])
        body = self.request("POST", "/v1/detect", body=data, content_type="application/octet-stream",
                            params=params, timeout=timeout)
        result = detect_result(body)
        result.id = result.id or id
        return result

    @staticmethod
    def batch_item(id: str, layout: str, data: bytes, opts: Dict[str, Any]) -> bytes:
        """One DetectRequest of a batch as JSON (points x, y, z: the JSON API takes no intensity)."""
        points = _cloud.xyz(layout, data).tolist()
        return json.dumps({"id": id, "points": points, "options": opts},
                          separators=(",", ":")).encode()

    def detect_batch(self, items: List[bytes], timeout: Optional[float], model: str = ""
                     ) -> List[Union[DetectResult, UsipError]]:
        # the batch's model rules its items (which name none)
        named = b',"model":' + json.dumps(model).encode() if model else b""
        body = b'{"requests":[' + b",".join(items) + b"]" + named + b"}"
        answer = self.request("POST", "/v1/detect/batch", body=body,
                              content_type="application/json", timeout=timeout)
        out: List[Union[DetectResult, UsipError]] = []
        for i, item in enumerate(answer["results"]):
            if item.get("error"):
                out.append(UsipError.from_error_body(item["error"], index=i))
            else:
                r = detect_result(item["response"])
                r.id = r.id or str(item.get("id") or "")
                out.append(r)
        return out

    def register(self, source: Tuple[str, bytes], target: Tuple[str, bytes],
                 opts: Dict[str, Any], id: str, timeout: Optional[float],
                 model: str = "") -> Registration:
        (sl, sd), (tl, td) = source, target
        if sl != tl:  # one layout for both parts: x, y, z (the model reads no intensity)
            sl = tl = _cloud.XYZ
            sd, td = _cloud.to_xyz(source[0], sd), _cloud.to_xyz(target[0], td)
        parts = [("source", "source.bin", "application/octet-stream", sd),
                 ("target", "target.bin", "application/octet-stream", td),
                 ("layout", None, "text/plain", sl.encode())]
        if opts:
            parts.append(("options", None, "application/json", json.dumps(opts).encode()))
        if id:
            parts.append(("id", None, "text/plain", id.encode()))
        if model:
            parts.append(("model", None, "text/plain", model.encode()))
        body, ctype = multipart(parts)
        answer = self.request("POST", "/v1/register", body=body, content_type=ctype,
                              timeout=timeout)
        return registration(answer)

    def model(self, timeout: Optional[float], name: str = "") -> ModelInfo:
        params = [("name", name)] if name else None
        return model_info(self.request("GET", "/v1/model", params=params, timeout=timeout))

    def close(self) -> None:
        pass

    @staticmethod
    def size(item: bytes) -> int:
        return len(item) + 1
