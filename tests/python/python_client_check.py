#!/usr/bin/env python3
"""Exercises the `usip_client` package (clients/python) against a running `usip serve`.

    python python_client_check.py --grpc 127.0.0.1:50051 --http 127.0.0.1:8080 --scans a.bin b.bin ...

Checks, over gRPC and HTTP and with the asyncio client: the model; detect giving the same
keypoints (and descriptors) on both transports for the same options and seed, from a path or
an array; detect_many keeping the input order and reporting a bad cloud at its index;
register of the first two scans converging to the same pose on both transports; refused
requests raising UsipError with the server's reason. Prints a JSON summary on stdout and
exits 1 when any check fails.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import sys
import time
import traceback
from pathlib import Path
from typing import Any, Callable, Dict, List

import numpy as np

from usip_client import AsyncClient, Client, DetectResult, UsipError, load_cloud

KEYPOINTS = 32
SEED = 7


class Checks:
    def __init__(self) -> None:
        self.results: List[Dict[str, Any]] = []

    def run(self, name: str, fn: Callable[[], Any]) -> Any:
        t = time.monotonic()
        try:
            detail = fn()
            ok = True
        except Exception as e:  # noqa: BLE001 - every failure is reported, none stops the rest
            detail = f"{type(e).__name__}: {e}"
            ok = False
            traceback.print_exc(file=sys.stderr)
        self.results.append({"name": name, "ok": ok, "seconds": round(time.monotonic() - t, 3),
                             "detail": detail})
        print(f"{'ok  ' if ok else 'FAIL'} {name}: {detail}", file=sys.stderr)
        return detail if ok else None

    @property
    def ok(self) -> bool:
        return all(r["ok"] for r in self.results)


def same(a: DetectResult, b: DetectResult, what: str) -> None:
    if not (np.array_equal(a.positions, b.positions) and np.array_equal(a.sigmas, b.sigmas)):
        diff = (np.abs(a.positions - b.positions).max()
                if a.positions.shape == b.positions.shape else f"{len(a)} vs {len(b)} keypoints")
        raise AssertionError(f"{what}: keypoints differ (max {diff})")


def expect(cond: bool, what: str) -> None:
    if not cond:
        raise AssertionError(what)


def expect_error(fn: Callable[[], Any], reason: str, code: str = "INVALID_ARGUMENT") -> str:
    try:
        fn()
    except UsipError as e:
        expect(e.reason == reason and e.code == code,
               f"expected {code} ({reason}), got {e.code} ({e.reason}): {e.message}")
        return e.message
    raise AssertionError(f"expected UsipError {reason}, the call succeeded")


def pose_gap(a: np.ndarray, b: np.ndarray) -> Dict[str, float]:
    """Rotation angle (degrees) and translation (metres) between two poses."""
    d = np.linalg.inv(a) @ b
    angle = np.degrees(np.arccos(np.clip((np.trace(d[:3, :3]) - 1) / 2, -1, 1)))
    return {"rotation_deg": float(angle), "translation_m": float(np.linalg.norm(d[:3, 3]))}


def reg_summary(r: Any) -> Dict[str, Any]:
    return {"converged": r.converged, "reason": r.reason, "inliers": r.inliers,
            "inlier_ratio": r.inlier_ratio, "fitness": r.fitness, "rmse": r.rmse,
            "transform": r.transform.tolist(), "information_trace": float(np.trace(r.information)),
            "timings": r.timings}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--grpc", required=True, help="host:port of the gRPC listener")
    ap.add_argument("--http", required=True, help="host:port (or URL) of the HTTP listener")
    ap.add_argument("--scans", required=True, nargs="+", type=Path,
                    help="KITTI .bin scans; the first two are registered")
    ap.add_argument("--api-key", default=None)
    ap.add_argument("--timeout", type=float, default=120.0)
    args = ap.parse_args()
    if len(args.scans) < 2:
        ap.error("--scans needs at least two scans")
    scans = [str(s) for s in args.scans]
    kw: Dict[str, Any] = {"api_key": args.api_key, "timeout": args.timeout}
    checks = Checks()
    summary: Dict[str, Any] = {"scans": len(scans), "keypoints": KEYPOINTS, "seed": SEED}
    opts = {"keypoints": KEYPOINTS, "seed": SEED}

    with Client(args.grpc, **kw) as g, Client(args.http, transport="http", **kw) as h:
        clients = {"grpc": g, "http": h}

        def model():
            m = {t: c.model() for t, c in clients.items()}
            expect(m["grpc"].name == m["http"].name and m["grpc"].version == m["http"].version,
                   f"models differ: {m}")
            expect(m["grpc"].limits == m["http"].limits, "limits differ between transports")
            summary["model"] = {"name": m["grpc"].name, "version": m["grpc"].version,
                                "max_keypoints": m["grpc"].limits.max_keypoints,
                                "max_batch": m["grpc"].limits.max_batch}
            return summary["model"]

        checks.run("model", model)
        single: Dict[str, List[DetectResult]] = {}

        def detect_same():
            for t, c in clients.items():
                single[t] = [c.detect(s, **opts) for s in scans]
            for i, (a, b) in enumerate(zip(single["grpc"], single["http"])):
                expect(len(a) == KEYPOINTS, f"scan {i}: {len(a)} keypoints, asked {KEYPOINTS}")
                expect(a.positions.dtype == np.float32 and a.positions.shape == (KEYPOINTS, 3)
                       and a.sigmas.shape == (KEYPOINTS,), "positions (K,3) / sigmas (K,) float32")
                expect(bool(np.all(np.diff(a.sigmas) >= 0)), "sigmas ascending")
                same(a, b, f"scan {i}: gRPC vs HTTP")
                expect(a.model_version == b.model_version != "", "model_version")
                expect(a.proposals == b.proposals > 0, "proposals")
                expect(set(a.timings) >= {"queue", "network", "select"}, f"timings {a.timings}")
            first = single["grpc"][0]
            summary["detect"] = {"keypoints": len(first), "proposals": first.proposals,
                                 "first": first.positions[0].tolist(),
                                 "first_sigma": float(first.sigmas[0]),
                                 "model_version": first.model_version}
            return f"{len(scans)} scans, {KEYPOINTS} keypoints each, identical on both transports"

        checks.run("detect: same keypoints over gRPC and HTTP", detect_same)

        def detect_inputs():
            cloud = load_cloud(scans[0])
            for t, c in clients.items():
                same(c.detect(cloud, **opts), single[t][0], f"{t}: (N,4) array vs .bin path")
                same(c.detect(cloud[:, :3].copy(), **opts), single[t][0], f"{t}: (N,3) vs (N,4)")
            other = g.detect(scans[0], keypoints=KEYPOINTS, seed=SEED + 1)
            return {"other_seed_differs": not np.array_equal(other.positions, single["grpc"][0].positions)}

        checks.run("detect: arrays and paths agree", detect_inputs)

        def detect_descriptors():
            r = {t: c.detect(scans[0], keypoints=16, seed=SEED, descriptor="fpfh", nms_radius=0.5)
                 for t, c in clients.items()}
            a, b = r["grpc"], r["http"]
            same(a, b, "fpfh: gRPC vs HTTP")
            expect(a.descriptors is not None and a.descriptors.shape == (len(a), 33),
                   f"fpfh descriptors shape {None if a.descriptors is None else a.descriptors.shape}")
            expect(b.descriptors is not None and np.array_equal(a.descriptors, b.descriptors),
                   "descriptors differ between transports")
            expect(a.descriptor_kind == b.descriptor_kind == "fpfh", "descriptor kind")
            return {"shape": list(a.descriptors.shape), "radius": a.descriptor_radius}

        checks.run("detect: descriptors over gRPC and HTTP", detect_descriptors)

        def detect_many_order():
            out = {}
            for t, c in clients.items():
                many = c.detect_many(scans, **opts)
                expect(len(many) == len(scans), f"{t}: {len(many)} results for {len(scans)} scans")
                for i, (r, s) in enumerate(zip(many, single[t])):
                    expect(r.id == str(i), f"{t}: item {i} has id {r.id!r}")
                    same(r, s, f"{t}: detect_many[{i}] vs detect")
                rev = c.detect_many(list(reversed(scans)), ids=[f"r{i}" for i in range(len(scans))], **opts)
                for r, s in zip(rev, reversed(single[t])):
                    same(r, s, f"{t}: reversed detect_many")
                out[t] = [r.id for r in many]
            return out

        checks.run("detect_many: input order, both transports", detect_many_order)

        def detect_many_errors():
            bad = np.zeros((5, 3), dtype=np.float32)
            out = {}
            for t, c in clients.items():
                got = c.detect_many([scans[0], bad, scans[1]], **opts, errors="return")
                expect(isinstance(got[1], UsipError), f"{t}: item 1 is {type(got[1]).__name__}")
                expect(got[1].index == 1 and got[1].reason == "too_few_points",
                       f"{t}: item 1 error {got[1]!r}")
                same(got[0], single[t][0], f"{t}: item 0 beside a bad cloud")
                same(got[2], single[t][1], f"{t}: item 2 beside a bad cloud")
                try:
                    c.detect_many([scans[0], bad], **opts)
                    raise AssertionError(f"{t}: errors='raise' did not raise")
                except UsipError as e:
                    expect(e.index == 1, f"{t}: raised for index {e.index}")
                out[t] = got[1].reason
            return out

        checks.run("detect_many: a bad cloud fails alone", detect_many_errors)
        regs: Dict[str, Any] = {}

        def register():
            for t, c in clients.items():
                regs[t] = c.register(scans[0], scans[1])
                r = regs[t]
                expect(r.converged, f"{t}: not converged: {r.reason}")
                expect(r.transform.shape == (4, 4) and r.information.shape == (6, 6), "shapes")
                expect(np.allclose(r.transform[3], [0, 0, 0, 1]), "last row 0 0 0 1")
                expect(r.fitness is not None and r.rmse is not None, "ICP fitness and rmse")
            gap = pose_gap(regs["grpc"].transform, regs["http"].transform)
            expect(gap["rotation_deg"] < 0.01 and gap["translation_m"] < 0.001,
                   f"poses differ between transports: {gap}")
            summary["register"] = {t: reg_summary(r) for t, r in regs.items()}
            summary["register"]["transport_gap"] = gap
            return {"inliers": regs["grpc"].inliers, "fitness": regs["grpc"].fitness, **gap}

        checks.run("register: two real scans converge, same pose on both transports", register)

        def register_options():
            r = {t: c.register(scans[0], scans[1], refine="none", descriptor="shot", keypoints=128,
                               yaw_only=True) for t, c in clients.items()}
            expect(r["grpc"].fitness is None and r["http"].fitness is None, "no ICP, no fitness")
            gap = pose_gap(r["grpc"].transform, r["http"].transform)
            expect(gap["rotation_deg"] < 0.01 and gap["translation_m"] < 0.001, f"gap {gap}")
            return {"converged": r["grpc"].converged, **gap}

        checks.run("register: options (SHOT, no ICP, yaw only) on both transports", register_options)

        def errors():
            out: Dict[str, Dict[str, str]] = {}
            max_k = g.model().limits.max_keypoints
            cases = {
                "keypoint_count": lambda c: c.detect(scans[0], keypoints=0),
                "keypoint_count_over_max": lambda c: c.detect(scans[0], keypoints=max_k + 1),
                "empty_cloud": lambda c: c.detect(np.empty((0, 3), dtype=np.float32)),
                "sigma_threshold": lambda c: c.detect(scans[0], sigma_threshold=-1.0),
            }
            for name, call in cases.items():
                reason = name.replace("_over_max", "")
                out[name] = {t: expect_error(lambda: call(c), reason) for t, c in clients.items()}
            summary["errors"] = out
            return {k: v["grpc"] for k, v in out.items()}

        checks.run("errors: UsipError with the server's reason", errors)

        def auth():
            out = {}
            for t, target in (("grpc", args.grpc), ("http", args.http)):
                with Client(target, transport=t, api_key=args.api_key + "-wrong",
                            timeout=args.timeout) as c:
                    out[t] = expect_error(c.model, "unauthenticated", "UNAUTHENTICATED")
            return out

        if args.api_key:
            checks.run("auth: a wrong API key is UNAUTHENTICATED", auth)

    async def run_async():
        async with AsyncClient(args.grpc, **kw) as a, AsyncClient(args.http, transport="http", **kw) as ah:
            m = await a.model()
            r = await asyncio.gather(*(a.detect(s, **opts) for s in scans))
            for i, x in enumerate(r):
                same(x, single["grpc"][i], f"async detect {i}")
            many = await a.detect_many(scans, **opts)
            for i, x in enumerate(many):
                same(x, single["grpc"][i], f"async detect_many {i}")
            same(await ah.detect(scans[0], **opts), single["http"][0], "async HTTP detect")
            reg = await a.register(scans[0], scans[1])
            expect(reg.converged, f"async register: {reg.reason}")
            gap = pose_gap(reg.transform, regs["grpc"].transform) if "grpc" in regs else {}
            expect(not gap or (gap["rotation_deg"] < 0.01 and gap["translation_m"] < 0.001),
                   f"async pose differs: {gap}")
            try:
                await a.detect(scans[0], keypoints=0)
                raise AssertionError("async keypoints=0 succeeded")
            except UsipError as e:
                expect(e.reason == "keypoint_count", f"async error reason {e.reason}")
            return {"model": m.name, "concurrent_detects": len(r), "detect_many": len(many),
                    "register_converged": reg.converged}

    checks.run("async client (grpc.aio, and HTTP in threads)", lambda: asyncio.run(run_async()))

    summary["ok"] = checks.ok
    summary["checks"] = checks.results
    summary["failed"] = [r["name"] for r in checks.results if not r["ok"]]
    print(json.dumps(summary, indent=1, default=str))
    return 0 if checks.ok else 1


if __name__ == "__main__":
    sys.exit(main())
