//! The elementwise and normalising layers of the regressor, forward and backward. Linear
//! layers are products in [`crate::gemm`]; these are the pieces between them.

#![allow(clippy::needless_range_loop)] // index arithmetic over rows and columns

use crate::normal;
use rayon::prelude::*;

/// LayerNorm epsilon (PyTorch's, and the core's).
pub const LN_EPS: f32 = 1e-5;
/// BatchNorm epsilon (PyTorch's).
pub const BN_EPS: f32 = 1e-5;

/// Rows per piece of the LayerNorm loops run in parallel.
const LN_ROWS: usize = 512;

/// LayerNorm over rows of `n`: writes `xhat` (normalised) and `y = xhat * g + b`, and
/// each row's `1 / std`. Rows are independent, so pieces of them run in parallel.
pub fn layer_norm(
    x: &[f32],
    n: usize,
    g: &[f32],
    b: &[f32],
    xhat: &mut [f32],
    y: &mut [f32],
    rstd: &mut [f32],
) {
    let pieces = x
        .par_chunks(LN_ROWS * n)
        .zip(xhat.par_chunks_mut(LN_ROWS * n));
    let pieces = pieces.zip(y.par_chunks_mut(LN_ROWS * n));
    let pieces = pieces.zip(rstd.par_chunks_mut(LN_ROWS));
    pieces.for_each(|(((x, xhat), y), rstd)| layer_norm_rows(x, n, g, b, xhat, y, rstd));
}

/// [`layer_norm`] on the calling thread.
pub fn layer_norm_rows(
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
        }
        layer_norm_output(hr, n, g, b, yr);
    }
}

/// A LayerNorm's output `xhat * g + b` again, from the normalised values it kept: the
/// same bits as the `y` of [`layer_norm`].
pub fn layer_norm_output(xhat: &[f32], n: usize, g: &[f32], b: &[f32], y: &mut [f32]) {
    for (yr, hr) in y.chunks_exact_mut(n).zip(xhat.chunks_exact(n)) {
        for c in 0..n {
            yr[c] = hr[c] * g[c] + b[c];
        }
    }
}

#[allow(clippy::too_many_arguments)]
/// LayerNorm backward: from `dy`, accumulates `dg`, `db` and adds the input gradient to
/// `dx`. The gain and bias gradients are summed over the rows in order; the input
/// gradients, row by row, run on pieces of rows in parallel.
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
    // The gain and bias gradients a piece of columns at a time (each column's sum over
    // the rows in order), beside the input gradients a piece of rows at a time.
    let params = || {
        let columns = dg
            .par_chunks_mut(LN_COLUMNS)
            .zip(db.par_chunks_mut(LN_COLUMNS));
        columns
            .enumerate()
            .for_each(|(k, (dg, db))| layer_norm_param_grads(dy, xhat, n, k * LN_COLUMNS, dg, db));
    };
    let inputs = || {
        let pieces = dy.par_chunks(LN_ROWS * n).zip(xhat.par_chunks(LN_ROWS * n));
        let pieces = pieces.zip(rstd.par_chunks(LN_ROWS));
        let pieces = pieces.zip(dx.par_chunks_mut(LN_ROWS * n));
        pieces
            .for_each(|(((dy, xhat), rstd), dx)| layer_norm_input_grads(dy, xhat, rstd, n, g, dx));
    };
    rayon::join(params, inputs);
}

/// Columns per piece of [`layer_norm_backward`]'s gain and bias gradients: 16 values,
/// one cache line of each row.
const LN_COLUMNS: usize = 16;

/// [`layer_norm_backward`] on the calling thread.
#[allow(clippy::too_many_arguments)]
pub fn layer_norm_backward_rows(
    dy: &[f32],
    xhat: &[f32],
    rstd: &[f32],
    n: usize,
    g: &[f32],
    dg: &mut [f32],
    db: &mut [f32],
    dx: &mut [f32],
) {
    layer_norm_param_grads(dy, xhat, n, 0, dg, db);
    layer_norm_input_grads(dy, xhat, rstd, n, g, dx);
}

/// The gain's and the bias's gradients of the columns from `first` on (as many as `dg`
/// holds), each summed over the rows in order.
fn layer_norm_param_grads(
    dy: &[f32],
    xhat: &[f32],
    n: usize,
    first: usize,
    dg: &mut [f32],
    db: &mut [f32],
) {
    let w = dg.len();
    for (dyr, hr) in dy.chunks_exact(n).zip(xhat.chunks_exact(n)) {
        let (dyr, hr) = (&dyr[first..first + w], &hr[first..first + w]);
        for c in 0..w {
            dg[c] += dyr[c] * hr[c];
            db[c] += dyr[c];
        }
    }
}

/// The input gradients of rows, added to `dx`.
fn layer_norm_input_grads(
    dy: &[f32],
    xhat: &[f32],
    rstd: &[f32],
    n: usize,
    g: &[f32],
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
            m1 += dh;
            m2 += dh * hr[c];
        }
        let (m1, m2) = (m1 / n as f32, m2 / n as f32);
        for c in 0..n {
            dxr[c] += rs * (dyr[c] * g[c] - m1 - hr[c] * m2);
        }
    }
}

/// `Phi(x)`, the standard normal CDF by which exact GELU (PyTorch's default, and the
/// core's) scales its input: [`crate::normal::cdf`], within 1e-7 of the core's
/// `(1 + erf(x / sqrt 2)) / 2`, in a form whose loops vectorise.
pub fn gelu_cdf(x: f32) -> f32 {
    normal::cdf(x)
}

