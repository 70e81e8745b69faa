#!/usr/bin/env python3
"""The FlashMix scene regressor in PyTorch fp32, timed side by side with `flashmix bench train`.

Same architecture and step as `flashmix_train::bench::train_step_samples_per_s`: one
Mixer layer (token MLP M -> M -> M, channel MLP d -> d -> d, LayerNorm, GELU, residuals),
LayerNorm -> Linear(d -> l) -> ReLU -> mean over points, 6 x [Linear(l -> l), BatchNorm,
ReLU, Dropout 0.08], translation and log-quaternion heads, the 2048 x 2048 projector;
pose L1 (rotation weight 50) plus Barlow Twins (s = 1e-4, consecutive scans paired),
backward, Adam. Random data, batch 256, eager mode; fp32, and bf16 autocast (the products
in bfloat16, the weights, gradients and optimiser state in fp32).

    pip install torch numpy
    cargo build --release -p flashmix-host
    python3 bench/torch_regressor.py [--points 512 1024] [--batch 256] [--steps 3]
                                     [--bf16 auto|on|off] [--flashmix target/release/flashmix]

Prints one table: samples/s of both, the ratios to fp32 and to bf16, and GFLOP/s of each
against this machine's GEMM peaks as PyTorch's own 2048^3 matmul measures them (fp32, and
bf16 where it runs), on all cores. Both use every core (flashmix: rayon over the samples
of the batch); PyTorch runs again on one thread for reference.

The bf16 column runs only where the CPU has bf16 products (`--bf16 auto`, the default:
the `avx512_bf16` or `amx_bf16` flag in /proc/cpuinfo on x86-64, `bf16` among an Arm
CPU's features); elsewhere PyTorch emulates them at a small fraction of its fp32 speed,
which says nothing of a bf16 path and takes minutes, and the script says why it skips
the column. `--bf16 on` runs it anyway, `--bf16 off` (or `--no-bf16`) never.
"""

import argparse
import re
import subprocess
import time

import torch
from torch import nn

D, L, DEPTH, PROJ = 32, 1024, 6, 2048


class Regressor(nn.Module):
    def __init__(self, m):
        super().__init__()
        self.tok_ln, self.ch_ln, self.agg_ln = nn.LayerNorm(D), nn.LayerNorm(D), nn.LayerNorm(D)
        self.tok = nn.Sequential(nn.Linear(m, m), nn.GELU(), nn.Linear(m, m))
        self.ch = nn.Sequential(nn.Linear(D, D), nn.GELU(), nn.Linear(D, D))
        self.agg = nn.Linear(D, L)
        layers = []
        for _ in range(DEPTH):
            layers += [nn.Linear(L, L), nn.BatchNorm1d(L), nn.ReLU(), nn.Dropout(0.08)]
        self.pred = nn.Sequential(*layers)
        self.t_head, self.q_head = nn.Linear(L, 3), nn.Linear(L, 3)
        self.proj = nn.Sequential(nn.Linear(L, PROJ), nn.ReLU(), nn.Linear(PROJ, PROJ))

    def forward(self, x):  # x: B x M x d
        x = x + self.tok(self.tok_ln(x).transpose(1, 2)).transpose(1, 2)
        x = x + self.ch(self.ch_ln(x))
        g = torch.relu(self.agg(self.agg_ln(x))).mean(dim=1)
        h = self.pred(g)
        return self.t_head(h), self.q_head(h), self.proj(g)


def barlow_twins(a, b):
    a = (a - a.mean(0)) / (a.std(0) + 1e-7)
    b = (b - b.mean(0)) / (b.std(0) + 1e-7)
    c = a.T @ b / a.shape[0]
    diag = torch.diagonal(c)
    return ((diag - 1) ** 2).sum() + 0.005 * ((c**2).sum() - (diag**2).sum())


def torch_samples_per_s(m, batch, steps, threads, bf16=False):
    torch.set_num_threads(threads)
    torch.manual_seed(1)
    net = Regressor(m).train()
    opt = torch.optim.Adam(net.parameters(), lr=1e-3)
    x = torch.rand(batch, m, D) * 2 - 1
    tt, tq = torch.rand(batch, 3), torch.rand(batch, 3)

    def step():
        # bf16 autocast: products in bfloat16 (AVX-512 BF16 / AMX through oneDNN where the
        # CPU has them), weights, gradients and Adam's state in fp32.
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
            t, q, z = net(x)
            loss = (t - tt).abs().mean() + 50 * (q - tq).abs().mean()
            loss = loss + 1e-4 * barlow_twins(z[0::2].float(), z[1::2].float())
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()

    step()
    start = time.perf_counter()
    for _ in range(steps):
        step()
    return batch * steps / (time.perf_counter() - start)


