//! The MLP-Mixer layer: `x += TokenMLP(LN(x)^T)^T`, then `x += ChannelMLP(LN(x))`, each MLP
//! `Linear -> GELU -> Linear`. Token mixing runs per sample (`W1 (th x M) * LN(X_b)`, the
//! sample's d channels as columns) in parallel over the batch; channel mixing runs on all
//! `B * M` rows at once.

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
    let hidden = h.par_chunks_mut(th * d).zip(cdf.par_chunks_mut(th * d));
    let samples = hidden.zip(x.par_chunks_mut(m * d));
    samples.enumerate().for_each(|(b, ((hb, cb), yb))| {
        mx.token_in
            .forward_columns(p, &a[b * m * d..(b + 1) * m * d], d, hb);
        cb.iter_mut().zip(&*hb).for_each(|(c, &v)| *c = gelu_cdf(v));
        let mut g = vec![0.0; th * d];
        gelu_from_cdf(hb, cb, &mut g);
        mx.token_out.forward_columns(p, &g, d, yb);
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
    // Token mixing, per sample, weight gradients summed over fixed batch chunks.
    let th = mx.token_in.rows;
    let mut da = vec![0.0; rows * d];
    let [w2, b2] = mx.token_out.ranges();
    let [w1, b1] = mx.token_in.ranges();
    let dx_in = &*dx;
    chunked_grad(
        batch,
        &mut da,
        m * d,
        grad,
        &[w2, b2, w1, b1],
        |samples, da_c, parts| {
            let [g2w, g2b, g1w, g1b] = parts else { return };
            for (j, b) in samples.enumerate() {
                let dyb = &dx_in[b * m * d..(b + 1) * m * d];
                let sample = b * th * d..(b + 1) * th * d;
                let hb = &cache.token_hidden.pre[sample.clone()];
                let cb = &cache.token_hidden.cdf[sample];
                let mut g = vec![0.0; th * d];
                gelu_from_cdf(hb, cb, &mut g);
                let mut dh = vec![0.0; th * d];
                mx.token_out
                    .backward_columns(p, &g, dyb, d, (g2w, g2b), &mut dh);
                gelu_backward(hb, cb, &mut dh);
                let ab = &cache.token_norm.out[b * m * d..(b + 1) * m * d];
                let dab = &mut da_c[j * m * d..(j + 1) * m * d];
                mx.token_in.backward_columns(p, ab, &dh, d, (g1w, g1b), dab);
            }
        },
    );
    cache.token_norm.backward(&da, mx.token_norm, p, grad, dx);
}
