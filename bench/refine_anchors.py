#!/usr/bin/env python3
"""Refinement side by side: `flashmix eval --refine` against the same registration in
NumPy + SciPy and in Open3D, same stored points, same scans, same regressed poses.

    pip install numpy scipy open3d
    cargo build --release -p flashmix-host
    python3 bench/refine_anchors.py --model flashmix-accuracy/town/model \
        --buffer flashmix-accuracy/town/test.fmb

Runs `flashmix eval --refine` on the model folder (which writes the int8 poses of every
test scan as `poses-<sequence>-int8.tum`), reads `refine.fmr` (stored points and
normals) and the test buffer's sampled points, then registers every scan from its int8
pose:
- NumPy + SciPy: the algorithm of `flashmix_host::refine::icp` (at most 20 damped
  Gauss-Newton steps on point-to-plane residuals, Cauchy kernel, reach 6 m to 0.3 m,
  straight to the last reach once settled, turn about the sensor), one cKDTree over the
  stored points built once, vectorised over each scan's points;
- Open3D: `registration_icp`, point to plane with the same Cauchy kernel and schedule
  (one iteration per reach). Open3D builds a kd-tree of the target on every call, so the
  target is cropped to the stored points within 80 m of the prior first (included in its
  time).
Prints the median translation error and the milliseconds per scan of each (one thread);
the anchors register `--scans` evenly spaced test scans (Open3D takes about a second a
scan on the town's million stored points).
"""

import argparse
import json
import os
import struct
import subprocess
import time
import zlib

import numpy as np
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
STEPS, START, END = 20, 6.0, 0.3


def varint(b, o):
    v = s = 0
    while True:
        x = b[o]
        o += 1
        v |= (x & 0x7F) << s
        s += 7
        if x < 0x80:
            return v, o


def read_refine(path):
    b = open(path, "rb").read()
    assert b[:4] == b"FMRF" and zlib.crc32(b[:-4]) == struct.unpack("<I", b[-4:])[0]
    hlen = struct.unpack("<I", b[6:10])[0]
    h = b[10 : 10 + hlen]
    o = 4 + 16  # voxel f32, backbone id
    for _ in range(2):
        _, o = varint(h, o)
    k, o = varint(h, o)
    for _ in range(k):
        _, o = varint(h, o)
    n, o = varint(h, o)
    data = b[10 + hlen : -4]
    pts = np.frombuffer(data[: 12 * n], "<f4").reshape(n, 3).astype(np.float64)
    nrm = np.frombuffer(data[12 * n : 24 * n], "<f4").reshape(n, 3).astype(np.float64)
    return pts, nrm


def read_buffer(path):
    b = open(path, "rb").read()
    flen = struct.unpack("<I", b[-12:-8])[0]
    f = b[-12 - flen : -12]
    _, o = varint(f, 0)
    m, o = varint(f, o)
    d, o = varint(f, o)
    n, o = varint(f, o)
    rs = 4 + 4 + 8 + 56 + 12 * m + 2 * m * d + 4
    recs = np.frombuffer(b[: n * rs], np.uint8).reshape(n, rs)
    pose = np.frombuffer(recs[:, 16:72].tobytes(), "<f8").reshape(n, 7)
    xyz = np.frombuffer(recs[:, 72 : 72 + 12 * m].tobytes(), "<f4").reshape(n, m, 3)
    return pose, xyz.astype(np.float64)


def read_tum(paths):
    rows = []
    for p in paths:
        rows += [list(map(float, l.split())) for l in open(p) if l.strip()]
    a = np.array(rows)
    rot = Rotation.from_quat(a[:, 4:8]).as_matrix()  # qx qy qz qw
    return a[:, 1:4], rot


