//! The MLP-Mixer layer: `x += TokenMLP(LN(x)^T)^T`, then `x += ChannelMLP(LN(x))`, each MLP
//! `Linear -> GELU -> Linear`. Token mixing multiplies each sample's tokens by its
//! weights (`W1 (th x M) * LN(X_b)`, the sample's d channels as columns), [`GROUP`]
//! samples to a product, their channels side by side, in parallel over the batch; channel
//! mixing runs on all `B * M` rows at once.

use super::dense::Acc;
use super::layout::MixerParams;
use super::{NormCache, chunked_grad};
use crate::layers::{gelu_backward, gelu_cdf, gelu_from_cdf};
use rayon::prelude::*;

/// What one Mixer layer keeps for its backward pass.
#[derive(Debug, Default)]
pub(crate) struct MixerCache {
    token_norm: NormCache,
    /// Token-mixing activations, `B x th x d`.
    token_hidden: Hidden,
    channel_norm: NormCache,
    /// Channel-mixing activations, `B*M x ch`.
    channel_hidden: Hidden,
}

/// A hidden layer's pre-GELU activations and their `Phi`, from which the backward pass
/// gets the GELU outputs and derivatives without another `erf`.
#[derive(Debug, Default)]
struct Hidden {
    pre: Vec<f32>,
    cdf: Vec<f32>,
}

/// Samples whose token-mixing products run as one, their channels side by side as the
/// columns: a product packs its weight once, and with 32 channels a sample's columns
/// alone would use each packed value only 32 times. Every output element is the same
/// sum as in a product of its own sample. The weights' gradients are still summed
/// sample by sample, in order.
const GROUP: usize = 8;

/// `n` samples of `rows x d` values each, side by side: `rows x (n d)`.
fn side_by_side(samples: &[f32], rows: usize, d: usize) -> Vec<f32> {
    let n = samples.len() / (rows * d);
    let mut out = vec![0.0; samples.len()];
    for (j, sample) in samples.chunks_exact(rows * d).enumerate() {
        for (r, row) in sample.chunks_exact(d).enumerate() {
            out[(r * n + j) * d..][..d].copy_from_slice(row);
        }
    }
    out
}

/// The inverse of [`side_by_side`]: `rows x (n d)` columns back into `n` samples.
fn one_by_one(columns: &[f32], rows: usize, d: usize, samples: &mut [f32]) {
    let n = samples.len() / (rows * d);
    for (j, sample) in samples.chunks_exact_mut(rows * d).enumerate() {
        for (r, row) in sample.chunks_exact_mut(d).enumerate() {
            row.copy_from_slice(&columns[(r * n + j) * d..][..d]);
        }
    }
}

/// Elements per piece of the elementwise loops run in parallel.
const PIECE: usize = 1 << 14;

/// Runs `f` on matching pieces of `x`, `y` and `out` (all as long) in parallel.
fn par_pieces(x: &[f32], y: &[f32], out: &mut [f32], f: fn(&[f32], &[f32], &mut [f32])) {
    let pieces = x.par_chunks(PIECE).zip(y.par_chunks(PIECE));
    pieces
        .zip(out.par_chunks_mut(PIECE))
        .for_each(|((x, y), o)| f(x, y, o));
}

/// One Mixer layer on the residual stream `x` (`B x M x d`), in place.
pub(crate) fn forward(
    mx: &MixerParams,
    p: &[f32],
    x: &mut [f32],
    batch: usize,
    m: usize,
    d: usize,
) -> MixerCache {
    // Token mixing.
    let token_norm = NormCache::new(x, d, mx.token_norm, p);
    let a = &token_norm.out;
    let th = mx.token_in.rows;
    let mut h = vec![0.0; batch * th * d];
    let mut cdf = vec![0.0; batch * th * d];
    let hidden = h.par_chunks_mut(GROUP * th * d);
    let hidden = hidden.zip(cdf.par_chunks_mut(GROUP * th * d));
    let groups = hidden.zip(x.par_chunks_mut(GROUP * m * d));
    groups.enumerate().for_each(|(i, ((hg, cg), yg))| {
        let cols = yg.len() / m;
        let first = i * GROUP * m * d;
        let ag = side_by_side(&a[first..first + yg.len()], m, d);
        let mut hc = vec![0.0; th * cols];
        mx.token_in.forward_columns(p, &ag, cols, &mut hc);
        let cc: Vec<f32> = hc.iter().map(|&v| gelu_cdf(v)).collect();
        let mut gc = vec![0.0; th * cols];
        gelu_from_cdf(&hc, &cc, &mut gc);
        let mut yc = side_by_side(yg, m, d);
        mx.token_out.forward_columns(p, &gc, cols, &mut yc);
        one_by_one(&yc, m, d, yg);
        one_by_one(&hc, th, d, hg);
        one_by_one(&cc, th, d, cg);
    });
    let token_hidden = Hidden { pre: h, cdf };
    // Channel mixing.
    let rows = batch * m;
    let channel_norm = NormCache::new(x, d, mx.channel_norm, p);
    let h = mx.channel_in.forward(p, &channel_norm.out, rows);
    let cdf: Vec<f32> = h.par_iter().map(|&v| gelu_cdf(v)).collect();
    let mut g = vec![0.0; h.len()];
    par_pieces(&h, &cdf, &mut g, gelu_from_cdf);
    mx.channel_out.forward_residual(p, &g, rows, x);
    MixerCache {
        token_norm,
        token_hidden,
        channel_norm,
        channel_hidden: Hidden { pre: h, cdf },
    }
}

