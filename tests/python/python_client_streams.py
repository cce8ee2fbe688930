#!/usr/bin/env python3
"""Exercises the streaming and multi-cloud calls of `usip_client` against a running `usip serve`.

    python python_client_streams.py --grpc 127.0.0.1:50051 --http 127.0.0.1:8080 \
        --scans 000000.bin 000001.bin 000002.bin 000003.bin [--poses relative_poses_icp.txt]

Checks, with the blocking and the asyncio client: detect_stream answers each scan as detect
does, in order, a refused scan in its place, and stops cleanly; register_candidates ranks the
true neighbour (the second scan) first among a noise cloud and farther scans, with Register's
pose for each; register_features from detect answers (keypoints and descriptors, also through
np.save / np.load) gives Register's RANSAC pose exactly and its ICP pose within 0.2 m / 1 deg;
register_stream chains its links into its poses, skips a refused cloud, and (with --poses) lands
on the reference poses; the HTTP transport refuses all four calls. Prints a JSON summary on
stdout and exits 1 when any check fails.
"""

from __future__ import annotations

import argparse
import asyncio
import io
import json
import sys
import time
import traceback
from pathlib import Path
from typing import Any, Callable, Dict, List, Optional

import numpy as np

from usip_client import AsyncClient, Client, DetectResult, Features, OdometryStep, UsipError

KEYPOINTS = 32
SEED = 7
#: Register's detection defaults, so stored features are the ones Register detects itself.
#: Detections as Register takes them: the shipped model registers with its learned descriptor.
REGISTER_DETECT = {"keypoints": 256, "descriptor": "learned", "seed": 0}
#: How far the RANSAC-only pose of stored features may be from Register's ICP-refined one.
ICP_GAP = {"translation_m": 0.2, "rotation_deg": 1.0}
#: How far a chained odometry pose may be from the reference (ICP) pose.
CHAIN_GAP = {"translation_m": 0.3, "rotation_deg": 1.0}


class Checks:
    def __init__(self) -> None:
        self.results: List[Dict[str, Any]] = []

    def run(self, name: str, fn: Callable[[], Any]) -> Any:
        t = time.monotonic()
        try:
            detail, ok = fn(), True
        except Exception as e:  # noqa: BLE001 - every failure is reported, none stops the rest
            detail, ok = f"{type(e).__name__}: {e}", False
            traceback.print_exc(file=sys.stderr)
        self.results.append({"name": name, "ok": ok, "seconds": round(time.monotonic() - t, 3),
                             "detail": detail})
        print(f"{'ok  ' if ok else 'FAIL'} {name}: {detail}", file=sys.stderr)
        return detail if ok else None

    @property
    def ok(self) -> bool:
        return all(r["ok"] for r in self.results)


def expect(cond: bool, what: str) -> None:
    if not cond:
        raise AssertionError(what)


def same(a: DetectResult, b: DetectResult, what: str) -> None:
    expect(np.array_equal(a.positions, b.positions) and np.array_equal(a.sigmas, b.sigmas),
           f"{what}: keypoints differ")
    expect(a.proposals == b.proposals, f"{what}: proposals {a.proposals} vs {b.proposals}")
    expect((a.descriptors is None) == (b.descriptors is None)
           and (a.descriptors is None or np.array_equal(a.descriptors, b.descriptors)),
           f"{what}: descriptors differ")


def pose_gap(a: np.ndarray, b: np.ndarray) -> Dict[str, float]:
    """Rotation angle (degrees) and translation (metres) between two poses."""
    d = np.linalg.inv(a) @ b
    angle = np.degrees(np.arccos(np.clip((np.trace(d[:3, :3]) - 1) / 2, -1, 1)))
    return {"rotation_deg": float(angle), "translation_m": float(np.linalg.norm(d[:3, 3]))}


def within(gap: Dict[str, float], limit: Dict[str, float]) -> bool:
    return gap["rotation_deg"] < limit["rotation_deg"] and gap["translation_m"] < limit["translation_m"]


def reference_poses(path: Optional[Path], names: List[str]) -> Dict[int, np.ndarray]:
    """Scan k's pose in scan 0's frame, from `i j fit rmse r00 .. tz` lines (T maps i into j)."""
    if path is None:
        return {}
    out: Dict[int, np.ndarray] = {0: np.eye(4)}
    for line in path.read_text().splitlines():
        f = line.split()
        if not f or f[0].startswith("#") or f[0] != names[0] or f[1] not in names:
            continue
        t = np.eye(4)
        t[:3, :] = np.array([float(v) for v in f[4:16]]).reshape(3, 4)
        out[names.index(f[1])] = np.linalg.inv(t)
    return out


