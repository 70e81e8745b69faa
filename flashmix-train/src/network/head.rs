//! The pose head: predictor layers `Linear -> BatchNorm -> ReLU -> Dropout` (BatchNorm
//! folded into the linear at export) and the fused head, 3 translation and 3
//! log-quaternion outputs.

use super::dense::Acc;
use super::layout::HeadParams;
use crate::layers::{batch_norm_backward, batch_norm_eval, batch_norm_train};
use flashmix_core::model::HEAD_OUT;
use rand::rngs::SmallRng;
use rand::{Rng, SeedableRng};
use rayon::prelude::*;

/// What one predictor layer keeps for its backward pass.
#[derive(Debug, Default)]
struct LayerCache {
    /// The layer's input, `B x cols`.
    input: Vec<f32>,
    /// BatchNorm's normalised values and `1 / std`.
    bn_hat: Vec<f32>,
    bn_rstd: Vec<f32>,
    /// ReLU mask times the dropout scale.
    keep: Vec<f32>,
}

/// What the pose head keeps for its backward pass.
#[derive(Debug, Default)]
pub(crate) struct HeadCache {
    layers: Vec<LayerCache>,
    head_in: Vec<f32>,
}

/// How the predictor runs: batch statistics and dropout (training, masks drawn from the
/// seed), or running statistics and no dropout.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Mode {
    pub train: bool,
    pub seed: u64,
    pub dropout: f32,
    pub bn_momentum: f32,
}

/// The head outputs (`B x (6 + K)`) of the global descriptors `g` (`B x l`); training mode
/// updates the BatchNorm running statistics in `running`.
pub(crate) fn forward(
    hp: &HeadParams,
    p: &[f32],
    running: &mut [Vec<f32>],
    g: Vec<f32>,
    batch: usize,
    mode: Mode,
) -> (Vec<f32>, HeadCache) {
    let mut rng = SmallRng::seed_from_u64(mode.seed);
    let mut v = g;
    let mut layers = Vec::new();
    for (k, (lin, bn)) in hp.predictor.iter().enumerate() {
        let w = lin.rows;
        let zp = lin.forward(p, &v, batch);
        let mut y = vec![0.0; batch * w];
        let (mut xh, mut rsd) = (vec![0.0; batch * w], vec![0.0; w]);
        let (gain, bias) = (bn.gain(p), bn.bias(p));
        if mode.train {
            batch_norm_train(
                &zp,
                batch,
                w,
                gain,
                bias,
                &mut xh,
                &mut y,
                &mut rsd,
                &mut running[k],
                mode.bn_momentum,
            );
        } else {
            batch_norm_eval(&zp, w, gain, bias, &running[k], &mut y);
        }
        let scale = 1.0 / (1.0 - mode.dropout);
        // One draw per value in order, from one stream; the masks from them in parallel.
        let dropping = mode.train && mode.dropout != 0.0;
        let draws: Vec<f32> = match dropping {
            true => (0..y.len()).map(|_| rng.random::<f32>()).collect(),
            false => Vec::new(),
        };
        let keep: Vec<f32> = y
            .par_iter()
            .enumerate()
            .map(|(i, &yv)| {
                let alive = !dropping || draws[i] >= mode.dropout;
                if yv > 0.0 && alive {
                    if mode.train { scale } else { 1.0 }
                } else {
                    0.0
                }
            })
            .collect();
        let next = y.par_iter().zip(&keep).map(|(a, k)| a * k).collect();
        layers.push(LayerCache {
            input: std::mem::replace(&mut v, next),
            bn_hat: xh,
            bn_rstd: rsd,
            keep,
        });
    }
    let out = hp.head.forward(p, &v, batch);
    (out, HeadCache { layers, head_in: v })
}

/// Backward from `d_out` (`B x (6 + K)`): weight gradients into `grad`; returns the global
/// descriptors' gradient (`B x l`).
pub(crate) fn backward(
    hp: &HeadParams,
    p: &[f32],
    cache: &HeadCache,
    d_out: &[f32],
    batch: usize,
    grad: &mut [f32],
) -> Vec<f32> {
    let h = &hp.head;
    let mut dv = vec![0.0; batch * h.cols];
    h.backward(
        p,
        &cache.head_in,
        d_out,
        batch,
        h.grads(grad),
        &mut dv,
        Acc::Overwrite,
    );
    debug_assert!(h.rows >= HEAD_OUT);
    for ((lin, bn), lc) in hp.predictor.iter().zip(&cache.layers).rev() {
        let w = lin.rows;
        let dy: Vec<f32> = dv.par_iter().zip(&lc.keep).map(|(a, b)| a * b).collect();
        let mut dz = vec![0.0; batch * w];
        let (dg, db) = bn.grads(grad);
        batch_norm_backward(
            &dy,
            &lc.bn_hat,
            &lc.bn_rstd,
            batch,
            w,
            bn.gain(p),
            dg,
            db,
            &mut dz,
        );
        let mut dp = vec![0.0; batch * lin.cols];
        lin.backward(
            p,
            &lc.input,
            &dz,
            batch,
            lin.grads(grad),
            &mut dp,
            Acc::Overwrite,
        );
        dv = dp;
    }
    dv
}
