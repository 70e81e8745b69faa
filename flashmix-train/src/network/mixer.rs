//! The MLP-Mixer layer: `x += TokenMLP(LN(x)^T)^T`, then `x += ChannelMLP(LN(x))`, each MLP
//! `Linear -> GELU -> Linear`. Token mixing multiplies each sample's tokens by its
//! weights (`W1 (th x M) * LN(X_b)`, the sample's d channels as columns), [`GROUP`]
//! samples to a product, their channels side by side, in parallel over the batch; channel
//! mixing ([`channel`]) runs on blocks of the batch's `B * M` rows.
//!
//! The token norm's gain and bias are per channel, so per column of token mixing's
//! first product, and they are applied after it: with `A = g x̂ + b` the normalised
//! tokens `x̂` of a channel scaled and shifted, `W1 A + b1 = g (W1 x̂) + (b W1 1 + b1)`.
//! The product `P = W1 x̂` is kept, and the norm's gradients are `dg = sum <P, dZ>` and
//! `db = sum <W1 1, dZ>` over the channel's columns, `dZ` the pre-activations' gradient.
//! So the first Mixer layer, whose input gradient nothing reads, makes no `W1^T dZ`
//! product: a sixth of token mixing's multiply-adds.

mod channel;

use super::layout::MixerParams;
use super::{NormCache, chunked_grad, zeros};
use crate::layers::{gelu_backward, gelu_cdfs, gelu_from_cdf};
use rayon::prelude::*;

/// What one Mixer layer keeps for its backward pass.
#[derive(Debug, Default)]
pub(crate) struct MixerCache {
    token_norm: NormCache,
    token_affine: Affine,
    /// Token-mixing activations, `B x th x d`, each [`GROUP`] of samples side by side
    /// (`th x (GROUP d)`) as its products make and use them.
    token_hidden: Hidden,
    channel: channel::ChannelCache,
}

/// Token mixing's first product `P = W1 x̂` and the `Phi` of the pre-activations
/// `Z = g P + shift` ([`Affine`]), from which the backward pass gets `Z`, the GELU
/// outputs and derivatives without another product or `erf`.
#[derive(Debug, Default)]
struct Hidden {
    product: Vec<f32>,
    cdf: Vec<f32>,
}

/// The token norm's gain and bias moved past token mixing's first product: a
/// pre-activation of hidden row `i` and channel `c` is `gain[c] P + shift[i d + c]`,
/// `shift = b_c (W1 1)_i + b1_i`.
#[derive(Debug, Default)]
struct Affine {
    gain: Vec<f32>,
    shift: Vec<f32>,
    /// `W1 1`, the sums of the first weight's rows.
    row_sums: Vec<f32>,
}

impl Affine {
    fn new(mx: &MixerParams, p: &[f32]) -> Affine {
        let row_sums = mx.token_in.row_sums(p);
        let (gain, bias) = (mx.token_norm.gain(p), mx.token_norm.bias(p));
        let rows = row_sums.iter().zip(mx.token_in.bias(p));
        let shift = rows
            .flat_map(|(&u, &b1)| bias.iter().map(move |&b| b * u + b1))
            .collect();
        Affine {
            gain: gain.to_vec(),
            shift,
            row_sums,
        }
    }

    /// A group's pre-activations `z` (`th x cols`, its samples' `d` channels side by
    /// side) from its product.
    fn pre_activations(&self, product: &[f32], cols: usize, z: &mut [f32]) {
        let d = self.gain.len();
        let rows = z.chunks_exact_mut(cols).zip(product.chunks_exact(cols));
        for ((zr, pr), shift) in rows.zip(self.shift.chunks_exact(d)) {
            for (zs, ps) in zr.chunks_exact_mut(d).zip(pr.chunks_exact(d)) {
                for c in 0..d {
                    zs[c] = self.gain[c] * ps[c] + shift[c];
                }
            }
        }
    }

