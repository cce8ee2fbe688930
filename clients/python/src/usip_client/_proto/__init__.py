"""Generated protobuf and gRPC stubs of `proto/usip/v1/detector.proto` (see `generate.sh`).

Do not edit the `detector_pb2*` files by hand: regenerate them with `clients/python/generate.sh`.
"""
