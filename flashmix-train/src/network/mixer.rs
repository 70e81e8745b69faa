//! The MLP-Mixer layer: `x += TokenMLP(LN(x)^T)^T`, then `x += ChannelMLP(LN(x))`, each MLP
//! `Linear -> GELU -> Linear`. Token mixing multiplies each sample's tokens by its
//! weights (`W1 (th x M) * LN(X_b)`, the sample's d channels as columns), [`GROUP`]
//! samples to a product, their channels side by side, in parallel over the batch; channel
//! mixing ([`channel`]) runs on blocks of the batch's `B * M` rows.

mod channel;

use super::layout::MixerParams;
use super::{NormCache, chunked_grad, zeros};
use crate::layers::{gelu_backward, gelu_cdfs, gelu_from_cdf};
use rayon::prelude::*;

/// What one Mixer layer keeps for its backward pass.
#[derive(Debug, Default)]
pub(crate) struct MixerCache {
    token_norm: NormCache,
    /// Token-mixing activations, `B x th x d`, each [`GROUP`] of samples side by side
    /// (`th x (GROUP d)`) as its products make and use them.
    token_hidden: Hidden,
    channel: channel::ChannelCache,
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
/// sum as in a product of its own sample; a weight's gradient is one product over the
/// group's `GROUP d` columns, added to the chunk's sum group by group.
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
    let mut h = zeros(batch * th * d);
    let mut cdf = zeros(batch * th * d);
    let hidden = h.par_chunks_mut(GROUP * th * d);
    let hidden = hidden.zip(cdf.par_chunks_mut(GROUP * th * d));
    let groups = hidden.zip(x.par_chunks_mut(GROUP * m * d));
    groups.enumerate().for_each(|(i, ((hc, cc), yg))| {
        let cols = yg.len() / m;
        let first = i * GROUP * m * d;
        let ag = side_by_side(&a[first..first + yg.len()], m, d);
        mx.token_in.forward_columns(p, &ag, cols, hc);
        gelu_cdfs(hc, cc);
        let mut gc = vec![0.0; th * cols];
        gelu_from_cdf(hc, cc, &mut gc);
        let mut yc = side_by_side(yg, m, d);
        mx.token_out.forward_columns(p, &gc, cols, &mut yc);
        one_by_one(&yc, m, d, yg);
    });
    let token_hidden = Hidden { pre: h, cdf };
    let channel = channel::forward(mx, p, x, d);
    MixerCache {
        token_norm,
        token_hidden,
        channel,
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
    channel::backward(mx, p, &cache.channel, d, dx, grad);
    // Token mixing, in the forward pass's groups of samples within fixed batch chunks
    // (each a whole number of groups); weight gradients summed group by group over each
    // chunk.
    let th = mx.token_in.rows;
    let mut da = zeros(batch * m * d);
    let [w2, b2] = mx.token_out.ranges();
    let [w1, b1] = mx.token_in.ranges();
    let dx_in = &*dx;
    let hidden = &cache.token_hidden;
    chunked_grad(
        batch,
        GROUP,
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
                let dyc = side_by_side(&dx_in[first * m * d..(first + n) * m * d], m, d);
                let group = first * th * d..(first + n) * th * d;
                let (hc, cc) = (&hidden.pre[group.clone()], &hidden.cdf[group]);
                let mut gc = vec![0.0; th * cols];
                gelu_from_cdf(hc, cc, &mut gc);
                mx.token_out
                    .weight_grads_columns(&gc, &dyc, cols, (&mut *g2w, &mut *g2b));
                let mut dhc = vec![0.0; th * cols];
                mx.token_out.input_grad_columns(p, &dyc, cols, &mut dhc);
                gelu_backward(hc, cc, &mut dhc);
                let a = &cache.token_norm.out[first * m * d..(first + n) * m * d];
                let ac = side_by_side(a, m, d);
                mx.token_in
                    .weight_grads_columns(&ac, &dhc, cols, (&mut *g1w, &mut *g1b));
                let mut dac = vec![0.0; m * cols];
                mx.token_in.input_grad_columns(p, &dhc, cols, &mut dac);
                one_by_one(&dac, m, d, dag);
            }
        },
    );
    cache.token_norm.backward(&da, mx.token_norm, p, grad, dx);
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::network::layout::Layout;
    use flashmix_core::model::ModelConfig;

    /// A Mixer layer over tokens of 4 channels (token MLP 5 wide, channel MLP 3 wide).
    const SHAPE: ModelConfig = ModelConfig {
        points: 6,
        channels: 4,
        mixer_layers: 1,
        token_hidden: 5,
        channel_hidden: 3,
        descriptor: 8,
        predictor_depth: 1,
        predictor_width: 7,
        regions: 0,
    };

    /// The layer's output and input gradient for `x`, and its weights' gradients.
    fn run(mx: &MixerParams, p: &[f32], x: &[f32], dy: &[f32], shape: [usize; 3]) -> [Vec<f32>; 3] {
        let [batch, m, d] = shape;
        let mut y = x.to_vec();
        let cache = forward(mx, p, &mut y, batch, m, d);
        let mut dx = dy.to_vec();
        let mut grad = vec![0.0; p.len()];
        backward(mx, p, &cache, batch, m, d, &mut dx, &mut grad);
        [y, dx, grad]
    }

    #[test]
    fn a_batch_in_groups_and_blocks_gives_each_samples_own_values() {
        // 20 samples: chunks of whole groups (8, 8 and 4), the last group short. With 60
        // tokens, channel mixing's 1200 rows make chunks of 512, 512 and 176 rows, in
        // blocks of 256 and a short one.
        for points in [6, 60] {
            let shape = ModelConfig { points, ..SHAPE };
            let (batch, m, d) = (20, shape.m(), shape.d());
            let layout = Layout::new(&shape, None);
            let mx = &layout.mixers[0];
            let p: Vec<f32> = (0..layout.total)
                .map(|i| (i as f32 * 0.731).sin())
                .collect();
            let x: Vec<f32> = (0..batch * m * d)
                .map(|i| (i as f32 * 0.177).cos())
                .collect();
            let dy: Vec<f32> = (0..batch * m * d)
                .map(|i| (i as f32 * 0.53).sin())
                .collect();
            let [y, dx, grad] = run(mx, &p, &x, &dy, [batch, m, d]);
            let mut summed = vec![0.0f32; p.len()];
            let per = m * d;
            let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            for b in 0..batch {
                let one = b * per..(b + 1) * per;
                let [yb, dxb, gb] = run(mx, &p, &x[one.clone()], &dy[one.clone()], [1, m, d]);
                // Outputs and input gradients are each sample's own sums: the same bits.
                assert_eq!(bits(&y[one.clone()]), bits(&yb), "output of sample {b}");
                assert_eq!(bits(&dx[one]), bits(&dxb), "input gradient of sample {b}");
                summed.iter_mut().zip(&gb).for_each(|(s, g)| *s += g);
            }
            // The weights' gradients are the samples' sums in another order.
            for (i, (g, s)) in grad.iter().zip(&summed).enumerate() {
                let close = (g - s).abs() <= 1e-4 * (1.0 + s.abs());
                assert!(close, "{points} points, gradient {i}: {g} vs {s}");
            }
            let layers = [mx.token_in, mx.token_out, mx.channel_in, mx.channel_out];
            for range in layers.iter().flat_map(|l| l.ranges()) {
                assert!(grad[range].iter().all(|&g| g != 0.0));
            }
        }
    }
}
