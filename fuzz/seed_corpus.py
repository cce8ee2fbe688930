#!/usr/bin/env python3
"""Seeds each fuzz target's corpus from the real KITTI scans in ../shared/data/kitti-real.

Usage: seed_corpus.py SCANS_DIR CORPUS_DIR  (standard library only)
Writes CORPUS_DIR/<target>/seed-*: scans as .bin, PCD (ascii, binary) and PLY (ascii, binary)
prefixed with the cloud_parsers format byte; JSON bodies; protobuf DetectRequests; query strings.
"""
import glob
import json
import os
import struct
import sys


def points_of(path, n):
    data = open(path, "rb").read()
    records = [struct.unpack_from("<4f", data, 16 * i) for i in range(len(data) // 16)]
    step = max(1, len(records) // n)
    return records[::step][:n]


def pcd(points, binary):
    header = (
        "# .PCD v0.7\nVERSION 0.7\nFIELDS intensity x y z\nSIZE 4 4 4 4\nTYPE F F F F\nCOUNT 1 1 1 1\n"
        f"WIDTH {len(points)}\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {len(points)}\n"
        f"DATA {'binary' if binary else 'ascii'}\n"
    ).encode()
    if binary:
        return header + b"".join(struct.pack("<4f", p[3], p[0], p[1], p[2]) for p in points)
    return header + "".join(f"{p[3]} {p[0]} {p[1]} {p[2]}\n" for p in points).encode()


def ply(points, binary):
    fmt = "binary_little_endian" if binary else "ascii"
    header = (
        f"ply\nformat {fmt} 1.0\nelement vertex {len(points)}\n"
        "property float x\nproperty float y\nproperty float z\nproperty float intensity\nend_header\n"
    ).encode()
    if binary:
        return header + b"".join(struct.pack("<4f", *p) for p in points)
    return header + "".join(f"{p[0]} {p[1]} {p[2]} {p[3]}\n" for p in points).encode()


def varint(v):
    out = bytearray()
    while True:
        byte = v & 0x7F
        v >>= 7
        if v:
            out.append(byte | 0x80)
        else:
            out.append(byte)
            return bytes(out)


def field(number, wire, payload):
    key = varint(number << 3 | wire)
    if wire == 2:
        return key + varint(len(payload)) + payload
    return key + payload


def detect_request(points, layout, keypoints, sigma):
    if layout == 2:
        data = b"".join(struct.pack("<4f", *p) for p in points)
    else:
        data = b"".join(struct.pack("<3f", *p[:3]) for p in points)
    cloud = field(1, 0, varint(layout)) + field(2, 2, data)
    options = field(1, 0, varint(keypoints)) + field(2, 5, struct.pack("<f", sigma))
    return field(1, 2, b"scan") + field(2, 2, cloud) + field(3, 2, options)


def main():
    if len(sys.argv) != 3:
        print(__doc__, file=sys.stderr)
        return 2
    scans = sorted(glob.glob(os.path.join(sys.argv[1], "*.bin")))
    if not scans:
        print(f"no scans in {sys.argv[1]}", file=sys.stderr)
        return 1
    out = sys.argv[2]
    seeds = {t: [] for t in ["cloud_parsers", "http_json", "proto_request", "options"]}
    for i, scan in enumerate(scans[:3]):
        few, many = points_of(scan, 40), points_of(scan, 600)
        raw = open(scan, "rb").read()
        seeds["cloud_parsers"] += [b"\x00" + raw[: 16 * 300], b"\x00" + raw[: 16 * 5000 + 7]]
        for pts in (few, many):
            seeds["cloud_parsers"] += [b"\x01" + pcd(pts, False), b"\x01" + pcd(pts, True)]
            seeds["cloud_parsers"] += [b"\x02" + ply(pts, False), b"\x02" + ply(pts, True)]
        body = {"points": [list(p[:3]) for p in many], "options": {"keypoint_count": 64}}
        seeds["http_json"].append(json.dumps(body).encode())
        seeds["http_json"].append(
            json.dumps({"requests": [{"id": "a", "points": [list(p[:3]) for p in few]}, body]}).encode()
        )
        seeds["proto_request"] += [detect_request(many, 2, 128, 0.5), detect_request(few, 1, 0, -1.0)]
        seeds["proto_request"].append(field(1, 2, detect_request(few, 2, 16, 1.0)) * 2)
    seeds["options"] += [
        b"keypoints=128&sigma_threshold=0.5&nms_radius=0.2&layout=xyzi&seed=3",
        b"keypoints=0", b"layout=xyz", b"sigma_threshold=NaN", b"nms_radius=-1", b"keypoint=4",
        struct.pack("<IfI", 64, 0.25, 0),
    ]
    for target, items in seeds.items():
        os.makedirs(os.path.join(out, target), exist_ok=True)
        for j, data in enumerate(items):
            with open(os.path.join(out, target, f"seed-{j:03}"), "wb") as f:
                f.write(data)
        print(f"{target}: {len(items)} seeds")
    return 0


if __name__ == "__main__":
    sys.exit(main())