    /// Adds a group's share of the norm's gain and bias gradients, from its product and
    /// its pre-activations' gradient `dz` (both `th x cols`).
    fn norm_grads(&self, product: &[f32], dz: &[f32], cols: usize, dg: &mut [f32], db: &mut [f32]) {
        let (mut by_p, mut by_u) = (vec![0.0f32; cols], vec![0.0f32; cols]);
        let rows = product.chunks_exact(cols).zip(dz.chunks_exact(cols));
        for ((pr, dr), &u) in rows.zip(&self.row_sums) {
            for j in 0..cols {
                by_p[j] += pr[j] * dr[j];
                by_u[j] += u * dr[j];
            }
        }
        let d = self.gain.len();
        for (sp, su) in by_p.chunks_exact(d).zip(by_u.chunks_exact(d)) {
            dg.iter_mut().zip(sp).for_each(|(g, v)| *g += v);
            db.iter_mut().zip(su).for_each(|(g, v)| *g += v);
        }
    }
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
    let token_affine = Affine::new(mx, p);
    let hat = &token_norm.hat;
    let th = mx.token_in.rows;
    let mut product = zeros(batch * th * d);
    let mut cdf = zeros(batch * th * d);
    let hidden = product.par_chunks_mut(GROUP * th * d);
    let hidden = hidden.zip(cdf.par_chunks_mut(GROUP * th * d));
    let groups = hidden.zip(x.par_chunks_mut(GROUP * m * d));
    groups.enumerate().for_each(|(i, ((pc, cc), yg))| {
        let cols = yg.len() / m;
        let first = i * GROUP * m * d;
        let xg = side_by_side(&hat[first..first + yg.len()], m, d);
        mx.token_in.product_columns(p, &xg, cols, pc);
        let mut zc = vec![0.0; th * cols];
        token_affine.pre_activations(pc, cols, &mut zc);
        gelu_cdfs(&zc, cc);
        let mut gc = vec![0.0; th * cols];
        gelu_from_cdf(&zc, cc, &mut gc);
        let mut yc = side_by_side(yg, m, d);
        mx.token_out.forward_columns(p, &gc, cols, &mut yc);
        one_by_one(&yc, m, d, yg);
    });
    let token_hidden = Hidden { product, cdf };
    let channel = channel::forward(mx, p, x, d);
    MixerCache {
        token_norm,
        token_affine,
        token_hidden,
        channel,
    }
}

/// Whether a backward pass makes its input's gradient, or only its weights' (the first
/// layer: nothing reads the network input's gradient).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum InputGrad {
    Wanted,
    Unread,
}

