//! Aggregation: `g = mean over points of ReLU(Linear(d -> l)(LN(x)))`, the global
//! descriptor. The backward pass needs only where each of the `M x l` pre-activations of
//! a sample is positive, so that is what the forward pass keeps: one bit each, where the
//! pre-activations would be `B * M * l` floats.

use super::dense::{Acc, Dense};
use super::layout::AggregateParams;
use super::{NormCache, chunked_grad, mask};
use rayon::prelude::*;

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
    let l = agg.linear.rows;
    let norm = NormCache::new(x, d, agg.norm, p);
    let a = &norm.out;
    let words = l.div_ceil(64);
    let mut pooled = vec![0.0; batch * l];
    let mut positive = vec![0u64; batch * m * words];
    let samples = pooled
        .par_chunks_mut(l)
        .zip(positive.par_chunks_mut(m * words));
    samples.enumerate().for_each_init(
        || vec![0.0; m * l],
        |z, (b, (pb, bits))| {
            agg.linear
                .forward_into(p, &a[b * m * d..(b + 1) * m * d], m, z);
            for (zr, br) in z.chunks_exact(l).zip(bits.chunks_exact_mut(words)) {
                for (p, &v) in pb.iter_mut().zip(zr) {
                    *p += v.max(0.0);
                }
                mask::pack_positive(zr, br);
            }
            pb.iter_mut().for_each(|v| *v /= m as f32);
        },
    );
    (pooled, AggregateCache { norm, positive })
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
    let lin: &Dense = &agg.linear;
    let l = lin.rows;
    let a = &cache.norm.out;
    let words = l.div_ceil(64);
    let mut da = vec![0.0; batch * m * d];
    chunked_grad(
        batch,
        &mut da,
        m * d,
        grad,
        &lin.ranges(),
        |samples, da_c, parts| {
            let mut z = vec![0.0; m * l];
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
                for (zr, br) in z.chunks_exact_mut(l).zip(bits.chunks_exact(words)) {
                    mask::select(br, &dp, zr);
                }
                let dab = &mut da_c[j * m * d..(j + 1) * m * d];
                lin.backward(p, ab, &z, m, (gw, gb), dab, Acc::Overwrite);
            }
        },
    );
    let mut dx = vec![0.0; batch * m * d];
    cache.norm.backward(&da, agg.norm, p, grad, &mut dx);
    dx
}
