#!/usr/bin/env python3
"""Calls usip the way grpcurl 1.8 does: no .proto files, only server reflection (v1alpha).

It lists the services, resolves KeypointDetector.Detect and its message types from the
server's descriptors, builds a DetectRequest dynamically, calls Detect once per scan, and
prints a JSON summary. grpcurl itself cannot be installed here (neither PyPI, npm nor Debian
carry it), so this client exercises the same protocol with grpcio-reflection.

    python reflection_client.py --target 127.0.0.1:50051 --keypoints 32 a.bin b.bin
"""

import argparse
import json
import sys
from pathlib import Path

import grpc
from google.protobuf import descriptor_pool, message_factory
from grpc_reflection.v1alpha.proto_reflection_descriptor_database import (
    ProtoReflectionDescriptorDatabase,
)

SERVICE = "usip.v1.KeypointDetector"


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--target", required=True)
    ap.add_argument("--keypoints", type=int, default=32)
    ap.add_argument("scans", nargs="+", type=Path)
    args = ap.parse_args()

    channel = grpc.insecure_channel(
        args.target, options=[("grpc.max_receive_message_length", 64 << 20)])
    grpc.channel_ready_future(channel).result(timeout=30)
    db = ProtoReflectionDescriptorDatabase(channel)
    services = sorted(db.get_services())
    if SERVICE not in services:
        sys.exit(f"{SERVICE} not listed by reflection: {services}")
    pool = descriptor_pool.DescriptorPool(db)
    service = pool.FindServiceByName(SERVICE)
    detect = service.FindMethodByName("Detect")
    request_class = message_factory.GetMessageClass(detect.input_type)
    response_class = message_factory.GetMessageClass(detect.output_type)
    call = channel.unary_unary(
        f"/{SERVICE}/Detect",
        request_serializer=request_class.SerializeToString,
        response_deserializer=response_class.FromString,
    )
    layout = pool.FindEnumTypeByName("usip.v1.Layout").values_by_name["LAYOUT_XYZI"].number
    responses = []
    for i, path in enumerate(args.scans):
        request = request_class()
        request.id = path.stem
        request.cloud.layout = layout
        request.cloud.data = path.read_bytes()
        request.options.keypoint_count = args.keypoints
        request.options.seed = i
        response = call(request, timeout=120)
        responses.append({
            "id": response.id,
            "keypoints": [[k.x, k.y, k.z, k.sigma] for k in response.keypoints],
        })
    print(json.dumps({
        "services": services,
        "methods": [m.name for m in service.methods],
        "request_type": detect.input_type.full_name,
        "responses": responses,
    }))


if __name__ == "__main__":
    main()