normal::wide! {
    /// [`gelu_cdf`] of each pre-activation of `h`, into `cdf`.
    pub fn gelu_cdfs(h: &[f32], cdf: &mut [f32]) {
        for (c, &x) in cdf.iter_mut().zip(h) {
            *c = gelu_cdf(x);
        }
    }
}

/// d GELU / dx at `x` from its `Phi(x)`, kept by the forward pass so that the backward
/// pass needs no other `erf`.
#[inline(always)]
fn gelu_grad(x: f32, cdf: f32) -> f32 {
    cdf + x * normal::pdf(x)
}

/// The GELU outputs `g = h * Phi(h)` of the pre-activations `h` from their CDF (kept by
/// the forward pass for [`gelu_backward`]).
pub fn gelu_from_cdf(h: &[f32], cdf: &[f32], g: &mut [f32]) {
    for ((&x, &c), g) in h.iter().zip(cdf).zip(g) {
        *g = x * c;
    }
}

normal::wide! {
    /// Multiplies the output gradient `dg` in place by GELU's derivative at `h`, from
    /// the kept CDF: `dg` becomes the pre-activations' gradient.
    pub fn gelu_backward(h: &[f32], cdf: &[f32], dg: &mut [f32]) {
        for ((&x, &c), v) in h.iter().zip(cdf).zip(dg) {
            *v *= gelu_grad(x, c);
        }
    }
}

/// Columns per piece of the BatchNorm loops over columns run in parallel.
const BN_COLUMNS: usize = 64;

/// BatchNorm over a `rows x n` batch (training mode): per-column batch statistics,
/// writes `xhat`, `y`, each column's `1 / std`, and updates the running statistics with
/// `momentum` (PyTorch's convention, unbiased running variance). Each column's sums run
/// over the rows in order, pieces of columns in parallel; the rows are then normalised
/// in parallel.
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
    let (mut mean, mut var) = (vec![0.0f32; n], vec![0.0f32; n]);
    let columns = mean
        .par_chunks_mut(BN_COLUMNS)
        .zip(var.par_chunks_mut(BN_COLUMNS));
    columns.enumerate().for_each(|(k, (mean, var))| {
        let piece = k * BN_COLUMNS..k * BN_COLUMNS + mean.len();
        for zr in z.chunks_exact(n) {
            mean.iter_mut()
                .zip(&zr[piece.clone()])
                .for_each(|(m, v)| *m += v);
        }
        mean.iter_mut().for_each(|m| *m /= rows as f32);
        for zr in z.chunks_exact(n) {
            let zr = &zr[piece.clone()];
            for c in 0..mean.len() {
                var[c] += (zr[c] - mean[c]).powi(2);
            }
        }
        var.iter_mut().for_each(|v| *v /= rows as f32);
    });
    for c in 0..n {
        rstd[c] = 1.0 / (var[c] + BN_EPS).sqrt();
    }
    let rstd = &*rstd;
    let out = xhat.par_chunks_mut(n).zip(y.par_chunks_mut(n));
    out.zip(z.par_chunks(n)).for_each(|((hr, yr), zr)| {
        for c in 0..n {
            let h = (zr[c] - mean[c]) * rstd[c];
            hr[c] = h;
            yr[c] = h * g[c] + b[c];
        }
    });
    for c in 0..n {
        let unbiased = if rows > 1 {
            var[c] * rows as f32 / (rows - 1) as f32
        } else {
            var[c]
        };
        running[c] = (1.0 - momentum) * running[c] + momentum * mean[c];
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

/// BatchNorm backward (training mode): accumulates `dg`, `db`, writes `dz`. Each
/// column's sums run over the rows in order, pieces of columns in parallel.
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
    let (mut m1, mut m2) = (vec![0.0f32; n], vec![0.0f32; n]);
    let columns = m1
        .par_chunks_mut(BN_COLUMNS)
        .zip(m2.par_chunks_mut(BN_COLUMNS));
    let columns = columns.zip(
        dg.par_chunks_mut(BN_COLUMNS)
            .zip(db.par_chunks_mut(BN_COLUMNS)),
    );
    columns.enumerate().for_each(|(k, ((s1, s2), (dg, db)))| {
        let first = k * BN_COLUMNS;
        let piece = first..first + s1.len();
        for (dyr, hr) in dy.chunks_exact(n).zip(xhat.chunks_exact(n)) {
            let (dyr, hr) = (&dyr[piece.clone()], &hr[piece.clone()]);
            for c in 0..s1.len() {
                let dh = dyr[c] * g[first + c];
                dg[c] += dyr[c] * hr[c];
                db[c] += dyr[c];
                s1[c] += dh;
                s2[c] += dh * hr[c];
            }
        }
        s1.iter_mut().for_each(|s| *s /= rows as f32);
        s2.iter_mut().for_each(|s| *s /= rows as f32);
    });
    let rows_in = dy.par_chunks(n).zip(xhat.par_chunks(n));
    rows_in
        .zip(dz.par_chunks_mut(n))
        .for_each(|((dyr, hr), dzr)| {
            for c in 0..n {
                dzr[c] = rstd[c] * (dyr[c] * g[c] - m1[c] - hr[c] * m2[c]);
            }
        });
}
