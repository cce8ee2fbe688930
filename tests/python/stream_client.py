#!/usr/bin/env python3
"""Streams KITTI .bin scans through usip's DetectStream with grpcio and prints a JSON summary.

Stubs are generated from the repository's proto/ by grpcio-tools into a temporary folder at
start, so the client always speaks the proto as checked in. Scan i is sent with seed i.

    python stream_client.py --target 127.0.0.1:50051 --proto proto --keypoints 32 a.bin b.bin
"""

import argparse
import importlib
import json
import sys
import tempfile
from pathlib import Path

import grpc
from grpc_health.v1 import health_pb2, health_pb2_grpc
from grpc_tools import protoc

SERVICE = "usip.v1.KeypointDetector"


def generate_stubs(proto_root: Path, out: Path):
    """Compiles usip/v1/detector.proto into `out` and imports the generated modules."""
    rc = protoc.main([
        "grpc_tools.protoc",
        f"-I{proto_root}",
        f"--python_out={out}",
        f"--grpc_python_out={out}",
        str(proto_root / "usip" / "v1" / "detector.proto"),
    ])
    if rc != 0:
        sys.exit(f"grpc_tools.protoc failed with {rc}")
    sys.path.insert(0, str(out))
    return (importlib.import_module("usip.v1.detector_pb2"),
            importlib.import_module("usip.v1.detector_pb2_grpc"))


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--target", required=True, help="host:port of the gRPC server")
    ap.add_argument("--proto", required=True, type=Path, help="the repository's proto/ folder")
    ap.add_argument("--keypoints", type=int, default=32)
    ap.add_argument("scans", nargs="+", type=Path, help="KITTI .bin files")
    args = ap.parse_args()

    with tempfile.TemporaryDirectory(prefix="usip-stubs-") as tmp:
        pb, pb_grpc = generate_stubs(args.proto.resolve(), Path(tmp))
        limit = 64 << 20
        opts = [("grpc.max_send_message_length", limit), ("grpc.max_receive_message_length", limit)]
        with grpc.insecure_channel(args.target, options=opts) as channel:
            health = health_pb2_grpc.HealthStub(channel).Check(
                health_pb2.HealthCheckRequest(service=SERVICE), timeout=30)
            model = pb_grpc.KeypointDetectorStub(channel).GetModel(pb.GetModelRequest(), timeout=30)

            def requests():
                for i, path in enumerate(args.scans):
                    yield pb.DetectRequest(
                        id=path.stem,
                        cloud=pb.Cloud(layout=pb.LAYOUT_XYZI, data=path.read_bytes()),
                        options=pb.DetectOptions(keypoint_count=args.keypoints, seed=i),
                    )

            stub = pb_grpc.KeypointDetectorStub(channel)
            responses = []
            for r in stub.DetectStream(requests(), timeout=300):
                responses.append({
                    "id": r.id,
                    "keypoints": [[k.x, k.y, k.z, k.sigma] for k in r.keypoints],
                    "proposals": r.proposals,
                    "model_version": r.model_version,
                    "error": r.error.message if r.HasField("error") else None,
                })
    print(json.dumps({
        "health": health_pb2.HealthCheckResponse.ServingStatus.Name(health.status),
        "model": {"name": model.name, "version": model.version},
        "responses": responses,
    }))


if __name__ == "__main__":
    main()
