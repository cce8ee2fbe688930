#!/usr/bin/env python3
"""Generates the gRPC stubs of `usip_client` from the repository's proto, or checks them.

    python tools/stubs.py            # (re)writes src/usip_client/_proto/detector_pb2{.py,.pyi,_grpc.py}
    python tools/stubs.py --check    # exits 1 when the committed stubs no longer match the proto

The stubs are compiled by grpcio-tools from `proto/usip/v1/detector.proto` (registered under
that name, as the server's reflection names it) and then made importable inside the package:
the `_grpc` module imports its messages relatively, and the messages' module is
`usip_client._proto.detector_pb2`.

`--check` compiles the proto into a temporary folder and compares the file descriptor embedded
in the committed `detector_pb2.py` with the fresh one (field for field, whatever grpcio-tools
version runs the check), and the RPC paths of the committed `detector_pb2_grpc.py` with the
proto's methods. Where the installed grpcio-tools is the version that generated the committed
files, the three files must also match byte for byte.
"""

from __future__ import annotations

import argparse
import ast
import re
import sys
import tempfile
from importlib import metadata
from pathlib import Path

HERE = Path(__file__).resolve().parent
PACKAGE_ROOT = HERE.parent
DEFAULT_PROTO_ROOT = PACKAGE_ROOT.parent.parent / "proto"
DEFAULT_OUT = PACKAGE_ROOT / "src" / "usip_client" / "_proto"
PROTO_FILE = "usip/v1/detector.proto"
MODULE = "usip_client._proto.detector_pb2"
FILES = ("detector_pb2.py", "detector_pb2.pyi", "detector_pb2_grpc.py")


def compile_proto(proto_root: Path) -> dict[str, str]:
    """The three generated files' text, already rewritten for the package."""
    from grpc_tools import protoc

    with tempfile.TemporaryDirectory(prefix="usip-stubs-") as tmp:
        rc = protoc.main([
            "grpc_tools.protoc",
            f"-I{proto_root}",
            f"--python_out={tmp}",
            f"--pyi_out={tmp}",
            f"--grpc_python_out={tmp}",
            str(proto_root / PROTO_FILE),
        ])
        if rc != 0:
            raise SystemExit(f"grpc_tools.protoc failed with {rc}")
        gen = Path(tmp) / "usip" / "v1"
        text = {name: (gen / name).read_text() for name in FILES}
    pb2 = text["detector_pb2.py"]
    old = "'usip.v1.detector_pb2'"
    if old not in pb2:
        raise SystemExit(f"detector_pb2.py: {old} not found; the generator's output changed")
    text["detector_pb2.py"] = pb2.replace(old, f"'{MODULE}'")
    grpc_py = text["detector_pb2_grpc.py"]
    old_import = "from usip.v1 import detector_pb2 as"
    if old_import not in grpc_py:
        raise SystemExit(f"detector_pb2_grpc.py: {old_import!r} not found; the generator's output changed")
    text["detector_pb2_grpc.py"] = grpc_py.replace(old_import, "from . import detector_pb2 as")
    return text


def generate(proto_root: Path, out: Path) -> None:
    out.mkdir(parents=True, exist_ok=True)
    for name, body in compile_proto(proto_root).items():
        (out / name).write_text(body)
        print(f"wrote {out / name}")


def embedded_descriptor(pb2_source: str) -> bytes:
    """The serialized FileDescriptorProto a generated `_pb2.py` registers, without running it."""
    for node in ast.walk(ast.parse(pb2_source)):
        if (isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute)
                and node.func.attr == "AddSerializedFile" and node.args):
            value = ast.literal_eval(node.args[0])
            if isinstance(value, bytes):
                return value
    raise ValueError("no AddSerializedFile(b'...') call found")


def grpc_paths(grpc_source: str) -> set[str]:
    return set(re.findall(r"'(/usip\.v1\.KeypointDetector/\w+)'", grpc_source))


def generator_version(grpc_source: str) -> str | None:
    m = re.search(r"GRPC_GENERATED_VERSION = '([^']+)'", grpc_source)
    return m.group(1) if m else None


def check(proto_root: Path, out: Path) -> list[str]:
    """Differences between the committed stubs in `out` and `proto_root`'s proto; empty when none."""
    from google.protobuf import descriptor_pb2

    problems: list[str] = []
    missing = [n for n in FILES if not (out / n).is_file()]
    if missing:
        return [f"missing {', '.join(missing)} in {out}; run clients/python/generate.sh"]
    committed = {n: (out / n).read_text() for n in FILES}
    fresh = compile_proto(proto_root)

    def parse(src: str) -> descriptor_pb2.FileDescriptorProto:
        fd = descriptor_pb2.FileDescriptorProto()
        fd.ParseFromString(embedded_descriptor(src))
        return fd

    have, want = parse(committed["detector_pb2.py"]), parse(fresh["detector_pb2.py"])
    if have != want:
        import difflib

        diff = difflib.unified_diff(str(have).splitlines(), str(want).splitlines(),
                                    "committed", "proto", lineterm="", n=1)
        problems.append("detector_pb2.py: the embedded descriptor differs from the proto:\n"
                        + "\n".join(list(diff)[:60]))
    if MODULE not in committed["detector_pb2.py"]:
        problems.append(f"detector_pb2.py does not name its module {MODULE}")
    if "from . import detector_pb2 as" not in committed["detector_pb2_grpc.py"]:
        problems.append("detector_pb2_grpc.py does not import detector_pb2 relatively")
    paths = {f"/{want.package}.{s.name}/{m.name}" for s in want.service for m in s.method}
    if grpc_paths(committed["detector_pb2_grpc.py"]) != paths:
        problems.append(f"detector_pb2_grpc.py: RPCs {sorted(grpc_paths(committed['detector_pb2_grpc.py']))}"
                        f" but the proto has {sorted(paths)}")
    tools = metadata.version("grpcio-tools")
    if generator_version(committed["detector_pb2_grpc.py"]) == tools:
        for name in FILES:
            if committed[name] != fresh[name]:
                problems.append(f"{name}: differs from a fresh grpcio-tools {tools} build")
    else:
        print(f"note: committed stubs were generated by grpcio-tools "
              f"{generator_version(committed['detector_pb2_grpc.py'])}, this is {tools}: "
              "compared descriptors and RPCs only, not the text", file=sys.stderr)
    return problems


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--proto", type=Path, default=DEFAULT_PROTO_ROOT,
                    help="the folder holding usip/v1/detector.proto (default: the repository's proto/)")
    ap.add_argument("--out", type=Path, default=DEFAULT_OUT, help="the stubs' folder")
    ap.add_argument("--check", action="store_true", help="compare instead of writing")
    args = ap.parse_args()
    proto_root, out = args.proto.resolve(), args.out.resolve()
    if not args.check:
        generate(proto_root, out)
        return 0
    problems = check(proto_root, out)
    for p in problems:
        print(f"stale stubs: {p}", file=sys.stderr)
    if not problems:
        print(f"stubs in {out} match {proto_root / PROTO_FILE}")
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main())
