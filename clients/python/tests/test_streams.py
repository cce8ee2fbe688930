"""Offline checks of the streaming and multi-cloud calls: requests built lazily, answers as
typed results, stored features as messages, and the HTTP transport refusing them."""

import asyncio
import unittest

import numpy as np

from usip_client import AsyncClient, Client, DetectResult, Features, OdometryStep, UsipError
from usip_client import _grpc, _options
from usip_client._proto import detector_pb2 as pb

EYE = np.eye(4).ravel()


def detection(k=3, descriptors=True):
    return DetectResult(
        positions=np.arange(3 * k, dtype=np.float32).reshape(k, 3),
        sigmas=np.linspace(0.1, 0.3, k, dtype=np.float32),
        descriptors=np.arange(33 * k, dtype=np.float32).reshape(k, 33) if descriptors else None,
        proposals=k, timings={}, model_version="9",
        descriptor_kind="fpfh" if descriptors else None,
        descriptor_radius=1.25 if descriptors else None)


class Requests(unittest.TestCase):
    def test_built_as_asked_for_and_an_unsendable_item_ends_the_stream(self):
        built = []

        def build(i, item):
            if item == "bad":
                raise ValueError(f"item {i} is bad")
            built.append(i)
            return f"request {i}"

        r = _grpc.Requests(iter(["a", "b", "bad", "c"]), build)
        it = iter(r)
        self.assertEqual(next(it), "request 0")
        self.assertEqual(built, [0])  # nothing is built ahead of the transport
        self.assertEqual(list(it), ["request 1"])
        self.assertEqual(r.sent, 2)
        with self.assertRaisesRegex(ValueError, "item 2 is bad"):
            r.raise_error()
        _grpc.Requests(["a"], build).raise_error()  # nothing to raise

    def test_async_iteration_takes_sync_and_async_items(self):
        async def items():
            for x in ("a", "b"):
                yield x

        async def collect(source):
            r = _grpc.Requests(source, lambda i, x: (i, x))
            return [x async for x in r.__aiter__()]

        self.assertEqual(asyncio.run(collect(items())), [(0, "a"), (1, "b")])
        self.assertEqual(asyncio.run(collect(["c"])), [(0, "c")])

    def test_the_model_goes_on_every_registration_message(self):
        c = Client("localhost:1")  # a gRPC channel connects lazily: nothing is sent here
        clouds = [np.zeros((3, 3)), np.ones((3, 3))]
        stream = list(c._register_stream_requests(clouds, None, {}, "tiny"))
        self.assertEqual([r.model for r in stream], ["tiny", "tiny"])
        self.assertEqual([r.model for r in c._register_stream_requests(clouds, None, {})],
                         ["", ""])
        req = c._candidates_request(clouds[0], clouds, "loop", {}, "tiny")
        self.assertEqual((req.model, len(req.candidates)), ("tiny", 2))
        self.assertEqual(_grpc.register_stream_request("s", "xyz", b"", {}, "b").model, "b")


class Answers(unittest.TestCase):
    def test_odometry_answers(self):
        pose = np.arange(16, dtype=np.float64)
        r = pb.RegisterStreamResponse(id="s1", pose=pose, extrapolated=True,
                                      registration=pb.RegisterResponse(
                                          transform=EYE, inliers=7, converged=True))
        step = _grpc.odometry_outcome(r, 4)
        self.assertIsInstance(step, OdometryStep)
        np.testing.assert_array_equal(step.pose, pose.reshape(4, 4))
        self.assertEqual((step.id, step.index, step.extrapolated), ("s1", 4, True))
        self.assertEqual((step.registration.inliers, step.registration.id), (7, "s1"))
        first = _grpc.odometry_outcome(pb.RegisterStreamResponse(id="s0", pose=EYE), 0)
        self.assertIsNone(first.registration)
        failed = _grpc.odometry_outcome(pb.RegisterStreamResponse(
            id="x", error=pb.Error(code=3, message="cloud.data: bad", reason="record_length")), 2)
        self.assertIsInstance(failed, UsipError)
        self.assertEqual((failed.code, failed.reason, failed.index),
                         ("INVALID_ARGUMENT", "record_length", 2))

    def test_candidates(self):
        r = pb.RegisterCandidatesResponse(id="loop", best=2, results=[
            pb.CandidateResult(registration=pb.RegisterResponse(transform=EYE, inliers=3),
                               score=0.0),
            pb.CandidateResult(error=pb.Error(code=3, message="candidates[1].cloud.data: x",
                                              reason="too_few_points")),
            pb.CandidateResult(registration=pb.RegisterResponse(transform=EYE, inliers=40,
                                                                converged=True), score=40.0),
        ])
        c = _grpc.candidates(r)
        self.assertEqual((c.id, c.best, len(c)), ("loop", 2, 3))
        np.testing.assert_array_equal(c.scores, [0.0, 0.0, 40.0])
        self.assertIs(c.best_registration, c[2].registration)
        self.assertEqual(c[1].error.index, 1)
        self.assertIsNone(c[1].registration)
        self.assertEqual([x.index for x in c], [0, 1, 2])
        self.assertIsNone(_grpc.candidates(pb.RegisterCandidatesResponse()).best)

    def test_stream_answers(self):
        ok = _grpc.stream_outcome(pb.DetectResponse(id="0", keypoints=[pb.Keypoint(x=1)]), 0)
        self.assertEqual((ok.id, len(ok)), ("0", 1))
        bad = _grpc.stream_outcome(pb.DetectResponse(error=pb.Error(code=8, reason="overloaded")), 5)
        self.assertEqual((bad.code, bad.index), ("RESOURCE_EXHAUSTED", 5))


