//! Aggregation: `g = mean over points of ReLU(Linear(d -> l)(LN(x)))`, the global
//! descriptor. The `M x l` pre-activations of a sample are recomputed in the backward
//! pass rather than stored (they would be `B * M * l` floats).

use super::dense::{Acc, Dense};
use super::layout::AggregateParams;
use super::{NormCache, chunked_grad};
use rayon::prelude::*;

/// What the aggregation keeps for its backward pass.
#[derive(Debug, Default)]
pub(crate) struct AggregateCache {
    norm: NormCache,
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
    let mut pooled = vec![0.0; batch * l];
    pooled.par_chunks_mut(l).enumerate().for_each_init(
        || vec![0.0; m * l],
        |z, (b, pb)| {
            agg.linear
                .forward_into(p, &a[b * m * d..(b + 1) * m * d], m, z);
            for zr in z.chunks_exact(l) {
                for (p, &v) in pb.iter_mut().zip(zr) {
                    *p += v.max(0.0);
                }
            }
            pb.iter_mut().for_each(|v| *v /= m as f32);
        },
    );
    (pooled, AggregateCache { norm })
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
                lin.forward_into(p, ab, m, &mut z);
                // d(mean of ReLU) / dz: the pooled gradient over M where z > 0. Scaled once
                // per sample so that the loop is a branch-free select the compiler
                // vectorises.
                let dp: Vec<f32> = dg[b * l..(b + 1) * l]
                    .iter()
                    .map(|g| g / m as f32)
                    .collect();
                for zr in z.chunks_exact_mut(l) {
                    for (zv, &g) in zr.iter_mut().zip(&dp) {
                        *zv = if *zv > 0.0 { g } else { 0.0 };
                    }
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
