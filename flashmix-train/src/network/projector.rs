//! The training-only projector on the global descriptor, `Linear(l -> hidden) -> ReLU ->
//! Linear(hidden -> out)`, whose output the regulariser reads. Export never sees it.

use super::dense::Acc;
use super::layout::ProjectorParams;

/// What the projector keeps for its backward pass.
#[derive(Debug, Default)]
pub(crate) struct ProjectorCache {
    /// Pre-ReLU hidden activations, `B x hidden`.
    hidden: Vec<f32>,
}

/// The projections (`B x out`) of the global descriptors `g` (`B x l`).
pub(crate) fn forward(
    pr: &ProjectorParams,
    p: &[f32],
    g: &[f32],
    batch: usize,
) -> (Vec<f32>, ProjectorCache) {
    let hidden = pr.hidden.forward(p, g, batch);
    let r: Vec<f32> = hidden.iter().map(|v| v.max(0.0)).collect();
    let z = pr.out.forward(p, &r, batch);
    (z, ProjectorCache { hidden })
}

/// Backward from `dz` (`B x out`): weight gradients into `grad`, the global descriptors'
/// gradient added to `dg`.
#[allow(clippy::too_many_arguments)]
pub(crate) fn backward(
    pr: &ProjectorParams,
    p: &[f32],
    cache: &ProjectorCache,
    g: &[f32],
    dz: &[f32],
    batch: usize,
    grad: &mut [f32],
    dg: &mut [f32],
) {
    let r: Vec<f32> = cache.hidden.iter().map(|v| v.max(0.0)).collect();
    let mut dh = vec![0.0; batch * pr.hidden.rows];
    let out = &pr.out;
    out.backward(p, &r, dz, batch, out.grads(grad), &mut dh, Acc::Overwrite);
    dh.iter_mut()
        .zip(&cache.hidden)
        .for_each(|(v, &h)| *v = if h > 0.0 { *v } else { 0.0 });
    let hid = &pr.hidden;
    hid.backward(p, g, &dh, batch, hid.grads(grad), dg, Acc::Add);
}
