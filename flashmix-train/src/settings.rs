//! The training run's settings, in the shape of a configuration file's `[train]` section,
//! and the range check of every key ([`Check`], which the host's other sections use too).
//!
//! A key is written once: the field below, with its doc comment. The host's `[train]`
//! section is this struct; its command-line flags override its fields; the trainer reads
//! the derived views ([`TrainConfig::regulariser`], [`TrainConfig::clip`], ...).

use crate::augment::Augment;
use crate::regularise::Regulariser;
use flashmix_core::model::MAX_DIM;
use serde::{Deserialize, Serialize};
use std::ops::RangeInclusive;

/// One range check of a settings key: the key (within its section), the value found,
/// whether it is acceptable and, if not, what it must be.
#[derive(Clone, Debug, PartialEq)]
pub struct Check {
    /// The key, without its section.
    pub key: &'static str,
    /// The value, as written.
    pub value: String,
    /// Whether the value is acceptable.
    pub ok: bool,
    /// What the value must be.
    pub why: String,
}

impl Check {
    /// A check with its own test and message.
    pub fn new(key: &'static str, value: impl ToString, ok: bool, why: &str) -> Check {
        Check {
            key,
            value: value.to_string(),
            ok,
            why: why.to_string(),
        }
    }

    /// A whole number in `range`, the message written from the same bounds the check
    /// uses (`must be 1..=8192`).
    pub fn within<T>(key: &'static str, value: T, range: RangeInclusive<T>) -> Check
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

    /// A finite number > 0.
    pub fn positive(key: &'static str, value: f32) -> Check {
        Check::new(
            key,
            value,
            value.is_finite() && value > 0.0,
            "must be a finite number > 0",
        )
    }

    /// A finite number >= 0.
    pub fn non_negative(key: &'static str, value: f32) -> Check {
        Check::new(
            key,
            value,
            value.is_finite() && value >= 0.0,
            "must be a finite number >= 0",
        )
    }

    /// A fraction in [0, 1).
    pub fn fraction(key: &'static str, value: f32) -> Check {
        Check::new(key, value, (0.0..1.0).contains(&value), "must be in [0, 1)")
    }
}

/// Which regulariser trains the projector's output (its parameters are keys of their own).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RegulariserKind {
    /// Pose loss only.
    None,
    /// Batch-all triplet on normalised embeddings (the reference on Oxford and DCC).
    Triplet,
    /// Barlow Twins on the first pair of each cluster (the reference on vReLoc).
    BarlowTwins,
    /// NT-Xent (SimCLR) on the same pairs.
    NtXent,
    /// SigLIP with learnable temperature and bias on the same pairs.
    Siglip,
}

/// Fewest scans in a batch. The predictor's BatchNorm normalises by the batch's own
/// statistics in training: with one scan every normalised value is 0, the predictor's
/// output is its biases whatever the scan, and the running variance, which the exported
/// model divides by, decays towards 0 with every step (0.9 a step), so that the exported
/// model amplifies the smallest difference from the running mean (a model trained on five
/// frames for 20 epochs, one scan a batch, put its poses 323 km off).
pub const MIN_BATCH: usize = 2;

/// Settings of a training run. [`Default`] holds the values of missing keys (the demo's);
/// [`TrainConfig::reference`] the paper's shape of run (its values in brackets).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrainConfig {
    /// Passes over the buffer [300-400 outdoor].
    pub epochs: usize,
    /// At least this many optimiser steps, however few the scans: a short recording runs
    /// more epochs (0: `epochs` alone decides). See [`TrainConfig::schedule`].
    pub min_steps: usize,
    /// Scans per batch \[1024\]; at most a quarter of the scans and at least
    /// [`MIN_BATCH`] (see [`TrainConfig::schedule`]).
    pub batch: usize,
    /// Peak learning rate of the one-cycle schedule [0.01].
    pub max_lr: f32,
    /// Warm-up fraction of the one-cycle schedule [0.1].
    pub warmup: f32,
    /// Final learning rate [the reference code: max_lr / 25 / final_div_factor, 4e-9
    /// Oxford, 4e-6 DCC, 4e-7 vReLoc; its paper rounds them to 1e-6 and 1e-5].
    pub final_lr: f32,
    /// Weight of the rotation term [100 Oxford, 50 DCC, 20 vReLoc].
    pub rot_weight: f32,
    /// Factor of the translation targets: the network regresses `(t - mean) * factor`
    /// and the exported model divides by it [5 vReLoc, whose rooms are a few metres
    /// across; 1 outdoors].
    pub translation_factor: f32,
    /// Gradient-norm clip; 0 turns clipping off [1.0 DCC, vReLoc; none Oxford].
    pub clip: f32,
    /// Predictor dropout [0.08].
    pub dropout: f32,
    /// Seed of initialisation, batching and dropout.
    pub seed: u64,
    /// The regulariser on the projector's output [triplet Oxford and DCC, Barlow Twins
    /// vReLoc].
    pub regulariser: RegulariserKind,
    /// Its weight `s` in `pose + s * reg` [100 Oxford, 1 DCC, 1e-4 vReLoc].
    pub reg_weight: f32,
    /// Triplet margin [0.05].
    pub margin: f32,
    /// Barlow Twins off-diagonal weight [0.005].
    pub off_diagonal: f32,
    /// NT-Xent temperature.
    pub temperature: f32,
    /// KMeans clusters of the training positions: same cluster = positive [1000 outdoor,
    /// 50 indoor].
    pub clusters: usize,
    /// Projector hidden width \[2048\].
    pub projector_hidden: usize,
    /// Projector output width \[2048\].
    pub projector_out: usize,
    /// Passes over the buffer per epoch: the first as stored, the others augmented
    /// (see [`Augment`]) [1; vReLoc 6].
    pub passes: usize,
    /// Augmentation: relative scale change per scan.
    pub augment_scale: f32,
    /// Augmentation: shift per scan and channel.
    pub augment_shift: f32,
    /// Augmentation: noise per value.
    pub augment_jitter: f32,
    /// Weight of the region cross-entropy, for a model with regions.
    pub region_weight: f32,
    /// Soft region labels: the target of a scan's region logits is a Gaussian of its
    /// distance (xy) to each region's centre, with this many times the typical spacing of
    /// neighbouring centres as its standard deviation; 0: one-hot on the scan's region.
    pub region_smoothing: f32,
    /// Least seconds between two checkpoints (the last epoch of a call always writes one;
    /// 0: after every epoch). Not part of the run: a resumed run may use another.
    pub checkpoint_secs: f64,
}