def noise_cloud() -> np.ndarray:
    """120,000 points uniform in an 80 x 80 x 4 m slab: nothing a scan registers onto."""
    rng = np.random.default_rng(23)
    n = 120_000
    return np.column_stack([rng.uniform(-40, 40, n), rng.uniform(-40, 40, n),
                            rng.uniform(-2, 2, n)]).astype(np.float32)


def stored(f: Features) -> Features:
    """`f` through np.save / np.load, as features kept on disk would come back."""
    buf = io.BytesIO()
    np.savez(buf, positions=f.positions, descriptors=f.descriptors)
    buf.seek(0)
    z = np.load(buf)
    return Features(positions=z["positions"], descriptors=z["descriptors"], kind=f.kind,
                    radius=f.radius)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--grpc", required=True, help="host:port of the gRPC listener")
    ap.add_argument("--http", required=True, help="host:port of the HTTP listener")
    ap.add_argument("--scans", required=True, nargs="+", type=Path,
                    help="at least four consecutive KITTI .bin scans")
    ap.add_argument("--poses", type=Path, default=None,
                    help="reference poses between the scans (relative_poses_icp.txt format)")
    ap.add_argument("--api-key", default=None)
    ap.add_argument("--timeout", type=float, default=120.0)
    args = ap.parse_args()
    if len(args.scans) < 4:
        ap.error("--scans needs at least four scans")
    scans = [str(s) for s in args.scans[:4]]
    kw: Dict[str, Any] = {"api_key": args.api_key, "timeout": args.timeout}
    opts = {"keypoints": KEYPOINTS, "seed": SEED, "descriptor": "fpfh"}
    checks = Checks()
    summary: Dict[str, Any] = {"scans": len(scans)}
    reference = reference_poses(args.poses, [s.name for s in args.scans[:4]])
    unary: List[DetectResult] = []
    sync: Dict[str, Any] = {}

    with Client(args.grpc, **kw) as c:
        def detect_stream():
            unary.extend(c.detect(s, **opts) for s in scans[:3])
            got = list(c.detect_stream(iter(scans[:3]), **opts))
            expect(len(got) == 3, f"{len(got)} answers for 3 scans")
            for i, (g, u) in enumerate(zip(got, unary)):
                expect(g.id == str(i), f"answer {i} has id {g.id!r}")
                expect(len(g) == KEYPOINTS and g.descriptors.shape == (KEYPOINTS, 33), "shapes")
                same(g, u, f"stream answer {i} vs detect")
            named = [r.id for r in c.detect_stream(scans[:3], ids=["a", "b", "c"], **opts)]
            expect(named == ["a", "b", "c"], f"ids {named}")
            summary["detect_stream"] = {"first": got[1].positions[0].tolist(),
                                        "first_sigma": float(got[1].sigmas[0]),
                                        "proposals": got[1].proposals}
            sync["detect_stream"] = got
            return {"answers": len(got), "keypoints": KEYPOINTS, "equal_to_detect": True}

        checks.run("detect_stream: each answer is detect's, in order", detect_stream)

        def detect_stream_errors():
            bad = np.zeros((5, 3), dtype=np.float32)
            got = list(c.detect_stream([scans[0], bad, scans[1]], errors="return", **opts))
            expect(isinstance(got[1], UsipError) and got[1].index == 1
                   and got[1].reason == "too_few_points", f"item 1: {got[1]!r}")
            same(got[0], unary[0], "before the refused scan")
            same(got[2], unary[1], "after the refused scan")
            seen: List[Any] = []
            try:
                for r in c.detect_stream([scans[0], bad, scans[1]], **opts):
                    seen.append(r)
                raise AssertionError("errors='raise' did not raise")
            except UsipError as e:
                expect(e.index == 1 and len(seen) == 1, f"raised at {e.index} after {len(seen)}")
            # a cloud that cannot be sent ends the stream after the answers before it
            seen = []
            try:
                for r in c.detect_stream([scans[0], np.zeros((5, 2))], **opts):
                    seen.append(r)
                raise AssertionError("a (5, 2) array was sent")
            except ValueError as e:
                expect(len(seen) == 1, f"{len(seen)} answers before the ValueError ({e})")
            # stopping early cancels the call; the channel goes on serving
            for r in c.detect_stream(scans * 3, **opts):
                same(r, unary[0], "the first of a stream stopped early")
                break
            same(c.detect(scans[0], **opts), unary[0], "detect after a cancelled stream")
            return {"refused": got[1].reason, "message": got[1].message}

        checks.run("detect_stream: a refused scan in its place, early stop", detect_stream_errors)

        def candidates():
            few = np.tile(np.float32([1, 2, 3]), (4, 1))
            order = ["noise", "scan 3", "few points", "scan 1", "scan 2"]
            r = c.register_candidates(scans[0], [noise_cloud(), scans[3], few, scans[1], scans[2]],
                                      id="loop")
            expect(r.id == "loop" and len(r) == 5, f"id {r.id!r}, {len(r)} results")
            expect(r.best == 3, f"best is {r.best} ({order[r.best] if r.best is not None else None}),"
                   f" scores {r.scores.tolist()}")
            expect(r.best_registration is r[3].registration, "best_registration")
            scores = r.scores
            expect(scores[3] > max(np.delete(scores, 3)), f"the neighbour's score is not the highest: {scores}")
            expect(not r[0].registration.converged and r[0].score == 0, "noise converged")
            expect(r[2].registration is None and r[2].error is not None
                   and r[2].error.reason == "too_few_points" and r[2].error.index == 2
                   and r[2].error.message.startswith("candidates[2]."), f"few points: {r[2].error!r}")
            for i, target in ((1, scans[3]), (3, scans[1]), (4, scans[2])):
                reg = r[i].registration
                expect(reg.converged and r[i].score == reg.inliers, f"{order[i]}: {reg.reason}")
                pair = c.register(scans[0], target)
                expect(np.abs(pair.transform - reg.transform).max() < 1e-6,
                       f"{order[i]}: not Register's pose")
            if 1 in reference:
                gap = pose_gap(r[3].registration.transform, np.linalg.inv(reference[1]))
                expect(within(gap, CHAIN_GAP), f"the neighbour's pose is off the reference: {gap}")
            summary["candidates"] = {"best": r.best, "scores": scores.tolist()}
            sync["candidates"] = r
            return {"best": order[r.best], "scores": dict(zip(order, scores.tolist()))}

        checks.run("register_candidates: the true neighbour first", candidates)

        def features():
            d = [c.detect(s, **REGISTER_DETECT) for s in scans[:2]]
            f = c.register_features(d[0], d[1], id="stored")
            ransac = c.register(scans[0], scans[1], refine="none")
            icp = c.register(scans[0], scans[1])
            expect(f.converged and f.id == "stored", f"not converged: {f.reason}")
            expect(f.fitness is None and f.rmse is None, "fitness without ICP")
            expect(f.inliers == ransac.inliers and np.abs(f.transform - ransac.transform).max() < 1e-9,
                   f"not Register's RANSAC pose: {pose_gap(f.transform, ransac.transform)}")
            gap = pose_gap(f.transform, icp.transform)
            expect(within(gap, ICP_GAP), f"{gap} from Register's ICP pose")
            kept = c.register_features(stored(d[0].features()), stored(d[1].features()))
            expect(np.array_equal(kept.transform, f.transform), "stored features register otherwise")
            try:
                c.register_features(d[0], d[1], keypoints=64)
                raise AssertionError("a detection option was sent")
            except TypeError:
                pass
            try:
                c.register_features(c.detect(scans[0]), d[1])
                raise AssertionError("a detection without descriptors was sent")
            except ValueError:
                pass
            summary["register_features"] = {"transform": f.transform.tolist(), "icp_gap": gap,
                                            "inliers": f.inliers}
            sync["features"] = f
            return {"inliers": f.inliers, "icp_gap": gap}

        checks.run("register_features: Register's pose from stored keypoints and descriptors", features)

        def stream():
            clouds: List[Any] = [scans[0], scans[1], np.zeros((5, 3), dtype=np.float32),
                                 scans[2], scans[3]]
            ids = ["s0", "s1", "broken", "s2", "s3"]
            got = list(c.register_stream(clouds, ids=ids, errors="return"))
            expect([g.id if isinstance(g, OdometryStep) else ids[g.index] for g in got] == ids,
                   "one answer a cloud, in order")
            broken = got[2]
            expect(isinstance(broken, UsipError) and broken.index == 2
                   and broken.reason == "too_few_points", f"the broken cloud: {broken!r}")
            steps = [g for g in got if isinstance(g, OdometryStep)]
            expect(steps[0].registration is None and np.array_equal(steps[0].pose, np.eye(4)),
                   "the first cloud is the frame")
            gaps = {}
            for k in range(1, 4):
                link = steps[k].registration
                expect(link.converged and not steps[k].extrapolated, f"link {k}: {link.reason}")
                chained = steps[k - 1].pose @ link.transform
                expect(np.abs(chained - steps[k].pose).max() < 1e-9, f"pose {k} is not the chain")
                pair = c.register(scans[k], scans[k - 1])
                expect(np.abs(pair.transform - link.transform).max() < 1e-6,
                       f"link {k} is not Register's pose of scan {k} in scan {k - 1}")
                if k in reference:
                    gaps[k] = pose_gap(steps[k].pose, reference[k])
                    expect(within(gaps[k], CHAIN_GAP), f"pose {k} off the reference: {gaps[k]}")
            summary["register_stream"] = {"poses": [s.pose.tolist() for s in steps],
                                          "reference_gaps": gaps}
            sync["stream"] = steps
            return {"links": 3, "reference_gaps": gaps}

        checks.run("register_stream: the poses chain the links", stream)

    def http_refuses():
        out = {}
        with Client(args.http, transport="http", **kw) as h:
            calls = {
                "detect_stream": lambda: h.detect_stream(scans),
                "register_stream": lambda: h.register_stream(scans),
                "register_candidates": lambda: h.register_candidates(scans[0], scans[1:]),
                "register_features": lambda: h.register_features(unary[0], unary[1]),
            }
            for name, call in calls.items():
                try:
                    call()
                    raise AssertionError(f"{name} over HTTP did not refuse")
                except NotImplementedError as e:
                    expect("gRPC only" in str(e) and name in str(e), f"{name}: {e}")
                    out[name] = str(e)
        return out

    checks.run("http: the four calls are gRPC only", http_refuses)

    async def run_async():
        async with AsyncClient(args.grpc, **kw) as a:
            async def clouds():
                for s in scans[:3]:
                    await asyncio.sleep(0)
                    yield s
            got = [r async for r in a.detect_stream(clouds(), **opts)]
            for i, r in enumerate(got):
                same(r, unary[i], f"async stream answer {i}")
            got = [r async for r in a.detect_stream(scans[:3], **opts)]
            expect(len(got) == 3, "async stream from a list")
            if "candidates" in sync:
                r = await a.register_candidates(scans[0], [noise_cloud(), scans[3], scans[1]])
                expect(r.best == 2 and np.array_equal(r[2].registration.transform,
                                                      sync["candidates"][3].registration.transform),
                       f"async candidates: best {r.best}")
            if "features" in sync:
                d = await asyncio.gather(*(a.detect(s, **REGISTER_DETECT) for s in scans[:2]))
                f = await a.register_features(d[0], d[1])
                expect(np.array_equal(f.transform, sync["features"].transform), "async features")
            if "stream" in sync:
                steps = [s async for s in a.register_stream(scans)]
                for k, (x, y) in enumerate(zip(steps, sync["stream"])):
                    expect(np.array_equal(x.pose, y.pose), f"async odometry pose {k}")
            refused = 0
            async with AsyncClient(args.http, transport="http", **kw) as ah:
                for call in (lambda: ah.detect_stream(scans), lambda: ah.register_stream(scans)):
                    try:
                        call()
                    except NotImplementedError:
                        refused += 1
                try:
                    await ah.register_candidates(scans[0], scans[1:])
                except NotImplementedError:
                    refused += 1
            expect(refused == 3, f"async HTTP refused {refused} of 3")
            return {"detect_stream": len(got), "same_as_blocking": True}

    checks.run("async client: the same answers", lambda: asyncio.run(run_async()))

    summary["ok"] = checks.ok
    summary["checks"] = checks.results
    summary["failed"] = [r["name"] for r in checks.results if not r["ok"]]
    print(json.dumps(summary, indent=1, default=str))
    return 0 if checks.ok else 1


if __name__ == "__main__":
    sys.exit(main())
