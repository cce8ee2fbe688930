"""Offline checks of the client's pieces: clouds, options, batch splitting, error mapping."""

import json
import tempfile
import unittest
from pathlib import Path

import numpy as np

from usip_client import UsipError, load_cloud
from usip_client import _cloud, _grpc, _http, _options
from usip_client.client import plan_chunks


class Clouds(unittest.TestCase):
    def test_arrays_and_bin_files(self):
        xyzi = np.arange(40, dtype=np.float64).reshape(10, 4)
        layout, data = _cloud.encode(xyzi)
        self.assertEqual((layout, len(data)), ("xyzi", 160))
        layout, data = _cloud.encode(xyzi[:, :3])
        self.assertEqual((layout, len(data)), ("xyz", 120))
        np.testing.assert_array_equal(_cloud.xyz(layout, data), xyzi[:, :3])
        with tempfile.TemporaryDirectory() as tmp:
            f = Path(tmp) / "a.bin"
            f.write_bytes(xyzi.astype("<f4").tobytes())
            self.assertEqual(_cloud.encode(f), ("xyzi", f.read_bytes()))
            self.assertEqual(_cloud.encode(str(f))[0], "xyzi")
            np.testing.assert_array_equal(load_cloud(f), xyzi.astype(np.float32))
            f.write_bytes(b"\0" * 20)
            with self.assertRaises(ValueError):
                _cloud.encode(f)

    def test_bad_shapes_are_refused_before_sending(self):
        for bad in (np.zeros((5, 2)), np.zeros(12), np.zeros((2, 3, 4)), np.array([["a", "b", "c"]])):
            with self.assertRaises(ValueError):
                _cloud.encode(bad)
        self.assertEqual(_cloud.encode(np.empty((0, 3))), ("xyz", b""))


class Options(unittest.TestCase):
    def test_detect_options_as_float32(self):
        o = _options.detect_options(keypoints=16, sigma_threshold=0.1, seed=3, descriptor_="FPFH")
        self.assertEqual(o["keypoint_count"], 16)
        self.assertEqual(o["sigma_threshold"], float(np.float32(0.1)))
        self.assertEqual(o["descriptor"], "fpfh")
        self.assertEqual(_options.detect_options(), {})
        with self.assertRaises(TypeError):
            _options.detect_options(keypoints=1.5)
        with self.assertRaises(ValueError):
            _options.detect_options(descriptor_="sift")
        q = dict(_options.query(o, "xyzi"))
        self.assertEqual(q["keypoints"], "16")
        self.assertEqual(float(q["sigma_threshold"]), o["sigma_threshold"])
        p = _grpc.detect_options(o)
        self.assertEqual((p.keypoint_count, p.seed, p.descriptor), (16, 3, 1))
        self.assertFalse(p.HasField("nms_radius"))
        # a present zero stays zero (the server then refuses it)
        self.assertTrue(_grpc.detect_options({"keypoint_count": 0}).HasField("keypoint_count"))

    def test_viewpoint_on_every_path(self):
        o = _options.detect_options(viewpoint=(1.5, -2, 0.1))
        self.assertEqual(o["viewpoint"], [1.5, -2.0, float(np.float32(0.1))])
        q = dict(_options.query(o, "xyzi"))
        self.assertEqual([float(c) for c in q["viewpoint"].split(",")], o["viewpoint"])
        p = _grpc.detect_options(o)
        self.assertTrue(p.HasField("viewpoint"))
        self.assertEqual((p.viewpoint.x, p.viewpoint.y), (1.5, -2.0))
        self.assertFalse(_grpc.detect_options({}).HasField("viewpoint"))
        r = _grpc.register_options(_options.register_options({"viewpoint": [0, 0, 2]}))
        self.assertEqual(r.detect.viewpoint.z, 2.0)
        with self.assertRaises(ValueError):
            _options.detect_options(viewpoint=(1, 2))

    def test_register_options(self):
        o = _options.register_options({"keypoints": 64, "refine": "NONE", "prior": np.eye(4),
                                       "mutual": True, "ratio": None})
        self.assertEqual(o["refine"], "none")
        self.assertNotIn("ratio", o)
        p = _grpc.register_options(o)
        self.assertEqual(p.detect.keypoint_count, 64)
        self.assertEqual(list(p.prior.matrix), list(np.eye(4).ravel()))
        self.assertTrue(p.mutual)
        with self.assertRaises(TypeError):
            _options.register_options({"keypoint": 5})
        with self.assertRaises(ValueError):
            _options.register_options({"prior": np.eye(3)})


class Chunks(unittest.TestCase):
    def test_plan_chunks_respects_count_and_bytes(self):
        self.assertEqual(plan_chunks([1] * 5, 2, 100), [[0, 1], [2, 3], [4]])
        self.assertEqual(plan_chunks([40, 40, 40, 200, 10], 16, 100), [[0, 1], [2], [3], [4]])
        self.assertEqual(plan_chunks([], 4, 10), [])


class Errors(unittest.TestCase):
    def test_http_error_body(self):
        body = json.dumps({"error": "options: keypoint_count must be in 1..=256, got 0",
                           "error_type": "keypoint_count", "status": 422}).encode()
        e = UsipError.from_http(422, body, {"X-Usip-Error-Type": "keypoint_count",
                                            "x-request-id": "r1"})
        self.assertEqual((e.code, e.reason, e.status, e.request_id),
                         ("INVALID_ARGUMENT", "keypoint_count", 422, "r1"))
        self.assertIn("keypoint_count", str(e))
        e = UsipError.from_http(502, b"<html>bad gateway</html>", {})
        self.assertEqual((e.code, e.reason), ("UNAVAILABLE", "unavailable"))
        e = UsipError.from_error_body({"error": "x", "error_type": "overloaded", "status": 429}, index=3)
        self.assertEqual((e.code, e.index), ("RESOURCE_EXHAUSTED", 3))
        self.assertTrue(e.retryable)

    def test_retry_after(self):
        self.assertEqual(_http.retry_after_seconds("1"), 1.0)
        self.assertEqual(_http.retry_after_seconds("9999"), _http.MAX_RETRY_AFTER_S)
        self.assertIsNone(_http.retry_after_seconds(None))
        self.assertEqual(_http.retry_after_seconds("Thu, 01 Jan 1970 00:00:00 GMT"), 0.0)

    def test_service_config_retries_unavailable_only(self):
        cfg = json.loads(_grpc.service_config(5))["methodConfig"][0]
        self.assertEqual(cfg["name"], [{"service": "usip.v1.KeypointDetector"}])
        self.assertEqual(cfg["retryPolicy"]["retryableStatusCodes"], ["UNAVAILABLE"])
        self.assertEqual(json.loads(_grpc.service_config(99))["methodConfig"][0]["retryPolicy"]
                         ["maxAttempts"], 5)
        self.assertNotIn("retryPolicy", json.loads(_grpc.service_config(1))["methodConfig"][0])


if __name__ == "__main__":
    unittest.main()