def bf16_products():
    """(has them, why): whether this CPU multiplies bf16 in hardware, from its flags."""
    try:
        with open("/proc/cpuinfo") as f:
            words = set(f.read().split())
    except OSError as e:
        return False, f"cannot read /proc/cpuinfo ({e.strerror})"
    found = sorted(words & {"avx512_bf16", "amx_bf16"})
    if found:
        return True, "the CPU has " + " and ".join(found)
    if "asimd" in words and "bf16" in words:
        return True, "the CPU has Arm's bf16 instructions"
    return False, ("the CPU has no bf16 products (no avx512_bf16, amx_bf16 or Arm bf16 "
                   "in /proc/cpuinfo): PyTorch would emulate them")


def gemm_peak_gflops(threads, dtype=torch.float32):
    torch.set_num_threads(threads)
    a, b = torch.randn(2048, 2048, dtype=dtype), torch.randn(2048, 2048, dtype=dtype)
    a @ b
    start = time.perf_counter()
    reps = 8
    for _ in range(reps):
        a @ b
    return reps * 2 * 2048**3 / (time.perf_counter() - start) / 1e9


def flops_per_sample(m):
    """2 x multiply-adds of forward, x3 for forward + backward."""
    macs = 2 * m * m * D + 2 * D * D * m + m * D * L + DEPTH * L * L + 6 * L
    macs += L * PROJ + PROJ * PROJ
    return 3 * 2 * macs


def flashmix_samples_per_s(binary, m, batch, steps):
    out = subprocess.run(
        [binary, "bench", "train", "--points", str(m), "--batch", str(batch),
         "--steps", str(steps)],
        check=True, capture_output=True, text=True,
    ).stdout
    return float(re.search(r"samples_per_s=([0-9.]+)", out).group(1))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--points", type=int, nargs="+", default=[512, 1024])
    ap.add_argument("--batch", type=int, default=256)
    ap.add_argument("--steps", type=int, default=3)
    ap.add_argument("--bf16", choices=["auto", "on", "off"], default="auto",
                    help="the bf16 autocast column: where the CPU has bf16 products (auto), "
                         "always, or never")
    ap.add_argument("--no-bf16", action="store_true", help="the same as --bf16 off")
    ap.add_argument("--flashmix", default="target/release/flashmix", help="the binary to time")
    args = ap.parse_args()
    cores = torch.get_num_threads()
    has_bf16, why = bf16_products()
    mode = "off" if args.no_bf16 else args.bf16
    run_bf16 = mode == "on" or (mode == "auto" and has_bf16)
    if mode == "auto":
        print(f"bf16 column: {'runs' if has_bf16 else 'skipped'}, {why}")
    peak1, peak_all = gemm_peak_gflops(1), gemm_peak_gflops(cores)
    print(f"fp32 GEMM peak (torch 2048^3 matmul): {peak1:.0f} GFLOP/s on 1 thread, "
          f"{peak_all:.0f} on {cores}")
    if run_bf16:
        peak_bf16 = gemm_peak_gflops(cores, torch.bfloat16)
        print(f"bf16 GEMM peak (torch 2048^3 matmul): {peak_bf16:.0f} GFLOP/s on {cores}")
    print(f"| M | flashmix ({cores} cores) | torch fp32 ({cores} threads) | torch bf16 autocast "
          f"({cores} threads) | torch fp32 (1 thread) | flashmix / torch fp32 "
          f"| flashmix / torch bf16 | flashmix GFLOP/s (% of fp32 peak) "
          f"| torch fp32 GFLOP/s (% of fp32 peak) |")
    print("|---|---|---|---|---|---|---|---|---|")
    for m in args.points:
        ours = flashmix_samples_per_s(args.flashmix, m, args.batch, args.steps)
        t_all = torch_samples_per_s(m, args.batch, args.steps, cores)
        if run_bf16:
            t_bf16 = torch_samples_per_s(m, args.batch, args.steps, cores, bf16=True)
        t_one = torch_samples_per_s(m, args.batch, args.steps, 1)
        f = flops_per_sample(m) / 1e9
        bf16 = f"{t_bf16:.1f} ({100 * t_bf16 * f / peak_bf16:.0f} % of bf16 peak)" if run_bf16 else "-"
        ratio_bf16 = f"{ours / t_bf16:.2f}" if run_bf16 else "-"
        print(f"| {m} | {ours:.1f} | {t_all:.1f} | {bf16} | {t_one:.1f} | "
              f"{ours / t_all:.2f} | {ratio_bf16} | "
              f"{ours * f:.0f} ({100 * ours * f / peak_all:.0f} %) | "
              f"{t_all * f:.0f} ({100 * t_all * f / peak_all:.0f} %) |")


if __name__ == "__main__":
    main()