/// Backward through one Mixer layer: `dx` holds the gradient of its output and is
/// replaced by that of its input (with [`InputGrad::Unread`], by that of the token
/// mixing's output, which nothing reads); weight gradients accumulate into `grad`.
pub(crate) fn backward(
    mx: &MixerParams,
    p: &[f32],
    cache: &MixerCache,
    [batch, m, d]: [usize; 3],
    input: InputGrad,
    dx: &mut [f32],
    grad: &mut [f32],
) {
    channel::backward(mx, p, &cache.channel, d, dx, grad);
    // Token mixing, in the forward pass's groups of samples within fixed batch chunks
    // (each a whole number of groups); weight gradients summed group by group over each
    // chunk. Without the input's gradient, the norm's gradients come from the kept
    // product (module docs) and the chunks write no `da`.
    let th = mx.token_in.rows;
    let wanted = input == InputGrad::Wanted;
    let per = if wanted { m * d } else { 0 };
    let mut da = zeros(batch * per);
    let [w2, b2] = mx.token_out.ranges();
    let [w1, b1] = mx.token_in.ranges();
    let norm = mx.token_norm;
    let mut ranges = vec![w2, b2, w1, b1];
    if !wanted {
        ranges.extend([norm.g..norm.g + norm.n, norm.b..norm.b + norm.n]);
    }
    let dx_in = &*dx;
    let (hidden, affine) = (&cache.token_hidden, &cache.token_affine);
    chunked_grad(
        batch,
        GROUP,
        &mut da,
        per,
        grad,
        &ranges,
        |samples, da_c, parts| {
            let (weights, norm_parts) = parts.split_at_mut(4);
            let [g2w, g2b, g1w, g1b] = weights else {
                return;
            };
            for first in (samples.start..samples.end).step_by(GROUP) {
                let n = GROUP.min(samples.end - first);
                let cols = n * d;
                let dyc = side_by_side(&dx_in[first * m * d..(first + n) * m * d], m, d);
                let group = first * th * d..(first + n) * th * d;
                let (pc, cc) = (&hidden.product[group.clone()], &hidden.cdf[group]);
                let mut zc = vec![0.0; th * cols];
                affine.pre_activations(pc, cols, &mut zc);
                let mut gc = vec![0.0; th * cols];
                gelu_from_cdf(&zc, cc, &mut gc);
                mx.token_out
                    .weight_grads_columns(&gc, &dyc, cols, (&mut *g2w, &mut *g2b));
                let mut dhc = vec![0.0; th * cols];
                mx.token_out.input_grad_columns(p, &dyc, cols, &mut dhc);
                gelu_backward(&zc, cc, &mut dhc);
                let a = &cache.token_norm.out[first * m * d..(first + n) * m * d];
                let ac = side_by_side(a, m, d);
                mx.token_in
                    .weight_grads_columns(&ac, &dhc, cols, (&mut *g1w, &mut *g1b));
                if wanted {
                    let mut dac = vec![0.0; m * cols];
                    mx.token_in.input_grad_columns(p, &dhc, cols, &mut dac);
                    let at = (first - samples.start) * m * d;
                    one_by_one(&dac, m, d, &mut da_c[at..at + n * m * d]);
                } else if let [dg, db] = norm_parts {
                    affine.norm_grads(pc, &dhc, cols, dg, db);
                }
            }
        },
    );
    if wanted {
        cache.token_norm.backward(&da, norm, p, grad, dx);
    }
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

    /// Parameters, inputs and output gradients for `batch` samples of `shape`'s layer.
    fn inputs(layout: &Layout, batch: usize, shape: &ModelConfig) -> [Vec<f32>; 3] {
        let len = batch * shape.m() * shape.d();
        let p = (0..layout.total)
            .map(|i| (i as f32 * 0.731).sin())
            .collect();
        let x = (0..len).map(|i| (i as f32 * 0.177).cos()).collect();
        let dy = (0..len).map(|i| (i as f32 * 0.53).sin()).collect();
        [p, x, dy]
    }

    /// The layer's output and input gradient for `x`, and its weights' gradients.
    fn run(
        mx: &MixerParams,
        p: &[f32],
        x: &[f32],
        dy: &[f32],
        shape: [usize; 3],
        input: InputGrad,
    ) -> [Vec<f32>; 3] {
        let [batch, m, d] = shape;
        let mut y = x.to_vec();
        let cache = forward(mx, p, &mut y, batch, m, d);
        let mut dx = dy.to_vec();
        let mut grad = vec![0.0; p.len()];
        backward(mx, p, &cache, shape, input, &mut dx, &mut grad);
        [y, dx, grad]
    }

    #[test]
    fn the_norms_gradients_from_the_kept_product_equal_those_through_its_input() {
        // With the input's gradient, the token norm's gain and bias gradients come from
        // W1^T dZ through the norm's backward pass; without it, from the kept product
        // and W1's row sums. A norm gain and bias away from 1 and 0, so that both enter.
        let shape = ModelConfig {
            points: 60,
            ..SHAPE
        };
        let (batch, m, d) = (20, shape.m(), shape.d());
        let layout = Layout::new(&shape, None);
        let mx = &layout.mixers[0];
        let [mut p, x, dy] = inputs(&layout, batch, &shape);
        let norm = mx.token_norm;
        for c in 0..norm.n {
            p[norm.g + c] = 1.0 + 0.3 * c as f32;
            p[norm.b + c] = 0.5 - 0.2 * c as f32;
        }
        let shape = [batch, m, d];
        let [y, _, wanted] = run(mx, &p, &x, &dy, shape, InputGrad::Wanted);
        let [y2, _, unread] = run(mx, &p, &x, &dy, shape, InputGrad::Unread);
        assert_eq!(y, y2);
        let ranges = [norm.g..norm.g + norm.n, norm.b..norm.b + norm.n];
        for i in ranges.clone().into_iter().flatten() {
            let (a, b) = (wanted[i], unread[i]);
            assert!(a.abs() > 1e-2, "norm gradient {i} is {a}");
            assert!(
                (a - b).abs() <= 1e-4 * (1.0 + a.abs()),
                "gradient {i}: {a} vs {b}"
            );
        }
        // Every other gradient is the same computation.
        for (i, (a, b)) in wanted.iter().zip(&unread).enumerate() {
            if !ranges.iter().any(|r| r.contains(&i)) {
                assert_eq!(a.to_bits(), b.to_bits(), "gradient {i}");
            }
        }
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
            let [p, x, dy] = inputs(&layout, batch, &shape);
            let wanted = InputGrad::Wanted;
            let [y, dx, grad] = run(mx, &p, &x, &dy, [batch, m, d], wanted);
            let mut summed = vec![0.0f32; p.len()];
            let per = m * d;
            let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            for b in 0..batch {
                let one = b * per..(b + 1) * per;
                let (xb, dyb) = (&x[one.clone()], &dy[one.clone()]);
                let [yb, dxb, gb] = run(mx, &p, xb, dyb, [1, m, d], wanted);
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
