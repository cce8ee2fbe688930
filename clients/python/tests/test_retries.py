"""Retries against fake servers: gRPC pushback and UNAVAILABLE, HTTP 5xx and 429 Retry-After."""

import asyncio
import json
import threading
import unittest
from concurrent import futures
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

import grpc
import numpy as np

from usip_client import AsyncClient, Client, UsipError
from usip_client._proto import detector_pb2 as pb
from usip_client._proto import detector_pb2_grpc as pb_grpc

MODEL = {"name": "fake", "version": "9", "config": {}, "sha256": "00",
         "limits": {"max_points": 200000, "min_points": 256, "max_keypoints": 256, "max_batch": 16,
                    "max_batch_clouds": 8, "max_batch_points": 2000000,
                    "max_body_bytes": 33554432, "max_concurrent": 64,
                    "max_stream_in_flight": 4}}


class Script:
    """Answers in turn: each entry (code, metadata) fails a call; None succeeds."""

    def __init__(self, *steps):
        self.steps = list(steps)
        self.calls = 0
        self.sizes = []
        self.lock = threading.Lock()

    def next(self):
        with self.lock:
            self.calls += 1
            return self.steps.pop(0) if self.steps else None


class FakeDetector(pb_grpc.KeypointDetectorServicer):
    def __init__(self):
        self.script = Script()

    def _fail(self, context):
        step = self.script.next()
        if step is not None:
            code, md = step
            context.set_trailing_metadata(tuple(md))
            context.abort(code, "scripted failure")

    def GetModel(self, request, context):
        self._fail(context)
        return pb.ModelInfo(name="fake", version="9", limits=pb.Limits(max_batch=16,
                                                                      max_body_bytes=32 << 20))

    def Detect(self, request, context):
        self.script.sizes.append(len(request.cloud.data))
        self._fail(context)
        return pb.DetectResponse(id=request.id, keypoints=[pb.Keypoint(x=1, y=2, z=3, sigma=0.5)],
                                 model_version="9")


