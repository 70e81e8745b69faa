#!/usr/bin/env python3
"""FPS side by side: flashmix-core against the `fpsample` package, same points, one run.

    pip install fpsample numpy
    python3 bench/fps_vs_fpsample.py

Builds the `fps_time` example in release mode, then for 1024 of 30 k and 4096 of 50 k
LiDAR-like points, and 1024 of 4 186 (a voxelised scan's size), prints the best of
five runs of each (flashmix's plain loop and bucketed sampler, which the example checks
pick the same points; fpsample's vanilla and kd-line samplers), the ratios, and whether
fpsample's two picked the same first indices as ours (its kd-line sampler does not start
from `start_idx`, so its picks differ from the exact ones).
"""
import os
import subprocess
import sys
import tempfile
import time

import fpsample
import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def cloud(n, seed=1):
    rng = np.random.default_rng(seed)
    r = rng.uniform(1.0, 60.0, n)
    a = rng.uniform(0.0, 2 * np.pi, n)
    z = rng.uniform(-3.0, 3.0, n)
    return np.stack([r * np.cos(a), r * np.sin(a), z], axis=1).astype(np.float32)


def best_ms(fn, reps=5):
    best = float("inf")
    out = None
    for _ in range(reps):
        t = time.perf_counter()
        out = fn()
        best = min(best, (time.perf_counter() - t) * 1e3)
    return best, out


def main():
    subprocess.run(["cargo", "build", "--release", "-q", "-p", "flashmix-core", "--example", "fps_time"],
                   cwd=ROOT, check=True)
    exe = os.path.join(ROOT, "target", "release", "examples", "fps_time")
    print(f"{'size':<16}{'plain ms':>10}{'bucketed ms':>13}{'fpsample vanilla ms':>21}"
          f"{'fpsample kdline ms':>20}{'vanilla/plain':>15}{'kdline/bucketed':>17}  same first picks: vanilla, kdline")
    for n, m in [(30_000, 1024), (50_000, 4096), (4_186, 1024)]:
        pts = cloud(n)
        with tempfile.NamedTemporaryFile(suffix=".f32", delete=False) as f:
            f.write(pts.astype("<f4").tobytes())
            path = f.name
        try:
            res = subprocess.run([exe, path, str(m), "0", "5"], capture_output=True, text=True, check=True)
        finally:
            os.unlink(path)
        ours = float(res.stdout.split("best_ms=")[1].split()[0])
        buck = float(res.stdout.split("bucketed_ms=")[1].split()[0])
        first = res.stdout.split("first ")[1].strip()
        van, idx = best_ms(lambda: fpsample.fps_sampling(pts, m, start_idx=0))
        kd, kidx = best_ms(lambda: fpsample.bucket_fps_kdline_sampling(pts, m, h=7, start_idx=0))
        same = [str(list(int(i) for i in x[:8])) == first for x in (idx, kidx)]
        print(f"{m} of {n:<9}{ours:>10.1f}{buck:>13.2f}{van:>21.1f}{kd:>20.2f}"
              f"{van / ours:>15.2f}{kd / buck:>17.2f}  {same[0]}, {same[1]}")


if __name__ == "__main__":
    sys.exit(main())
