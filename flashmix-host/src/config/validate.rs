//! The range check of every key: one [`Check`] per key, so a bad value is reported
//! under its own name.

use super::Config;
use crate::stages::preprocess::GroundCut;
use std::ops::RangeInclusive;

/// One range check of [`Config::validate`].
pub(super) struct Check {
    pub key: &'static str,
    pub value: String,
    pub ok: bool,
    pub why: String,
}

impl Check {
    fn new(key: &'static str, value: impl ToString, ok: bool, why: &str) -> Check {
        Check {
            key,
            value: value.to_string(),
            ok,
            why: why.to_string(),
        }
    }

    /// A whole number in `range`, the message written from the same bounds the check
    /// uses (`must be 1..=8192`).
    fn within<T>(key: &'static str, value: T, range: RangeInclusive<T>) -> Check
    where
        T: PartialOrd + std::fmt::Display,
    {
        Check {
            key,
            ok: range.contains(&value),
            why: format!("must be {}..={}", range.start(), range.end()),
            value: value.to_string(),
        }
    }
}

impl Config {
    /// Every range check, one per key.
    pub(super) fn checks(&self) -> Vec<Check> {
        use flashmix_core::model::{MAX_DIM, MAX_MIXER_LAYERS, MAX_PREDICTOR_DEPTH, MAX_REGIONS};
        let (p, m, t, e) = (&self.preprocess, &self.model, &self.train, &self.eval);
        let r = &self.refine;
        let pos = |v: f32| v.is_finite() && v > 0.0;
        let nonneg = |v: f32| v.is_finite() && v >= 0.0;
        let unit = |v: f32| (0.0..1.0).contains(&v);
        let ground_ok = match p.ground {
            GroundCut::None => true,
            GroundCut::Height(z) => z.is_finite(),
            GroundCut::Ransac {
                threshold,
                iterations,
            } => pos(threshold) && iterations > 0,
        };
        let sim = &self.simulate;
        vec![
            Check::new(
                "preprocess.min_range",
                p.min_range,
                nonneg(p.min_range),
                "must be a finite number >= 0",
            ),
            Check::new(
                "preprocess.max_range",
                p.max_range,
                p.max_range.is_finite() && p.max_range > p.min_range,
                "must be finite and exceed min_range",
            ),
            Check::new(
                "preprocess.voxel",
                p.voxel,
                pos(p.voxel),
                "must be a finite number > 0",
            ),
            Check::new(
                "preprocess.ground",
                p.ground,
                ground_ok,
                "a height must be finite; a RANSAC threshold > 0 with iterations > 0",
            ),
            Check::within("buffer.points", self.buffer.points, 1..=MAX_DIM as usize),
            Check::within("buffer.passes", self.buffer.passes, 1..=64),
            Check::new(
                "buffer.augment_yaw_deg",
                self.buffer.augment_yaw_deg,
                (0.0..=180.0).contains(&self.buffer.augment_yaw_deg),
                "must be in [0, 180]",
            ),
            Check::new(
                "buffer.augment_shift_m",
                self.buffer.augment_shift_m,
                nonneg(self.buffer.augment_shift_m) && self.buffer.augment_shift_m <= 10.0,
                "must be in [0, 10]",
            ),
            Check::new(
                "buffer.min_spacing_m",
                self.buffer.min_spacing_m,
                self.buffer.min_spacing_m.is_finite() && self.buffer.min_spacing_m >= 0.0,
                "must be a finite number of metres >= 0 (0: every scan)",
            ),
            Check::new(
                "simulate.spacing",
                sim.spacing.map_or("unset".to_string(), |v| v.to_string()),
                sim.spacing.is_none_or(pos),
                "must be a finite number > 0",
            ),
            Check::within("simulate.traversals", sim.traversals, 1..=1000),
            Check::within(
                "model.mixer_layers",
                m.mixer_layers as usize,
                0..=MAX_MIXER_LAYERS,
            ),
            Check::within(
                "model.descriptor",
                m.descriptor as usize,
                1..=MAX_DIM as usize,
            ),
            Check::within(
                "model.predictor_depth",
                m.predictor_depth as usize,
                1..=MAX_PREDICTOR_DEPTH,
            ),
            Check::within(
                "model.predictor_width",
                m.predictor_width as usize,
                1..=MAX_DIM as usize,
            ),
            Check::within("model.regions", m.regions, 0..=MAX_REGIONS),
            Check::within("train.epochs", t.epochs, 1..=100_000),
            Check::within("train.min_steps", t.min_steps, 0..=10_000_000),
            Check::within("train.batch", t.batch, 1..=65_536),
            Check::new(
                "train.max_lr",
                t.max_lr,
                pos(t.max_lr),
                "must be a finite number > 0",
            ),
            Check::new(
                "train.final_lr",
                t.final_lr,
                nonneg(t.final_lr),
                "must be a finite number >= 0",
            ),
            Check::new(
                "train.warmup",
                t.warmup,
                unit(t.warmup),
                "must be in [0, 1)",
            ),
            Check::new(
                "train.rot_weight",
                t.rot_weight,
                nonneg(t.rot_weight),
                "must be a finite number >= 0",
            ),
            Check::new(
                "train.translation_factor",
                t.translation_factor,
                t.translation_factor.is_finite() && t.translation_factor > 0.0,
                "must be a finite number > 0",
            ),
            Check::new(
                "train.clip",
                t.clip,
                nonneg(t.clip),
                "must be a finite number >= 0 (0: no clipping)",
            ),
            Check::new(
                "train.dropout",
                t.dropout,
                unit(t.dropout),
                "must be in [0, 1)",
            ),
            Check::new(
                "train.reg_weight",
                t.reg_weight,
                nonneg(t.reg_weight),
                "must be a finite number >= 0",
            ),
            Check::new(
                "train.margin",
                t.margin,
                nonneg(t.margin),
                "must be a finite number >= 0",
            ),
            Check::new(
                "train.off_diagonal",
                t.off_diagonal,
                nonneg(t.off_diagonal),
                "must be a finite number >= 0",
            ),
            Check::new(
                "train.temperature",
                t.temperature,
                pos(t.temperature),
                "must be a finite number > 0",
            ),
            Check::new(
                "train.region_weight",
                t.region_weight,
                nonneg(t.region_weight),
                "must be a finite number >= 0",
            ),
            Check::new(
                "train.region_smoothing",
                t.region_smoothing,
                nonneg(t.region_smoothing),
                "must be a finite number >= 0",
            ),
            Check::within("train.clusters", t.clusters, 1..=100_000),
            Check::within(
                "train.projector_hidden",
                t.projector_hidden,
                1..=MAX_DIM as usize,
            ),
            Check::within("train.projector_out", t.projector_out, 1..=MAX_DIM as usize),
            Check::within("train.passes", t.passes, 1..=64),
            Check::new(
                "train.augment_scale",
                t.augment_scale,
                nonneg(t.augment_scale),
                "must be a finite number >= 0",
            ),
            Check::new(
                "train.augment_shift",
                t.augment_shift,
                nonneg(t.augment_shift),
                "must be a finite number >= 0",
            ),
            Check::new(
                "train.augment_jitter",
                t.augment_jitter,
                nonneg(t.augment_jitter),
                "must be a finite number >= 0",
            ),
            Check::new(
                "train.checkpoint_secs",
                t.checkpoint_secs,
                t.checkpoint_secs.is_finite() && (0.0..=86_400.0).contains(&t.checkpoint_secs),
                "must be 0..=86400 (seconds)",
            ),
            Check::new(
                "eval.reloc_m",
                e.reloc_m,
                e.reloc_m.is_finite() && e.reloc_m > 0.0,
                "must be a finite number > 0",
            ),
            Check::new(
                "eval.reloc_deg",
                e.reloc_deg,
                e.reloc_deg.is_finite() && e.reloc_deg > 0.0,
                "must be a finite number > 0",
            ),
            Check::new(
                "refine.voxel",
                r.voxel,
                r.voxel.is_finite() && (0.01..=10.0).contains(&r.voxel),
                "must be 0.01..=10 (metres)",
            ),
            Check::within("refine.max_points", r.max_points, 1_000..=100_000_000),
        ]
    }
}
