//! The MLP-Mixer layer: `x += TokenMLP(LN(x)^T)^T`, then `x += ChannelMLP(LN(x))`, each MLP
//! `Linear -> GELU -> Linear`. Token mixing runs per sample (`W1 (th x M) * LN(X_b)`, the
//! sample's d channels as columns) in parallel over the batch; channel mixing runs on all
//! `B * M` rows at once.

use super::dense::Acc;
use super::layout::MixerParams;
use super::{NormCache, chunked_grad};
use crate::layers::{gelu, gelu_grad};
use rayon::prelude::*;

/// What one Mixer layer keeps for its backward pass.
#[derive(Debug, Default)]
pub(crate) struct MixerCache {
    token_norm: NormCache,
    /// Pre-GELU token-mixing activations, `B x th x d`.
    token_hidden: Vec<f32>,
    channel_norm: NormCache,
    /// Pre-GELU channel-mixing activations, `B*M x ch`.
    channel_hidden: Vec<f32>,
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
    let samples = h.par_chunks_mut(th * d).zip(x.par_chunks_mut(m * d));
    samples.enumerate().for_each(|(b, (hb, yb))| {
        mx.token_in
            .forward_columns(p, &a[b * m * d..(b + 1) * m * d], d, hb);
        let g: Vec<f32> = hb.iter().map(|&v| gelu(v)).collect();
        mx.token_out.forward_columns(p, &g, d, yb);
    });
    let token_hidden = h;
    // Channel mixing.
    let rows = batch * m;
    let channel_norm = NormCache::new(x, d, mx.channel_norm, p);
    let h = mx.channel_in.forward(p, &channel_norm.out, rows);
    let g: Vec<f32> = h.iter().map(|&v| gelu(v)).collect();
    mx.channel_out.forward_residual(p, &g, rows, x);
    MixerCache {
        token_norm,
        token_hidden,
        channel_norm,
        channel_hidden: h,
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
    let hpre = &cache.channel_hidden;
    let g: Vec<f32> = hpre.iter().map(|&v| gelu(v)).collect();
    let mut dh = vec![0.0; rows * ch];
    let out = &mx.channel_out;
    out.backward(p, &g, dx, rows, out.grads(grad), &mut dh, Acc::Overwrite);
    dh.iter_mut()
        .zip(hpre)
        .for_each(|(v, &x)| *v *= gelu_grad(x));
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
                let hb = &cache.token_hidden[b * th * d..(b + 1) * th * d];
                let g: Vec<f32> = hb.iter().map(|&v| gelu(v)).collect();
                let mut dh = vec![0.0; th * d];
                mx.token_out
                    .backward_columns(p, &g, dyb, d, (g2w, g2b), &mut dh);
                dh.iter_mut().zip(hb).for_each(|(v, &x)| *v *= gelu_grad(x));
                let ab = &cache.token_norm.out[b * m * d..(b + 1) * m * d];
                let dab = &mut da_c[j * m * d..(j + 1) * m * d];
                mx.token_in.backward_columns(p, ab, &dh, d, (g1w, g1b), dab);
            }
        },
    );
    cache.token_norm.backward(&da, mx.token_norm, p, grad, dx);
}
