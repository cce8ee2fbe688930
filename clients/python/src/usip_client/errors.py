"""The one exception of the client: what the server (or the transport) refused, and why."""

from __future__ import annotations

from typing import Any, Mapping, Optional

#: The metadata key / HTTP header carrying the server's stable reason.
ERROR_TYPE_HEADER = "x-usip-error-type"

#: google.rpc.Code numbers by name, as the server's batch errors carry them.
GRPC_CODES = {
    0: "OK", 1: "CANCELLED", 2: "UNKNOWN", 3: "INVALID_ARGUMENT", 4: "DEADLINE_EXCEEDED",
    5: "NOT_FOUND", 6: "ALREADY_EXISTS", 7: "PERMISSION_DENIED", 8: "RESOURCE_EXHAUSTED",
    9: "FAILED_PRECONDITION", 10: "ABORTED", 11: "OUT_OF_RANGE", 12: "UNIMPLEMENTED",
    13: "INTERNAL", 14: "UNAVAILABLE", 15: "DATA_LOSS", 16: "UNAUTHENTICATED",
}

# The gRPC code the server gives the same error on its other transport (src/serve/error.rs).
_HTTP_TO_GRPC = {
    400: "INVALID_ARGUMENT", 401: "UNAUTHENTICATED", 403: "PERMISSION_DENIED", 404: "NOT_FOUND",
    405: "UNIMPLEMENTED", 408: "DEADLINE_EXCEEDED", 413: "INVALID_ARGUMENT",
    415: "INVALID_ARGUMENT", 422: "INVALID_ARGUMENT", 429: "RESOURCE_EXHAUSTED",
    500: "INTERNAL", 501: "UNIMPLEMENTED", 502: "UNAVAILABLE", 503: "UNAVAILABLE",
    504: "DEADLINE_EXCEEDED",
}


def grpc_code_for_http(status: int) -> str:
    """The gRPC code name the server uses for the error it answers with HTTP `status`."""
    if status in _HTTP_TO_GRPC:
        return _HTTP_TO_GRPC[status]
    return "INVALID_ARGUMENT" if 400 <= status < 500 else "UNKNOWN"


class UsipError(Exception):
    """A request (or one cloud of a batch) the server refused or could not answer.

    code:    the gRPC status code name, on both transports ("INVALID_ARGUMENT",
             "RESOURCE_EXHAUSTED", "UNAVAILABLE", ...); HTTP statuses map as the server maps
             them (400/413/415/422 INVALID_ARGUMENT, 401 UNAUTHENTICATED, 429
             RESOURCE_EXHAUSTED, 503 UNAVAILABLE, 504 DEADLINE_EXCEEDED, 500 INTERNAL).
    reason:  the server's stable machine-readable reason (`x-usip-error-type`, the HTTP body's
             `error_type`), e.g. "keypoint_count", "empty_cloud", "overloaded". Where the server
             sent none (the connection failed, a client-side deadline), the code in lower case,
             e.g. "unavailable", "deadline_exceeded".
    message: the human-readable text; the server's names the field and the limit.
    status:  the HTTP status over HTTP (also for batch items), None over gRPC.
    index:   for an item of `detect_many`, its position in the input; None otherwise.
    request_id: the server's `x-request-id`, when it sent one.
    """

    def __init__(self, code: str, reason: str, message: str, *, status: Optional[int] = None,
                 index: Optional[int] = None, request_id: Optional[str] = None) -> None:
        super().__init__(code, reason, message)
        self.code = code
        self.reason = reason
        self.message = message
        self.status = status
        self.index = index
        self.request_id = request_id

    def __str__(self) -> str:
        where = f"item {self.index}: " if self.index is not None else ""
        return f"{where}{self.code} ({self.reason}): {self.message}"

    def __repr__(self) -> str:
        return (f"UsipError(code={self.code!r}, reason={self.reason!r}, message={self.message!r}"
                + (f", status={self.status}" if self.status is not None else "")
                + (f", index={self.index}" if self.index is not None else "") + ")")

    @property
    def retryable(self) -> bool:
        """Whether the same request may succeed later (overload, unavailability)."""
        return self.code in ("UNAVAILABLE", "RESOURCE_EXHAUSTED")

    # ---- construction from each transport ----

    @classmethod
    def from_rpc_error(cls, error: Any) -> "UsipError":
        """From a `grpc.RpcError` (sync) or `grpc.aio.AioRpcError`."""
        code = error.code()
        name = code.name if code is not None else "UNKNOWN"
        md = _metadata(error.trailing_metadata()) if hasattr(error, "trailing_metadata") else {}
        if hasattr(error, "initial_metadata"):
            md = {**_metadata(error.initial_metadata()), **md}
        reason = md.get(ERROR_TYPE_HEADER) or name.lower()
        return cls(name, reason, error.details() or name, request_id=md.get("x-request-id"))

    @classmethod
    def from_proto_error(cls, error: Any, *, index: Optional[int] = None) -> "UsipError":
        """From a batch item's `usip.v1.Error`."""
        name = GRPC_CODES.get(error.code, str(error.code))
        return cls(name, error.reason or name.lower(), error.message, index=index)

    @classmethod
    def from_http(cls, status: int, body: bytes, headers: Mapping[str, str]) -> "UsipError":
        """From an HTTP error answer: the Error body when it is one, else the status line."""
        import json

        lower = {k.lower(): v for k, v in headers.items()}
        reason = lower.get(ERROR_TYPE_HEADER)
        message = None
        try:
            parsed = json.loads(body.decode("utf-8"))
            if isinstance(parsed, dict):
                message = parsed.get("error")
                reason = parsed.get("error_type") or reason
        except (ValueError, UnicodeDecodeError):
            pass
        code = grpc_code_for_http(status)
        if message is None:
            message = body.decode("utf-8", "replace").strip()[:500] or f"HTTP {status}"
        return cls(code, reason or code.lower(), message, status=status,
                   request_id=lower.get("x-request-id"))

    @classmethod
    def from_error_body(cls, body: Mapping[str, Any], *, index: Optional[int] = None) -> "UsipError":
        """From a batch item's JSON `error` (the Error schema)."""
        status = int(body.get("status", 0)) or None
        code = grpc_code_for_http(status) if status else "UNKNOWN"
        return cls(code, str(body.get("error_type") or code.lower()), str(body.get("error", "")),
                   status=status, index=index)

    def at(self, index: int) -> "UsipError":
        """This error, marked as item `index` of a batch."""
        return UsipError(self.code, self.reason, self.message, status=self.status, index=index,
                         request_id=self.request_id)


def _metadata(md: Any) -> dict[str, str]:
    out: dict[str, str] = {}
    for item in md or ():
        key, value = item[0], item[1]
        if isinstance(value, bytes):
            value = value.decode("utf-8", "replace")
        out[str(key).lower()] = str(value)
    return out