impl Default for TrainConfig {
    fn default() -> Self {
        TrainConfig {
            epochs: 15,
            min_steps: 2000,
            batch: 32,
            rot_weight: 20.0,
            region_smoothing: 4.0,
            ..TrainConfig::reference()
        }
    }
}

impl TrainConfig {
    /// The paper's shape of run: many epochs of large batches, no step floor, one-hot
    /// region labels.
    pub fn reference() -> TrainConfig {
        let augment = Augment::default();
        TrainConfig {
            epochs: 300,
            min_steps: 0,
            batch: 1024,
            max_lr: 0.01,
            warmup: 0.1,
            final_lr: 1e-5,
            rot_weight: 50.0,
            translation_factor: 1.0,
            clip: 1.0,
            dropout: 0.08,
            seed: 0,
            regulariser: RegulariserKind::None,
            reg_weight: 1.0,
            margin: 0.05,
            off_diagonal: 0.005,
            temperature: 0.1,
            clusters: 1000,
            projector_hidden: 2048,
            projector_out: 2048,
            passes: 1,
            augment_scale: augment.scale,
            augment_shift: augment.shift,
            augment_jitter: augment.jitter,
            region_weight: 1.0,
            region_smoothing: 0.0,
            checkpoint_secs: 30.0,
        }
    }

    /// The gradient-norm clip, if any.
    pub fn clip(&self) -> Option<f32> {
        (self.clip > 0.0).then_some(self.clip)
    }

    /// The regulariser with its parameter.
    pub fn regulariser(&self) -> Regulariser {
        match self.regulariser {
            RegulariserKind::None => Regulariser::None,
            RegulariserKind::Triplet => Regulariser::Triplet {
                margin: self.margin,
            },
            RegulariserKind::BarlowTwins => Regulariser::BarlowTwins {
                off_diagonal: self.off_diagonal,
            },
            RegulariserKind::NtXent => Regulariser::NtXent {
                temperature: self.temperature,
            },
            RegulariserKind::Siglip => Regulariser::SigLip,
        }
    }

    /// The projector's widths `(hidden, out)`.
    pub fn projector(&self) -> (usize, usize) {
        (self.projector_hidden, self.projector_out)
    }

    /// The augmentation of the extra passes.
    pub fn augment(&self) -> Augment {
        Augment {
            scale: self.augment_scale,
            shift: self.augment_shift,
            jitter: self.augment_jitter,
        }
    }

    /// Least time between two checkpoints.
    pub fn checkpoint_every(&self) -> std::time::Duration {
        std::time::Duration::try_from_secs_f64(self.checkpoint_secs).unwrap_or_default()
    }

    /// The schedule over `n` scans: the batch is at most a quarter of the scans (so an
    /// epoch is at least four steps of different samples) but never below [`MIN_BATCH`]
    /// (nor above `n`), and the epochs at least those that reach
    /// [`TrainConfig::min_steps`].
    pub fn schedule(&self, n: usize) -> Schedule {
        let batch = self
            .batch
            .min((n / 4).max(MIN_BATCH))
            .max(MIN_BATCH)
            .min(n.max(1));
        let steps_per_epoch = (n * self.passes.max(1) / batch).max(1);
        let epochs = self.epochs.max(self.min_steps.div_ceil(steps_per_epoch));
        Schedule {
            batch,
            steps_per_epoch,
            epochs,
        }
    }