class StoredFeatures(unittest.TestCase):
    def test_a_detection_as_the_message(self):
        d = detection()
        m = _grpc.features(d, "source")
        self.assertEqual(len(m.keypoints), 3)
        self.assertEqual((m.keypoints[1].x, m.keypoints[1].z), (3.0, 5.0))
        self.assertAlmostEqual(m.keypoints[2].sigma, 0.3, places=6)
        self.assertEqual((m.descriptors.kind, m.descriptors.dim), (pb.DESCRIPTOR_FPFH, 33))
        self.assertAlmostEqual(m.descriptors.radius, 1.25)
        np.testing.assert_array_equal(np.frombuffer(m.descriptors.data, "<f4").reshape(3, 33),
                                      d.descriptors)
        # the same from plain arrays, sigmas unset: zeros
        f = Features(positions=d.positions.astype(np.float64), descriptors=d.descriptors,
                     kind="fpfh", radius=1.25)
        a = _grpc.features(f, "target")
        self.assertEqual(a.descriptors.data, m.descriptors.data)
        self.assertEqual([k.sigma for k in a.keypoints], [0.0, 0.0, 0.0])

    def test_bad_features_are_refused_before_sending(self):
        d = detection()
        with self.assertRaisesRegex(ValueError, "no descriptors"):
            _grpc.features(detection(descriptors=False), "source")
        for f, says in [
            (Features(d.positions[:, :2], d.descriptors, "fpfh"), "positions"),
            (Features(d.positions, d.descriptors[:2], "fpfh"), "descriptors"),
            (Features(d.positions, d.descriptors, "sift"), "kind"),
            (Features(d.positions, d.descriptors, "fpfh", sigmas=np.zeros(2)), "sigmas"),
        ]:
            with self.assertRaisesRegex(ValueError, says):
                _grpc.features(f, "source")
        with self.assertRaises(TypeError):
            _grpc.features(np.zeros((3, 3)), "source")

    def test_detection_options_are_refused(self):
        self.assertEqual(_options.features_options({"mutual": True, "refine": "none"}),
                         {"mutual": True, "refine": "none"})
        for key in _options.DETECTION_KEYS:
            with self.assertRaisesRegex(TypeError, key):
                _options.features_options({key: 1})
        self.assertEqual(_options.features_options({"keypoints": None}), {})


class HttpIsNotStreamed(unittest.TestCase):
    def test_the_four_calls_name_grpc(self):
        d = detection()
        with Client("127.0.0.1:9", transport="http") as h:
            for name, call in [
                ("detect_stream", lambda: h.detect_stream([np.zeros((3, 3))])),
                ("register_stream", lambda: h.register_stream([np.zeros((3, 3))])),
                ("register_candidates", lambda: h.register_candidates(d, [d])),
                ("register_features", lambda: h.register_features(d, d)),
            ]:
                with self.assertRaisesRegex(NotImplementedError, f"{name}: .*gRPC only"):
                    call()

    def test_async_too(self):
        async def run():
            async with AsyncClient("127.0.0.1:9", transport="http") as h:
                with self.assertRaises(NotImplementedError):
                    h.detect_stream([])
                with self.assertRaises(NotImplementedError):
                    h.register_stream([])
                with self.assertRaises(NotImplementedError):
                    await h.register_features(detection(), detection())
                with self.assertRaises(NotImplementedError):
                    await h.register_candidates(np.zeros((3, 3)), [])

        asyncio.run(run())

    def test_bad_arguments_raise_at_the_call(self):
        with Client("127.0.0.1:9") as g:  # nothing is sent, so nothing needs to listen
            with self.assertRaises(ValueError):
                g.detect_stream([], errors="ignore")
            with self.assertRaises(TypeError):
                g.register_stream([], prior_guess=np.eye(4))


if __name__ == "__main__":
    unittest.main()