class GrpcRetries(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        cls.servicer = FakeDetector()
        cls.server = grpc.server(futures.ThreadPoolExecutor(max_workers=4),
                                 options=[("grpc.max_receive_message_length", 64 << 20)])
        pb_grpc.add_KeypointDetectorServicer_to_server(cls.servicer, cls.server)
        port = cls.server.add_insecure_port("127.0.0.1:0")
        cls.server.start()
        cls.target = f"127.0.0.1:{port}"

    @classmethod
    def tearDownClass(cls):
        cls.server.stop(None)

    def run_script(self, *steps):
        self.servicer.script = Script(*steps)
        return self.servicer.script

    def test_resource_exhausted_with_pushback_is_retried(self):
        s = self.run_script((grpc.StatusCode.RESOURCE_EXHAUSTED, [("grpc-retry-pushback-ms", "20"),
                                                                  ("x-usip-error-type", "overloaded")]))
        with Client(self.target) as c:
            self.assertEqual(c.model().name, "fake")
        self.assertEqual(s.calls, 2)

    def test_resource_exhausted_without_pushback_is_not(self):
        s = self.run_script((grpc.StatusCode.RESOURCE_EXHAUSTED, [("x-usip-error-type", "overloaded")]))
        with Client(self.target) as c, self.assertRaises(UsipError) as e:
            c.model()
        self.assertEqual((e.exception.code, e.exception.reason), ("RESOURCE_EXHAUSTED", "overloaded"))
        self.assertEqual(s.calls, 1)

    def test_pushback_retries_are_bounded(self):
        step = (grpc.StatusCode.RESOURCE_EXHAUSTED, [("grpc-retry-pushback-ms", "1")])
        s = self.run_script(*[step] * 10)
        with Client(self.target, max_retries=2) as c, self.assertRaises(UsipError):
            c.model()
        self.assertEqual(s.calls, 3)

    def test_pushback_past_the_deadline_is_not_waited_for(self):
        s = self.run_script((grpc.StatusCode.RESOURCE_EXHAUSTED, [("grpc-retry-pushback-ms", "5000")]))
        with Client(self.target) as c, self.assertRaises(UsipError):
            c.model(timeout=1.0)
        self.assertEqual(s.calls, 1)

    def test_unavailable_is_retried_by_the_channel_policy_even_for_a_large_cloud(self):
        # 2 MB, past grpcio's default 256 KiB retry buffer
        cloud = np.zeros((130_000, 4), dtype=np.float32)
        s = self.run_script((grpc.StatusCode.UNAVAILABLE, []), (grpc.StatusCode.UNAVAILABLE, []))
        with Client(self.target) as c:
            r = c.detect(cloud, keypoints=1)
        self.assertEqual(s.calls, 3)
        self.assertEqual(s.sizes, [cloud.nbytes] * 3)
        np.testing.assert_array_equal(r.positions, [[1, 2, 3]])

    def test_invalid_argument_is_not_retried(self):
        s = self.run_script((grpc.StatusCode.INVALID_ARGUMENT, [("x-usip-error-type", "keypoint_count")]))
        with Client(self.target) as c, self.assertRaises(UsipError) as e:
            c.detect(np.zeros((300, 3)), keypoints=0)
        self.assertEqual(e.exception.reason, "keypoint_count")
        self.assertEqual(s.calls, 1)

    def test_async_client_retries_pushback(self):
        s = self.run_script((grpc.StatusCode.RESOURCE_EXHAUSTED, [("grpc-retry-pushback-ms", "10")]))

        async def go():
            async with AsyncClient(self.target) as c:
                return await c.detect(np.zeros((300, 3)), keypoints=1)

        self.assertEqual(len(asyncio.run(go())), 1)
        self.assertEqual(s.calls, 2)


class FakeHttp(BaseHTTPRequestHandler):
    script: Script = Script()
    seen: list = []

    def log_message(self, *args):
        pass

    def _answer(self):
        length = int(self.headers.get("content-length") or 0)
        if length:
            self.rfile.read(length)
        FakeHttp.seen.append(dict(self.headers.items()))
        step = FakeHttp.script.next()
        if step is None:
            body, status, headers = json.dumps(MODEL).encode(), 200, {}
        else:
            status, headers, reason = step
            body = json.dumps({"error": "scripted", "error_type": reason, "status": status}).encode()
            headers = {**headers, "x-usip-error-type": reason}
        self.send_response(status)
        self.send_header("content-type", "application/json")
        self.send_header("content-length", str(len(body)))
        for k, v in headers.items():
            self.send_header(k, v)
        self.end_headers()
        self.wfile.write(body)

    do_GET = _answer
    do_POST = _answer


class HttpRetries(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        cls.httpd = ThreadingHTTPServer(("127.0.0.1", 0), FakeHttp)
        threading.Thread(target=cls.httpd.serve_forever, daemon=True).start()
        cls.target = f"127.0.0.1:{cls.httpd.server_address[1]}"

    @classmethod
    def tearDownClass(cls):
        cls.httpd.shutdown()

    def run_script(self, *steps):
        FakeHttp.script = Script(*steps)
        FakeHttp.seen = []
        return FakeHttp.script

    def client(self, **kw):
        return Client(self.target, transport="http", **kw)

    def test_503_then_ok(self):
        s = self.run_script((503, {"retry-after": "0"}, "unavailable"), (502, {}, "bad_gateway"))
        self.assertEqual(self.client().model().name, "fake")
        self.assertEqual(s.calls, 3)

    def test_429_with_retry_after_is_retried_and_without_is_not(self):
        s = self.run_script((429, {"retry-after": "0"}, "overloaded"))
        self.client().model()
        self.assertEqual(s.calls, 2)
        s = self.run_script((429, {}, "overloaded"))
        with self.assertRaises(UsipError) as e:
            self.client().model()
        self.assertEqual((e.exception.code, e.exception.reason, e.exception.status),
                         ("RESOURCE_EXHAUSTED", "overloaded", 429))
        self.assertEqual(s.calls, 1)

    def test_retries_are_bounded(self):
        s = self.run_script(*[(503, {"retry-after": "0"}, "unavailable")] * 10)
        with self.assertRaises(UsipError) as e:
            self.client(max_retries=3).model()
        self.assertEqual(e.exception.code, "UNAVAILABLE")
        self.assertEqual(s.calls, 4)

    def test_client_errors_and_deadline_too_short_are_not_retried(self):
        for step in [(422, {}, "keypoint_count"), (504, {}, "deadline_too_short"),
                     (401, {}, "unauthenticated")]:
            s = self.run_script(step)
            with self.assertRaises(UsipError) as e:
                self.client().model()
            self.assertEqual(e.exception.reason, step[2])
            self.assertEqual(s.calls, 1)

    def test_api_key_and_deadline_headers(self):
        self.run_script()
        self.client(api_key="k3y", timeout=2.5).model()
        h = {k.lower(): v for k, v in FakeHttp.seen[0].items()}
        self.assertEqual(h["authorization"], "Bearer k3y")
        self.assertTrue(0 < int(h["x-request-timeout-ms"]) <= 2500)

    def test_refused_connection_is_unavailable(self):
        with self.assertRaises(UsipError) as e:
            Client("127.0.0.1:9", transport="http", max_retries=1).model()
        self.assertEqual(e.exception.code, "UNAVAILABLE")


if __name__ == "__main__":
    unittest.main()