def icp_numpy(tree, pts, nrm, src, R, t):
    level, at_end = 0, False
    for _ in range(STEPS):
        reach = END if at_end else START * (END / START) ** (level / (STEPS - 1))
        turned = src @ R.T
        dist, idx = tree.query(turned + t, distance_upper_bound=reach)
        ok = np.isfinite(dist)
        n = nrm[idx[ok]]
        ok2 = np.any(n != 0, axis=1)
        p, q, n, tu = (turned + t)[ok][ok2], pts[idx[ok]][ok2], n[ok2], turned[ok][ok2]
        if len(p) < 16:
            break
        r = ((p - q) * n).sum(1)
        w = 1 / (1 + (r / (reach / 3)) ** 2)
        J = np.hstack([np.cross(tu, n), n])
        H = (J * w[:, None]).T @ J
        H += np.eye(6) * (1e-6 * np.trace(H) / 6 + 1e-9)
        dx = -np.linalg.solve(H, (J * w[:, None]).T @ r)
        R = Rotation.from_rotvec(dx[:3]).as_matrix() @ R
        t = t + dx[3:]
        level += 1
        at_end |= reach <= END * 1.0001
        if np.linalg.norm(dx[3:]) < 1e-4 and np.linalg.norm(dx[:3]) < 1e-5:
            if at_end:
                break
            at_end = True
    return R, t


def icp_open3d(o3d, pts, nrm, src, R, t):
    near = np.linalg.norm(pts - t, axis=1) < 80.0
    target = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts[near]))
    target.normals = o3d.utility.Vector3dVector(nrm[near])
    source = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(src))
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, t
    reg = o3d.pipelines.registration
    for it in range(STEPS):
        reach = START * (END / START) ** (it / (STEPS - 1))
        est = reg.TransformationEstimationPointToPlane(reg.CauchyLoss(reach / 3))
        T = reg.registration_icp(
            source, target, reach, T, est, reg.ICPConvergenceCriteria(max_iteration=1)
        ).transformation
    return T[:3, :3], T[:3, 3]


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--model", required=True)
    ap.add_argument("--buffer", required=True)
    ap.add_argument("--scans", type=int, default=200, help="test scans the anchors register (evenly spaced)")
    a = ap.parse_args()
    exe = os.path.join(ROOT, "target/release/flashmix")
    report = os.path.join(a.model, "anchor-report.json")
    out = subprocess.run(
        [exe, "eval", "--model", a.model, "--buffer", a.buffer, "--refine", "--out", report],
        check=True, capture_output=True, text=True,
    ).stdout
    r = json.load(open(report))
    refine = r["int8_refine"]
    names = sorted(r["per_sequence"])
    prior_t, prior_R = read_tum([os.path.join(a.model, f"poses-{s}-int8.tum") for s in names])
    pts, nrm = read_refine(os.path.join(a.model, "refine.fmr"))
    truth, xyz = read_buffer(a.buffer)
    print(out.strip())
    print(f"flashmix:    median {refine['metrics']['t_median_m']:.3f} m, "
          f"{refine['refine_ms_per_scan']:.2f} ms per scan")
    t0 = time.perf_counter()
    tree = cKDTree(pts)
    build = time.perf_counter() - t0
    for name in ["numpy+scipy", "open3d"]:
        if name == "open3d":
            try:
                import open3d as o3d
            except ImportError:
                print("open3d: not installed")
                continue
        errs, t0 = [], time.perf_counter()
        pick = np.linspace(0, len(xyz) - 1, min(a.scans, len(xyz))).astype(int)
        for i in pick:
            R, t = prior_R[i], prior_t[i]
            if name == "open3d":
                R, t = icp_open3d(o3d, pts, nrm, xyz[i], R, t)
            else:
                R, t = icp_numpy(tree, pts, nrm, xyz[i], R, t)
            errs.append(np.linalg.norm(t - truth[i, :3]))
        ms = 1e3 * (time.perf_counter() - t0) / len(pick)
        extra = f" (kd-tree built once in {1e3 * build:.0f} ms)" if name != "open3d" else ""
        print(f"{name + ':':12} median {np.median(errs):.3f} m (no fallback, {len(pick)} scans), {ms:.2f} ms per scan{extra}")


if __name__ == "__main__":
    main()
