//! Aggregation: `g = mean over points of ReLU(Linear(d -> l)(LN(x)))`, the global
//! descriptor. The backward pass needs only where each of the `M x l` pre-activations of
//! a sample is positive, so that is what the forward pass keeps: one bit each, where the
//! pre-activations would be `B * M * l` floats. On x86-64 with AVX2 and FMA its products
//! run on kernels fused with the ReLU, the pooling and the mask ([`fused`]), with the
//! same bits as the unfused path that runs elsewhere.

mod fused;

use super::dense::{Acc, Dense};
use super::layout::AggregateParams;
use super::{NormCache, chunked_grad, mask, zeros};
use rayon::prelude::*;

/// Tokens per tile: a sample's `M x l` pre-activations (and their gradient) are made and
/// used a tile at a time, so that they stay in the cache between the product and its
/// use. 256 is matrixmultiply's f32 `kc`, the length of the pieces it splits a product's
/// inner dimension into; the weight gradient's inner dimension is the tokens, so tiles
/// of exactly that length add the same pieces in the same order, and every result is the
/// same bits as one product over all M (checked by `tiles_change_no_bit`).
const TILE: usize = crate::gemm::chain::KC;

/// What the aggregation keeps for its backward pass.
#[derive(Debug, Default)]
pub(crate) struct AggregateCache {
    norm: NormCache,
    /// Bit `j` of row `r` of sample `b`: pre-activation `(b, r, j)` is positive. Each
    /// row takes `l.div_ceil(64)` words.
    positive: Vec<u64>,
}

/// The global descriptors (`B x l`) of the residual stream `x` (`B x M x d`).
pub(crate) fn forward(
    agg: &AggregateParams,
    p: &[f32],
    x: &[f32],
    batch: usize,
    m: usize,
    d: usize,
) -> (Vec<f32>, AggregateCache) {
    forward_by(agg, p, x, (batch, m, d), true)
}

/// The panels of the fused kernel where `fuse` asks for it and the CPU has it.
fn panels(lin: &Dense, p: &[f32], fuse: bool) -> Option<fused::Panels> {
    fuse.then(|| fused::Panels::new(lin.weight(p), lin.bias(p), lin.rows, lin.cols))
        .flatten()
}

/// [`forward`], fused or not (the tests run both).
fn forward_by(
    agg: &AggregateParams,
    p: &[f32],
    x: &[f32],
    (batch, m, d): (usize, usize, usize),
    fuse: bool,
) -> (Vec<f32>, AggregateCache) {
    let l = agg.linear.rows;
    let norm = NormCache::new(x, d, agg.norm, p);
    let a = &norm.out;
    let words = l.div_ceil(64);
    let mut pooled = vec![0.0; batch * l];
    let mut positive = zeros(batch * m * words);
    let lin = &agg.linear;
    let panels = panels(lin, p, fuse);
    let samples = pooled
        .par_chunks_mut(l)
        .zip(positive.par_chunks_mut(m * words));
    samples
        .enumerate()
        .for_each_init(Vec::new, |z, (b, (pb, bits))| {
            let ab = &a[b * m * d..(b + 1) * m * d];
            match &panels {
                Some(k) => k.relu_pool(ab, pb, bits, words),
                None => relu_pool_tiles(lin, p, ab, z, pb, bits),
            }
            pb.iter_mut().for_each(|v| *v /= m as f32);
        });
    (pooled, AggregateCache { norm, positive })
}

/// The forward pass of one sample's tokens `a` without the fused kernel: the
/// pre-activations made a tile at a time into `z`, then rectified into the pooled sums
/// `pooled` and packed into the mask `bits`.
fn relu_pool_tiles(
    lin: &Dense,
    p: &[f32],
    a: &[f32],
    z: &mut Vec<f32>,
    pooled: &mut [f32],
    bits: &mut [u64],
) {
    let (l, d) = (lin.rows, lin.cols);
    let words = l.div_ceil(64);
    for (at, bt) in a.chunks(TILE * d).zip(bits.chunks_mut(TILE * words)) {
        let rows = at.len() / d;
        z.resize(rows * l, 0.0);
        lin.forward_into(p, at, rows, &mut z[..rows * l]);
        for (zr, br) in z.chunks_exact(l).zip(bt.chunks_exact_mut(words)) {
            for (p, &v) in pooled.iter_mut().zip(zr) {
                *p += v.max(0.0);
            }
            mask::pack_positive(zr, br);
        }
    }
}

/// Backward from `dg` (`B x l`, the global descriptors' gradient): weight gradients into
/// `grad`, and the gradient of the residual stream (`B x M x d`) returned.
#[allow(clippy::too_many_arguments)]
pub(crate) fn backward(
    agg: &AggregateParams,
    p: &[f32],
    cache: &AggregateCache,
    dg: &[f32],
    batch: usize,
    m: usize,
    d: usize,
    grad: &mut [f32],
) -> Vec<f32> {
    backward_by(agg, p, cache, dg, (batch, m, d), grad, true)
}

