"""Every call that detects sends the served model it names, over gRPC and HTTP, as recorded by
servers that answer from what arrives; model descriptions carry the descriptors served."""

import asyncio
import json
import threading
import unittest
import urllib.parse
from concurrent import futures
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

import grpc
import numpy as np

from usip_client import AsyncClient, Client, _grpc, _options
from usip_client._proto import detector_pb2 as pb
from usip_client._proto import detector_pb2_grpc as pb_grpc

CLOUD = np.arange(12, dtype=np.float32).reshape(4, 3)
LIMITS = {"max_points": 1000, "min_points": 1, "max_keypoints": 8, "max_batch": 16,
          "max_batch_clouds": 8, "max_batch_points": 10000, "max_body_bytes": 1 << 20,
          "max_concurrent": 4, "max_stream_in_flight": 4}
DESCRIPTORS = {"": ["fpfh", "shot"], "tiny": ["fpfh", "shot", "learned"]}


def answer(id, model):
    # the model that ran is echoed as the version, so a result tells where it went
    return pb.DetectResponse(id=id, keypoints=[pb.Keypoint(x=1, y=2, z=3, sigma=0.5)],
                             model_version=model or "default")


class Recorder(pb_grpc.KeypointDetectorServicer):
    """Records the `model` of every message it is sent, by RPC."""

    def __init__(self):
        self.seen = []
        self.lock = threading.Lock()

    def _saw(self, rpc, model):
        with self.lock:
            self.seen.append((rpc, model))

    def GetModel(self, request, context):
        name = request.name if request.HasField("name") else ""
        self._saw("GetModel", name)
        return pb.ModelInfo(name=name or "default", version="1", limits=pb.Limits(**LIMITS),
                            descriptors=DESCRIPTORS[name])

    def Detect(self, request, context):
        self._saw("Detect", request.model)
        return answer(request.id, request.model)

    def DetectBatch(self, request, context):
        self._saw("DetectBatch", request.model)
        return pb.DetectBatchResponse(results=[answer(r.id, request.model or r.model)
                                               for r in request.requests])

    def DetectStream(self, requests, context):
        for r in requests:
            self._saw("DetectStream", r.model)
            yield answer(r.id, r.model)


class RecordingHttp(BaseHTTPRequestHandler):
    seen = []

    def log_message(self, *args):
        pass

    def _reply(self, body):
        data = json.dumps(body).encode()
        self.send_response(200)
        self.send_header("content-type", "application/json")
        self.send_header("content-length", str(len(data)))
        self.end_headers()
        self.wfile.write(data)

    def do_GET(self):
        url = urllib.parse.urlsplit(self.path)
        name = dict(urllib.parse.parse_qsl(url.query)).get("name", "")
        RecordingHttp.seen.append((url.path, name))
        self._reply({"name": name or "default", "version": "1", "config": {}, "sha256": "00",
                     "limits": LIMITS, "descriptors": DESCRIPTORS[name]})

    def do_POST(self):
        url = urllib.parse.urlsplit(self.path)
        body = self.rfile.read(int(self.headers["content-length"]))
        keypoints = [{"position": [1.0, 2.0, 3.0], "sigma": 0.5}]
        if url.path == "/v1/detect":
            model = dict(urllib.parse.parse_qsl(url.query)).get("model", "")
            RecordingHttp.seen.append((url.path, model))
            self._reply({"keypoints": keypoints, "proposals": 1, "model_version": model})
        else:
            batch = json.loads(body)
            model = batch.get("model", "")
            RecordingHttp.seen.append((url.path, model))
            self._reply({"results": [
                {"id": r["id"], "response": {"keypoints": keypoints, "proposals": 1,
                                             "model_version": model}}
                for r in batch["requests"]]})


class GrpcModel(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        cls.recorder = Recorder()
        cls.server = grpc.server(futures.ThreadPoolExecutor(max_workers=4))
        pb_grpc.add_KeypointDetectorServicer_to_server(cls.recorder, cls.server)
        cls.target = f"127.0.0.1:{cls.server.add_insecure_port('127.0.0.1:0')}"
        cls.server.start()

    @classmethod
    def tearDownClass(cls):
        cls.server.stop(None)

    def setUp(self):
        self.recorder.seen = []

    def test_every_detecting_call_sends_the_model(self):
        with Client(self.target) as c:
            self.assertEqual(c.detect(CLOUD, model="tiny").model_version, "tiny")
            self.assertEqual(c.detect(CLOUD).model_version, "default")
            got = c.detect_many([CLOUD, CLOUD], model="tiny")
            self.assertEqual([r.model_version for r in got], ["tiny", "tiny"])
            got = list(c.detect_stream([CLOUD, CLOUD], model="tiny"))
            self.assertEqual([r.model_version for r in got], ["tiny", "tiny"])
        self.assertEqual(self.recorder.seen, [
            ("Detect", "tiny"), ("Detect", ""), ("GetModel", ""), ("DetectBatch", "tiny"),
            ("DetectStream", "tiny"), ("DetectStream", "tiny")])

    def test_the_async_client_sends_it_too(self):
        async def calls():
            async with AsyncClient(self.target) as c:
                one = await c.detect(CLOUD, model="tiny")
                many = await c.detect_many([CLOUD], model="tiny")
                streamed = [r async for r in c.detect_stream([CLOUD], model="tiny")]
                return [r.model_version for r in [one, *many, *streamed]]

        self.assertEqual(asyncio.run(calls()), ["tiny"] * 3)
        self.assertEqual([m for rpc, m in self.recorder.seen if rpc != "GetModel"],
                         ["tiny"] * 3)

    def test_a_model_is_described_by_name_with_its_descriptors(self):
        with Client(self.target) as c:
            self.assertEqual(c.model().descriptors, ["fpfh", "shot"])
            info = c.model("tiny")
        self.assertEqual((info.name, info.descriptors), ("tiny", ["fpfh", "shot", "learned"]))
        self.assertEqual(self.recorder.seen, [("GetModel", ""), ("GetModel", "tiny")])

    def test_the_learned_descriptor_is_asked_for_by_name(self):
        opts = _options.detect_options(descriptor_="learned")
        request = _grpc.detect_request("a", "xyz", b"", opts, "tiny")
        self.assertEqual((request.options.descriptor, request.model),
                         (pb.DESCRIPTOR_LEARNED, "tiny"))


class HttpModel(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        cls.httpd = ThreadingHTTPServer(("127.0.0.1", 0), RecordingHttp)
        threading.Thread(target=cls.httpd.serve_forever, daemon=True).start()
        cls.target = f"127.0.0.1:{cls.httpd.server_address[1]}"

    @classmethod
    def tearDownClass(cls):
        cls.httpd.shutdown()

    def setUp(self):
        RecordingHttp.seen = []

    def test_detect_and_detect_many_send_the_model(self):
        with Client(self.target, transport="http") as c:
            self.assertEqual(c.detect(CLOUD, model="tiny").model_version, "tiny")
            self.assertEqual(c.detect(CLOUD).model_version, "")
            got = c.detect_many([CLOUD, CLOUD], model="tiny")
            self.assertEqual([r.model_version for r in got], ["tiny", "tiny"])
            self.assertEqual(c.model("tiny").descriptors, ["fpfh", "shot", "learned"])
        self.assertEqual(RecordingHttp.seen, [
            ("/v1/detect", "tiny"), ("/v1/detect", ""), ("/v1/model", ""),
            ("/v1/detect/batch", "tiny"), ("/v1/model", "tiny")])


if __name__ == "__main__":
    unittest.main()
