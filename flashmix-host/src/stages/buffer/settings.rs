//! The `[buffer]` section: how many points a record keeps and how a training buffer's
//! extra passes change the scan.

use super::BuildConfig;
use crate::stages::frontend::PointAugment;
use crate::stages::preprocess::PreprocessConfig;
use flashmix_core::model::MAX_DIM;
use flashmix_train::settings::Check;
use serde::{Deserialize, Serialize};

/// `[buffer]`: sampling.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct BufferSettings {
    /// M, points kept per scan.
    pub points: usize,
    /// Seed of the sampling start points.
    pub seed: u64,
    /// Records per scan of a training buffer: the first as recorded, the others with
    /// their own sampling start and a pose-consistent turn and shift (a test buffer
    /// keeps one a start: [`BufferSettings::starts`]).
    pub passes: usize,
    /// Sampling starts of each scan at test time: a test buffer keeps this many records
    /// of each scan (the first as a one-start build samples it, the others each from its
    /// own start, unchanged), `localize` samples each scan this many times, and the pose
    /// is the medoid of their answers, their scatter part of its confidence
    /// ([`flashmix_core::starts`]). 1: one start, as before.
    pub starts: usize,
    /// Largest yaw turn of an extra pass (degrees).
    pub augment_yaw_deg: f32,
    /// Largest horizontal shift of an extra pass (metres).
    pub augment_shift_m: f32,
    /// Training buffers skip scans closer than this (metres) to the previous kept one
    /// of their sequence (Oxford: 1, as the reference; 0: every scan).
    pub min_spacing_m: f64,
}

impl Default for BufferSettings {
    fn default() -> Self {
        BufferSettings {
            points: 128,
            seed: 0,
            passes: 4,
            starts: 8,
            augment_yaw_deg: 0.0,
            augment_shift_m: 0.0,
            min_spacing_m: 0.0,
        }
    }
}

impl BufferSettings {
    /// Every key's range check.
    pub fn checks(&self) -> Vec<Check> {
        vec![
            Check::within("points", self.points, 1..=MAX_DIM as usize),
            Check::within("passes", self.passes, 1..=64),
            Check::within("starts", self.starts, 1..=64),
            Check::new(
                "augment_yaw_deg",
                self.augment_yaw_deg,
                (0.0..=180.0).contains(&self.augment_yaw_deg),
                "must be in [0, 180]",
            ),
            Check::new(
                "augment_shift_m",
                self.augment_shift_m,
                self.augment_shift_m.is_finite() && (0.0..=10.0).contains(&self.augment_shift_m),
                "must be in [0, 10]",
            ),
            Check::new(
                "min_spacing_m",
                self.min_spacing_m,
                self.min_spacing_m.is_finite() && self.min_spacing_m >= 0.0,
                "must be a finite number of metres >= 0 (0: every scan)",
            ),
        ]
    }

    /// The build's settings over scans cleaned by `preprocess`: a training buffer's with
    /// the extra passes, a test buffer's with a record per start, none of them changed.
    pub fn build_config(&self, preprocess: PreprocessConfig, training: bool) -> BuildConfig {
        let augment = PointAugment {
            yaw_deg: self.augment_yaw_deg,
            shift_m: self.augment_shift_m,
        };
        BuildConfig {
            preprocess,
            points: self.points,
            seed: self.seed,
            passes: if training { self.passes } else { self.starts },
            min_spacing_m: if training { self.min_spacing_m } else { 0.0 },
            augment: if training {
                augment
            } else {
                PointAugment::default()
            },
            ..BuildConfig::default()
        }
    }
}
