#!/usr/bin/env python3
"""FPS side by side: flashmix-core against the `fpsample` package, same points, one run.

    pip install fpsample numpy
    python3 bench/fps_vs_fpsample.py

Builds the `fps_time` example in release mode, then for 1024 of 30 k and 4096 of 50 k
LiDAR-like points prints the best of five runs of each, the ratio, and whether the
vanilla samplers picked the same indices.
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
    print(f"{'size':<16}{'flashmix ms':>12}{'fpsample vanilla ms':>21}{'fpsample kdline ms':>20}"
          f"{'vanilla/flashmix':>18}{'kdline/flashmix':>17}  same picks")
    for n, m in [(30_000, 1024), (50_000, 4096)]:
        pts = cloud(n)
        with tempfile.NamedTemporaryFile(suffix=".f32", delete=False) as f:
            f.write(pts.astype("<f4").tobytes())
            path = f.name
        try:
            res = subprocess.run([exe, path, str(m), "0", "5"], capture_output=True, text=True, check=True)
        finally:
            os.unlink(path)
        ours = float(res.stdout.split("best_ms=")[1].split()[0])
        first = res.stdout.split("first ")[1].strip()
        van, idx = best_ms(lambda: fpsample.fps_sampling(pts, m, start_idx=0))
        kd, _ = best_ms(lambda: fpsample.bucket_fps_kdline_sampling(pts, m, h=7, start_idx=0))
        same = str(list(int(i) for i in idx[:8])) == first
        print(f"{m} of {n:<9}{ours:>12.1f}{van:>21.1f}{kd:>20.1f}{van / ours:>18.2f}{kd / ours:>17.2f}  {same}")


if __name__ == "__main__":
    sys.exit(main())
