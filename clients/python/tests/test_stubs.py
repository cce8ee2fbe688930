"""The committed stubs match proto/usip/v1/detector.proto (run: python -m unittest discover -s tests)."""

import shutil
import sys
import tempfile
import unittest
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent / "tools"))

try:
    import grpc_tools  # noqa: F401
    import stubs
except ImportError as e:  # pragma: no cover - grpcio-tools is a dev dependency
    stubs = None
    WHY = f"grpcio-tools missing: {e}"


@unittest.skipIf(stubs is None, "grpcio-tools missing")
class StubsUpToDate(unittest.TestCase):
    def setUp(self):
        if not (stubs.DEFAULT_PROTO_ROOT / stubs.PROTO_FILE).is_file():
            self.skipTest(f"no {stubs.PROTO_FILE} under {stubs.DEFAULT_PROTO_ROOT} (not a checkout)")

    def test_committed_stubs_match_the_proto(self):
        problems = stubs.check(stubs.DEFAULT_PROTO_ROOT, stubs.DEFAULT_OUT)
        self.assertEqual(problems, [], "run clients/python/generate.sh")

    def test_a_changed_proto_is_caught(self):
        with tempfile.TemporaryDirectory() as tmp:
            root = Path(tmp) / "proto"
            shutil.copytree(stubs.DEFAULT_PROTO_ROOT, root)
            proto = root / stubs.PROTO_FILE
            text = proto.read_text()
            # a field added to a message every version has
            anchor = "message Keypoint {"
            self.assertIn(anchor, text)
            proto.write_text(text.replace(anchor, anchor + "\n  bool verbose = 99;"))
            problems = stubs.check(root, stubs.DEFAULT_OUT)
            self.assertTrue(any("descriptor differs" in p for p in problems), problems)

    def test_a_new_rpc_is_caught(self):
        with tempfile.TemporaryDirectory() as tmp:
            root = Path(tmp) / "proto"
            shutil.copytree(stubs.DEFAULT_PROTO_ROOT, root)
            proto = root / stubs.PROTO_FILE
            anchor = "  rpc GetModel(GetModelRequest) returns (ModelInfo);"
            text = proto.read_text()
            self.assertIn(anchor, text)
            proto.write_text(text.replace(
                anchor, anchor + "\n  rpc Ping(GetModelRequest) returns (ModelInfo);"))
            problems = stubs.check(root, stubs.DEFAULT_OUT)
            self.assertTrue(any("Ping" in p for p in problems), problems)


if __name__ == "__main__":
    unittest.main()
