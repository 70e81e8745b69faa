//! The trained network in the core's inference layout: the core's tensor walk, each
//! tensor taken from the trained parameters, BatchNorm folded into the predictor linears
//! with the running statistics, and the data statistics (standardisation, translation)
//! filled in.

use super::Network;
use crate::layers::BN_EPS;
use flashmix_core::model::TensorId;

/// The statistics of the training data that the exported model carries.
#[derive(Clone, Copy, Debug)]
pub struct DataStats<'a> {
    /// Per-channel descriptor mean.
    pub input_mean: &'a [f32],
    /// Per-channel descriptor standard deviation.
    pub input_std: &'a [f32],
    /// Mean training translation.
    pub translation_mean: [f32; 3],
    /// Translation scale.
    pub translation_scale: f32,
    /// Region anchor poses: centre relative to the translation mean (x, y, z), then
    /// orientation (w, x, y, z); one per region of the config.
    pub region_poses: &'a [[f64; 7]],
}

impl Network {
    /// The flat parameter vector of the core's inference layout
    /// ([`flashmix_core::model::ModelConfig::for_each_tensor`]).
    pub fn export_params(&self, stats: &DataStats<'_>) -> Vec<f32> {
        let mut out = Vec::with_capacity(self.config.param_count());
        let _ = self.config.for_each_tensor::<()>(|id, _| {
            match id {
                TensorId::InputMean => out.extend_from_slice(stats.input_mean),
                TensorId::InputStd => out.extend_from_slice(stats.input_std),
                TensorId::TranslationMean => out.extend_from_slice(&stats.translation_mean),
                TensorId::TranslationScale => out.push(stats.translation_scale),
                TensorId::RegionPoses => {
                    let s = stats.translation_scale;
                    for a in stats.region_poses {
                        out.extend(a[..3].iter().map(|&v| v as f32 / s));
                        out.extend(a[3..].iter().map(|&v| v as f32));
                    }
                }
                TensorId::Predictor(k) => self.fold_batch_norm(k as usize, &mut out),
                _ => {
                    let r = self
                        .layout
                        .range(id)
                        .expect("every trained tensor was laid out");
                    out.extend_from_slice(&self.params[r]);
                }
            }
            Ok(())
        });
        out
    }

    /// Predictor layer `k` with its BatchNorm folded in: `W' = s W`, `b' = (b - mean) s +
    /// beta`, `s = gain / sqrt(var + eps)` per row.
    fn fold_batch_norm(&self, k: usize, out: &mut Vec<f32>) {
        let (lin, bn) = self.layout.head.predictor[k];
        let (w, cols) = (lin.rows, lin.cols);
        let run = &self.running[k];
        let p = &self.params;
        let s: Vec<f32> = (0..w)
            .map(|r| p[bn.g + r] / (run[w + r] + BN_EPS).sqrt())
            .collect();
        for r in 0..w {
            let row = &p[lin.w + r * cols..lin.w + (r + 1) * cols];
            out.extend(row.iter().map(|v| v * s[r]));
        }
        for r in 0..w {
            out.push((p[lin.b + r] - run[r]) * s[r] + p[bn.b + r]);
        }
    }
}
