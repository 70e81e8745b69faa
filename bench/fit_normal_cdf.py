#!/usr/bin/env python3
"""The coefficients of `flashmix-train/src/normal.rs`: the standard normal CDF's
polynomials, fitted in float64 and printed as the Rust constants.

    pip install numpy
    python3 bench/fit_normal_cdf.py

With z = x / sqrt(2) and Phi(x) = (1 + erf(z)) / 2:
- |z| < SPLIT: erf(z) = z P(z^2), P of degree 5 with P(0) = 2 / sqrt(pi), relative
  error weighted;
- SPLIT <= |z| < 4: erfc(|z|) = exp(Q(|z| - MID) - z^2), Q of degree 10 over
  [SPLIT, 4], absolute error in the exponent (which is erfc's relative error);
- exp on |r| <= ln(2) / 2: E of degree 6, relative error weighted.
Each fit is weighted least squares on Chebyshev nodes, reweighted (Lawson's method)
towards the minimax polynomial. The float64 fits are within 6e-9 of each function; the
error that is left in float32 is the polynomials' evaluation (the tests bound it).
"""

import math

import numpy as np

SPLIT = 0.75
TOP = 4.0


def minimax(x, y, degree, weight):
    """Coefficients, lowest power first, and the weighted maximum error."""
    a = np.vander(x, degree + 1, increasing=True)
    w = np.ones_like(x)
    for _ in range(80):
        c, *_ = np.linalg.lstsq(a * (weight * w)[:, None], y * weight * w, rcond=None)
        e = np.abs(a @ c - y) * weight
        w = w * np.sqrt(e / e.max()) + 1e-12
        w /= w.mean()
    return c, float((np.abs(a @ c - y) * weight).max())


def nodes(lo, hi, n=6000):
    return (np.cos(np.linspace(0.0, math.pi, n)) * (hi - lo) + hi + lo) / 2


def rust(name, c):
    # The shortest decimal that reads back as the same float32.
    values = ", ".join(np.format_float_positional(np.float32(v), unique=True) for v in c)
    return f"const {name}: [f32; {len(c)}] = [{values}];"


def main():
    erf = np.vectorize(math.erf)
    erfc = np.vectorize(math.erfc)
    z = nodes(0.0, SPLIT)
    z = z[z > 1e-5]
    # P's first coefficient is 2 / sqrt(pi) itself (erf's slope at 0, the constant in
    # the code); the others fit what is left, P(s) - 2 / sqrt(pi) = s R(s).
    lead = 2 / math.sqrt(math.pi)
    s = z * z
    rest, ep = minimax(s, (erf(z) / z - lead) / s, 4, s * z / erf(z))
    p = np.concatenate([[lead], rest])
    mid = (SPLIT + TOP) / 2
    t = nodes(SPLIT, TOP)
    q, eq = minimax(t - mid, np.log(erfc(t)) + t * t, 10, np.ones_like(t))
    r = nodes(-math.log(2) / 2, math.log(2) / 2)
    e, ee = minimax(r, np.exp(r), 6, np.exp(-r))
    print(f"// float64 fits: P {ep:.2e}, Q {eq:.2e}, E {ee:.2e}")
    print(f"const SPLIT: f32 = {SPLIT!r};")
    print(f"const MID: f32 = {mid!r};")
    print(rust("P", p))
    print(rust("Q", q))
    print(rust("E", e))


if __name__ == "__main__":
    main()