/// [`backward`], fused or not (the tests run both).
fn backward_by(
    agg: &AggregateParams,
    p: &[f32],
    cache: &AggregateCache,
    dg: &[f32],
    (batch, m, d): (usize, usize, usize),
    grad: &mut [f32],
    fuse: bool,
) -> Vec<f32> {
    let lin: &Dense = &agg.linear;
    let l = lin.rows;
    let a = &cache.norm.out;
    let words = l.div_ceil(64);
    let mut da = zeros(batch * m * d);
    let panels = panels(lin, p, fuse);
    chunked_grad(
        batch,
        1,
        &mut da,
        m * d,
        grad,
        &lin.ranges(),
        |samples, da_c, parts| {
            let mut z = Vec::new();
            let [gw, gb] = parts else { return };
            for (j, b) in samples.enumerate() {
                let ab = &a[b * m * d..(b + 1) * m * d];
                // d(mean of ReLU) / dz: the pooled gradient over M where z > 0. Scaled once
                // per sample so that the loop is a branch-free select.
                let dp: Vec<f32> = dg[b * l..(b + 1) * l]
                    .iter()
                    .map(|g| g / m as f32)
                    .collect();
                let bits = &cache.positive[b * m * words..(b + 1) * m * words];
                let dab = &mut da_c[j * m * d..(j + 1) * m * d];
                let tiles = ab.chunks(TILE * d).zip(dab.chunks_mut(TILE * d));
                for ((at, dat), bt) in tiles.zip(bits.chunks(TILE * words)) {
                    let (gw, gb) = (&mut *gw, &mut *gb);
                    if let Some(k) = &panels {
                        k.backward_tile(bt, words, &dp, at, (gw, gb), dat, &mut z);
                        continue;
                    }
                    let rows = at.len() / d;
                    z.resize(rows * l, 0.0);
                    for (zr, br) in z.chunks_exact_mut(l).zip(bt.chunks_exact(words)) {
                        mask::select(br, &dp, zr);
                    }
                    lin.backward(p, at, &z, rows, (gw, gb), dat, Acc::Overwrite);
                }
            }
        },
    );
    let mut dx = zeros(batch * m * d);
    cache.norm.backward(&da, agg.norm, p, grad, &mut dx);
    dx
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::network::layout::Norm;

    /// The forward and backward passes over one product per sample, as before tiling.
    fn untiled(
        agg: &AggregateParams,
        p: &[f32],
        x: &[f32],
        dg: &[f32],
        (batch, m, d): (usize, usize, usize),
        grad: &mut [f32],
    ) -> (Vec<f32>, Vec<u64>, Vec<f32>) {
        let l = agg.linear.rows;
        let words = l.div_ceil(64);
        let norm = NormCache::new(x, d, agg.norm, p);
        let (mut pooled, mut bits) = (vec![0.0; batch * l], vec![0u64; batch * m * words]);
        let mut da = vec![0.0; batch * m * d];
        for b in 0..batch {
            let ab = &norm.out[b * m * d..(b + 1) * m * d];
            let mut z = vec![0.0; m * l];
            agg.linear.forward_into(p, ab, m, &mut z);
            let pb = &mut pooled[b * l..(b + 1) * l];
            let bb = &mut bits[b * m * words..(b + 1) * m * words];
            for (zr, br) in z.chunks_exact(l).zip(bb.chunks_exact_mut(words)) {
                pb.iter_mut().zip(zr).for_each(|(p, &v)| *p += v.max(0.0));
                mask::pack_positive(zr, br);
            }
            pb.iter_mut().for_each(|v| *v /= m as f32);
            let dp: Vec<f32> = dg[b * l..(b + 1) * l]
                .iter()
                .map(|g| g / m as f32)
                .collect();
            for (zr, br) in z.chunks_exact_mut(l).zip(bb.chunks_exact(words)) {
                mask::select(br, &dp, zr);
            }
            let (gw, gb) = agg.linear.grads(grad);
            let dab = &mut da[b * m * d..(b + 1) * m * d];
            agg.linear
                .backward(p, ab, &z, m, (gw, gb), dab, Acc::Overwrite);
        }
        let mut dx = vec![0.0; batch * m * d];
        norm.backward(&da, agg.norm, p, grad, &mut dx);
        (pooled, bits, dx)
    }

    #[test]
    fn tiles_change_no_bit() {
        // Three tiles a sample (the last one short), l not a multiple of 64, and a batch
        // of one sample so that the per-chunk gradients add in the same order.
        let (batch, m, d, l) = (1, 2 * TILE + 88, 8, 70);
        let agg = AggregateParams {
            norm: Norm { g: 0, b: d, n: d },
            linear: Dense {
                w: 2 * d,
                b: 2 * d + l * d,
                rows: l,
                cols: d,
            },
        };
        let n = 2 * d + l * d + l;
        let p: Vec<f32> = (0..n).map(|i| (i as f32 * 0.731).sin()).collect();
        let x: Vec<f32> = (0..batch * m * d)
            .map(|i| (i as f32 * 0.177).cos() * 2.0)
            .collect();
        let dg: Vec<f32> = (0..batch * l).map(|i| (i as f32 * 0.53).sin()).collect();

        let mut want_grad = vec![0.0; n];
        let (want_pooled, want_bits, want_dx) =
            untiled(&agg, &p, &x, &dg, (batch, m, d), &mut want_grad);
        let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        // Without the fused kernel, and with it where the CPU has AVX2 and FMA.
        for fuse in [false, true] {
            let (pooled, cache) = forward_by(&agg, &p, &x, (batch, m, d), fuse);
            let mut grad = vec![0.0; n];
            let dx = backward_by(&agg, &p, &cache, &dg, (batch, m, d), &mut grad, fuse);
            assert_eq!(bits(&pooled), bits(&want_pooled), "fused {fuse}");
            assert_eq!(cache.positive, want_bits, "fused {fuse}");
            assert_eq!(bits(&grad), bits(&want_grad), "fused {fuse}");
            assert_eq!(bits(&dx), bits(&want_dx), "fused {fuse}");
        }
        assert!(want_grad.iter().any(|&g| g != 0.0) && want_dx.iter().any(|&v| v != 0.0));
    }
}
