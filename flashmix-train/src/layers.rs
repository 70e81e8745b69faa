//! The elementwise and normalising layers of the regressor, forward and backward. Linear
//! layers are products in [`crate::gemm`]; these are the pieces between them.

#![allow(clippy::needless_range_loop)] // index arithmetic over rows and columns

/// LayerNorm epsilon (PyTorch's, and the core's).
pub const LN_EPS: f32 = 1e-5;
/// BatchNorm epsilon (PyTorch's).
pub const BN_EPS: f32 = 1e-5;

/// LayerNorm over rows of `n`: writes `xhat` (normalised) and `y = xhat * g + b`, and
/// each row's `1 / std`.
pub fn layer_norm(
    x: &[f32],
    n: usize,
    g: &[f32],
    b: &[f32],
    xhat: &mut [f32],
    y: &mut [f32],
    rstd: &mut [f32],
) {
    for (((xr, hr), yr), rs) in x
        .chunks_exact(n)
        .zip(xhat.chunks_exact_mut(n))
        .zip(y.chunks_exact_mut(n))
        .zip(rstd.iter_mut())
    {
        let mean = xr.iter().sum::<f32>() / n as f32;
        let var = xr.iter().map(|v| (v - mean) * (v - mean)).sum::<f32>() / n as f32;
        *rs = 1.0 / (var + LN_EPS).sqrt();
        for c in 0..n {
            hr[c] = (xr[c] - mean) * *rs;
            yr[c] = hr[c] * g[c] + b[c];
        }
    }
}

#[allow(clippy::too_many_arguments)]
/// LayerNorm backward: from `dy`, accumulates `dg`, `db` and adds the input gradient to `dx`.
pub fn layer_norm_backward(
    dy: &[f32],
    xhat: &[f32],
    rstd: &[f32],
    n: usize,
    g: &[f32],
    dg: &mut [f32],
    db: &mut [f32],
    dx: &mut [f32],
) {
    for (((dyr, hr), &rs), dxr) in dy
        .chunks_exact(n)
        .zip(xhat.chunks_exact(n))
        .zip(rstd)
        .zip(dx.chunks_exact_mut(n))
    {
        let (mut m1, mut m2) = (0.0f32, 0.0f32);
        for c in 0..n {
            let dh = dyr[c] * g[c];
            dg[c] += dyr[c] * hr[c];
            db[c] += dyr[c];
            m1 += dh;
            m2 += dh * hr[c];
        }
        let (m1, m2) = (m1 / n as f32, m2 / n as f32);
        for c in 0..n {
            dxr[c] += rs * (dyr[c] * g[c] - m1 - hr[c] * m2);
        }
    }
}

/// Exact GELU `x * Phi(x)` (PyTorch's default, and the core's).
pub fn gelu(x: f32) -> f32 {
    0.5 * x * (1.0 + libm_erf(x * std::f32::consts::FRAC_1_SQRT_2))
}

/// d GELU / dx.
pub fn gelu_grad(x: f32) -> f32 {
    let cdf = 0.5 * (1.0 + libm_erf(x * std::f32::consts::FRAC_1_SQRT_2));
    let pdf = (-0.5 * x * x).exp() / (2.0 * std::f32::consts::PI).sqrt();
    cdf + x * pdf
}

/// The same `erf` as the core's GELU, so trained and exported models agree.
fn libm_erf(x: f32) -> f32 {
    libm::erff(x)
}

/// BatchNorm over a `rows x n` batch (training mode): per-column batch statistics,
/// writes `xhat`, `y`, each column's `1 / std`, and updates the running statistics with
/// `momentum` (PyTorch's convention, unbiased running variance).
#[allow(clippy::too_many_arguments)]
pub fn batch_norm_train(
    z: &[f32],
    rows: usize,
    n: usize,
    g: &[f32],
    b: &[f32],
    xhat: &mut [f32],
    y: &mut [f32],
    rstd: &mut [f32],
    running: &mut [f32],
    momentum: f32,
) {
    for c in 0..n {
        let mean = (0..rows).map(|r| z[r * n + c]).sum::<f32>() / rows as f32;
        let var = (0..rows)
            .map(|r| (z[r * n + c] - mean).powi(2))
            .sum::<f32>()
            / rows as f32;
        rstd[c] = 1.0 / (var + BN_EPS).sqrt();
        for r in 0..rows {
            let h = (z[r * n + c] - mean) * rstd[c];
            xhat[r * n + c] = h;
            y[r * n + c] = h * g[c] + b[c];
        }
        let unbiased = if rows > 1 {
            var * rows as f32 / (rows - 1) as f32
        } else {
            var
        };
        running[c] = (1.0 - momentum) * running[c] + momentum * mean;
        running[n + c] = (1.0 - momentum) * running[n + c] + momentum * unbiased;
    }
}

/// BatchNorm in evaluation mode, with the running statistics.
pub fn batch_norm_eval(z: &[f32], n: usize, g: &[f32], b: &[f32], running: &[f32], y: &mut [f32]) {
    for (zr, yr) in z.chunks_exact(n).zip(y.chunks_exact_mut(n)) {
        for c in 0..n {
            yr[c] = (zr[c] - running[c]) / (running[n + c] + BN_EPS).sqrt() * g[c] + b[c];
        }
    }
}

/// BatchNorm backward (training mode): accumulates `dg`, `db`, writes `dz`.
#[allow(clippy::too_many_arguments)]
pub fn batch_norm_backward(
    dy: &[f32],
    xhat: &[f32],
    rstd: &[f32],
    rows: usize,
    n: usize,
    g: &[f32],
    dg: &mut [f32],
    db: &mut [f32],
    dz: &mut [f32],
) {
    for c in 0..n {
        let (mut s1, mut s2) = (0.0f32, 0.0f32);
        for r in 0..rows {
            let dh = dy[r * n + c] * g[c];
            dg[c] += dy[r * n + c] * xhat[r * n + c];
            db[c] += dy[r * n + c];
            s1 += dh;
            s2 += dh * xhat[r * n + c];
        }
        let (m1, m2) = (s1 / rows as f32, s2 / rows as f32);
        for r in 0..rows {
            dz[r * n + c] = rstd[c] * (dy[r * n + c] * g[c] - m1 - xhat[r * n + c] * m2);
        }
    }
}