/// Backward through one Mixer layer: `dx` holds the gradient of its output and is
/// replaced by that of its input; weight gradients accumulate into `grad`.
#[allow(clippy::too_many_arguments)]
pub(crate) fn backward(
    mx: &MixerParams,
    p: &[f32],
    cache: &MixerCache,
    batch: usize,
    m: usize,
    d: usize,
    dx: &mut [f32],
    grad: &mut [f32],
) {
    let rows = batch * m;
    // Channel mixing.
    let ch = mx.channel_in.rows;
    let Hidden { pre, cdf } = &cache.channel_hidden;
    let mut g = vec![0.0; rows * ch];
    par_pieces(pre, cdf, &mut g, gelu_from_cdf);
    let mut dh = vec![0.0; rows * ch];
    let out = &mx.channel_out;
    out.backward(p, &g, dx, rows, out.grads(grad), &mut dh, Acc::Overwrite);
    par_pieces(pre, cdf, &mut dh, gelu_backward);
    let mut da = vec![0.0; rows * d];
    let inp = &mx.channel_in;
    let a = &cache.channel_norm.out;
    inp.backward(p, a, &dh, rows, inp.grads(grad), &mut da, Acc::Overwrite);
    cache
        .channel_norm
        .backward(&da, mx.channel_norm, p, grad, dx);
    // Token mixing, in groups of samples within fixed batch chunks; weight gradients
    // summed sample by sample over each chunk.
    let th = mx.token_in.rows;
    let mut da = vec![0.0; rows * d];
    let [w2, b2] = mx.token_out.ranges();
    let [w1, b1] = mx.token_in.ranges();
    let dx_in = &*dx;
    let hidden = &cache.token_hidden;
    chunked_grad(
        batch,
        &mut da,
        m * d,
        grad,
        &[w2, b2, w1, b1],
        |samples, da_c, parts| {
            let [g2w, g2b, g1w, g1b] = parts else { return };
            let start = samples.start;
            let das = da_c.chunks_mut(GROUP * m * d);
            for (first, dag) in (start..samples.end).step_by(GROUP).zip(das) {
                let n = dag.len() / (m * d);
                let cols = n * d;
                let dyg = &dx_in[first * m * d..(first + n) * m * d];
                let mut dhc = vec![0.0; th * cols];
                mx.token_out
                    .input_grad_columns(p, &side_by_side(dyg, m, d), cols, &mut dhc);
                let mut dh = vec![0.0; n * th * d];
                one_by_one(&dhc, th, d, &mut dh);
                for (j, dhb) in dh.chunks_exact_mut(th * d).enumerate() {
                    let b = first + j;
                    let dyb = &dx_in[b * m * d..(b + 1) * m * d];
                    let sample = b * th * d..(b + 1) * th * d;
                    let hb = &hidden.pre[sample.clone()];
                    let cb = &hidden.cdf[sample];
                    let mut g = vec![0.0; th * d];
                    gelu_from_cdf(hb, cb, &mut g);
                    mx.token_out
                        .weight_grads_columns(&g, dyb, d, (&mut *g2w, &mut *g2b));
                    gelu_backward(hb, cb, dhb);
                    let ab = &cache.token_norm.out[b * m * d..(b + 1) * m * d];
                    mx.token_in
                        .weight_grads_columns(ab, dhb, d, (&mut *g1w, &mut *g1b));
                }
                let mut dac = vec![0.0; m * cols];
                mx.token_in
                    .input_grad_columns(p, &side_by_side(&dh, th, d), cols, &mut dac);
                one_by_one(&dac, m, d, dag);
            }
        },
    );
    cache.token_norm.backward(&da, mx.token_norm, p, grad, dx);
}