    /// Every key's range check.
    pub fn checks(&self) -> Vec<Check> {
        let dim = 1..=MAX_DIM as usize;
        vec![
            Check::within("epochs", self.epochs, 1..=100_000),
            Check::within("min_steps", self.min_steps, 0..=10_000_000),
            Check::within("batch", self.batch, MIN_BATCH..=65_536),
            Check::positive("max_lr", self.max_lr),
            Check::non_negative("final_lr", self.final_lr),
            Check::fraction("warmup", self.warmup),
            Check::non_negative("rot_weight", self.rot_weight),
            Check::positive("translation_factor", self.translation_factor),
            Check::new(
                "clip",
                self.clip,
                self.clip.is_finite() && self.clip >= 0.0,
                "must be a finite number >= 0 (0: no clipping)",
            ),
            Check::fraction("dropout", self.dropout),
            Check::non_negative("reg_weight", self.reg_weight),
            Check::non_negative("margin", self.margin),
            Check::non_negative("off_diagonal", self.off_diagonal),
            Check::positive("temperature", self.temperature),
            Check::non_negative("region_weight", self.region_weight),
            Check::non_negative("region_smoothing", self.region_smoothing),
            Check::within("clusters", self.clusters, 1..=100_000),
            Check::within("projector_hidden", self.projector_hidden, dim.clone()),
            Check::within("projector_out", self.projector_out, dim),
            Check::within("passes", self.passes, 1..=64),
            Check::non_negative("augment_scale", self.augment_scale),
            Check::non_negative("augment_shift", self.augment_shift),
            Check::non_negative("augment_jitter", self.augment_jitter),
            Check::new(
                "checkpoint_secs",
                self.checkpoint_secs,
                self.checkpoint_secs.is_finite()
                    && (0.0..=86_400.0).contains(&self.checkpoint_secs),
                "must be 0..=86400 (seconds)",
            ),
        ]
    }
}

/// How a run of a config over `n` scans is counted: the batch, the steps per epoch and
/// the epochs.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Schedule {
    /// Scans per batch.
    pub batch: usize,
    /// Optimiser steps per epoch (the last partial batch is dropped).
    pub steps_per_epoch: usize,
    /// Epochs.
    pub epochs: usize,
}

impl Schedule {
    /// Optimiser steps in all.
    pub fn steps(&self) -> usize {
        self.steps_per_epoch * self.epochs
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_and_the_reference_pass_their_checks() {
        for c in [TrainConfig::default(), TrainConfig::reference()] {
            assert!(c.checks().iter().all(|k| k.ok), "{:?}", c.checks());
        }
    }

    #[test]
    fn a_bad_value_fails_its_own_key_with_the_bounds_in_its_message() {
        let c = TrainConfig {
            batch: 0,
            warmup: 1.0,
            ..TrainConfig::default()
        };
        let bad: Vec<_> = c.checks().into_iter().filter(|k| !k.ok).collect();
        assert_eq!(bad.len(), 2, "{bad:?}");
        assert_eq!(
            (bad[0].key, bad[0].why.as_str()),
            ("batch", "must be 2..=65536")
        );
        assert_eq!(bad[1].key, "warmup");
        let one = TrainConfig {
            batch: 1,
            ..TrainConfig::default()
        };
        assert!(one.checks().iter().any(|k| k.key == "batch" && !k.ok));
    }

    #[test]
    fn a_batch_is_a_quarter_of_the_scans_but_never_one_scan() {
        let c = TrainConfig {
            batch: 32,
            ..TrainConfig::default()
        };
        // Five frames once gave batches of one scan, which BatchNorm cannot learn from.
        assert_eq!(c.schedule(5).batch, MIN_BATCH);
        assert_eq!(c.schedule(7).batch, MIN_BATCH);
        assert_eq!(c.schedule(2).batch, 2);
        assert_eq!(c.schedule(1).batch, 1, "never more than the scans");
        assert_eq!(c.schedule(100).batch, 25);
        assert_eq!(c.schedule(10_000).batch, 32);
        let odd = TrainConfig {
            batch: 1,
            ..TrainConfig::default()
        };
        assert_eq!(odd.schedule(10_000).batch, MIN_BATCH);
    }

    #[test]
    fn the_derived_views_follow_the_keys() {
        let c = TrainConfig {
            clip: 0.0,
            regulariser: RegulariserKind::Triplet,
            margin: 0.2,
            checkpoint_secs: 1.5,
            ..TrainConfig::default()
        };
        assert_eq!(c.clip(), None);
        assert_eq!(c.regulariser(), Regulariser::Triplet { margin: 0.2 });
        assert_eq!(c.checkpoint_every(), std::time::Duration::from_millis(1500));
        assert_eq!(c.projector(), (2048, 2048));
        assert_eq!(c.augment(), Augment::default());
    }
}
