//! Channel mixing, `x += W2 GELU(W1 LN(x) + b1) + b2` on each of the batch's `B * M`
//! rows, a block of [`BLOCK`] rows at a time: the block's LayerNorm, both products, GELU
//! and the residual run while its rows are in the cache, where whole-batch stages read
//! and wrote every `B * M x d` intermediate in turn (32 MB each at M = 1024). The
//! forward pass keeps the normalised rows, their `1 / std` and the hidden layer's
//! pre-activations with their `Phi`; the LayerNorm's output and the GELU outputs are made
//! again from those. Every forward value is the same bits as the whole-batch stages'
//! (each element is the same sum). The backward pass sums the weights' gradients over
//! fixed chunks of rows, block by block, and the chunks in order, so they do not depend
//! on the thread count.

use crate::layers::{
    gelu_backward, gelu_cdfs, gelu_from_cdf, layer_norm_backward_rows, layer_norm_output,
    layer_norm_rows,
};
use crate::network::dense::Acc;
use crate::network::layout::MixerParams;
use crate::network::{chunked_grad, zeros};
use rayon::prelude::*;

/// Rows per block: 32 KB of a 32-wide stream.
const BLOCK: usize = 256;

/// What channel mixing keeps for its backward pass.
#[derive(Debug, Default)]
pub(crate) struct ChannelCache {
    /// LayerNorm's normalised rows, `B*M x d`.
    hat: Vec<f32>,
    /// Their `1 / std`, one per row.
    rstd: Vec<f32>,
    /// The hidden layer's pre-activations, `B*M x ch`.
    pre: Vec<f32>,
    /// Their `Phi`, from which the backward pass has GELU without another `erf`.
    cdf: Vec<f32>,
}

/// Channel mixing of the residual stream `x` (rows of `d`), in place.
pub(crate) fn forward(mx: &MixerParams, p: &[f32], x: &mut [f32], d: usize) -> ChannelCache {
    let ch = mx.channel_in.rows;
    let rows = x.len() / d;
    let mut c = ChannelCache {
        hat: zeros(rows * d),
        rstd: zeros(rows),
        pre: zeros(rows * ch),
        cdf: zeros(rows * ch),
    };
    let (gain, bias) = (mx.channel_norm.gain(p), mx.channel_norm.bias(p));
    let blocks = x
        .par_chunks_mut(BLOCK * d)
        .zip(c.hat.par_chunks_mut(BLOCK * d))
        .zip(c.rstd.par_chunks_mut(BLOCK))
        .zip(c.pre.par_chunks_mut(BLOCK * ch))
        .zip(c.cdf.par_chunks_mut(BLOCK * ch));
    let scratch = || (vec![0.0; BLOCK * d], vec![0.0; BLOCK * ch]);
    blocks.for_each_init(scratch, |(a, g), ((((xb, hat), rstd), pre), cdf)| {
        let n = rstd.len();
        let (a, g) = (&mut a[..n * d], &mut g[..n * ch]);
        layer_norm_rows(xb, d, gain, bias, hat, a, rstd);
        mx.channel_in.forward_into(p, a, n, pre);
        gelu_cdfs(pre, cdf);
        gelu_from_cdf(pre, cdf, g);
        mx.channel_out.forward_residual(p, g, n, xb);
    });
    c
}

/// Backward through channel mixing: `dx` holds the gradient of its output and is
/// replaced by that of its input; the gradients of its weights, biases and LayerNorm
/// accumulate into `grad`.
pub(crate) fn backward(
    mx: &MixerParams,
    p: &[f32],
    c: &ChannelCache,
    d: usize,
    dx: &mut [f32],
    grad: &mut [f32],
) {
    let (inp, out, norm) = (&mx.channel_in, &mx.channel_out, mx.channel_norm);
    let ch = inp.rows;
    let rows = dx.len() / d;
    let (gain, bias) = (norm.gain(p), norm.bias(p));
    let [w2, b2] = out.ranges();
    let [w1, b1] = inp.ranges();
    let ranges = [w2, b2, w1, b1, norm.g..norm.g + d, norm.b..norm.b + d];
    chunked_grad(rows, BLOCK, dx, d, grad, &ranges, |span, dxc, parts| {
        let [g2w, g2b, g1w, g1b, gg, gb] = parts else {
            return;
        };
        let (mut a, mut g) = (vec![0.0; BLOCK * d], vec![0.0; BLOCK * ch]);
        let (mut dh, mut da) = (vec![0.0; BLOCK * ch], vec![0.0; BLOCK * d]);
        for (k, dy) in dxc.chunks_mut(BLOCK * d).enumerate() {
            let n = dy.len() / d;
            let first = span.start + k * BLOCK;
            let hat = &c.hat[first * d..(first + n) * d];
            let rstd = &c.rstd[first..first + n];
            let pre = &c.pre[first * ch..(first + n) * ch];
            let cdf = &c.cdf[first * ch..(first + n) * ch];
            let (a, g) = (&mut a[..n * d], &mut g[..n * ch]);
            let (dh, da) = (&mut dh[..n * ch], &mut da[..n * d]);
            layer_norm_output(hat, d, gain, bias, a);
            gelu_from_cdf(pre, cdf, g);
            out.backward(p, g, dy, n, (&mut *g2w, &mut *g2b), dh, Acc::Overwrite);
            gelu_backward(pre, cdf, dh);
            inp.backward(p, a, dh, n, (&mut *g1w, &mut *g1b), da, Acc::Overwrite);
            layer_norm_backward_rows(da, hat, rstd, d, gain, gg, gb, dy);
        }
    });
}
