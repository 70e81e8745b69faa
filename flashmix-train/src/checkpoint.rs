//! Training checkpoints: everything needed to continue a run to the same result as an
//! uninterrupted one (weights, BatchNorm statistics, Adam's moments, epochs done),
//! written atomically after every epoch.
//!
//! File: `frame "FMXC" v6 ( postcard(Checkpoint) )` in the project's one framing
//! ([`flashmix_core::frame`]: magic, version, length, CRC-32). [`Checkpoint::load`] checks
//! the size before reading, the frame, that nothing trails the record, and then its
//! values: a valid model shape, tensor sizes that fit it, finite numbers, and counts
//! that agree (epochs done and their losses, Adam's moments and the parameters).

use flashmix_core::frame::{Fault, Format, FrameError};
use flashmix_core::model::{MAX_DIM, ModelConfig};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// The checkpoint's format: its magic and the version this build reads and writes.
pub const FORMAT: Format = Format {
    name: "checkpoint",
    magic: *b"FMXC",
    version: 6,
    remake: "train again: remove it to start over",
};
/// Largest checkpoint read (the paper's model with its projector and Adam's moments is
/// about 150 MB).
pub const MAX_BYTES: u64 = 1 << 30;

/// A training run's state after some epochs.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Checkpoint {
    /// The network's shape.
    pub config: ModelConfig,
    /// The training projector's `(hidden, out)` widths, if the run has one.
    pub projector: Option<(u32, u32)>,
    /// Hash of the training settings and the data size: resuming needs the same.
    pub run_hash: u64,
    /// Epochs completed.
    pub epochs_done: u32,
    /// Trainable parameters.
    pub params: Vec<f32>,
    /// BatchNorm running statistics.
    pub running: Vec<Vec<f32>>,
    /// Adam first moments.
    pub adam_m: Vec<f32>,
    /// Adam second moments.
    pub adam_v: Vec<f32>,
    /// Adam steps taken.
    pub adam_t: u64,
    /// Mean loss of each completed epoch.
    pub epoch_loss: Vec<f32>,
    /// Mean training translation.
    pub translation_mean: [f64; 3],
    /// Factor of the translation targets (the exported model divides by it).
    pub translation_factor: f32,
    /// Region anchor poses: centre relative to the translation mean, then orientation
    /// (w, x, y, z); empty without regions.
    pub region_poses: Vec<[f64; 7]>,
}

/// Why a checkpoint cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum CheckpointError {
    /// It could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The operating system's error.
        #[source]
        source: std::io::Error,
    },
    /// Its frame is damaged, or of another format or version.
    #[error("{path}: {error}")]
    Frame {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        error: FrameError,
    },
    /// It is damaged (structure or values).
    #[error("{path}: damaged checkpoint: {what}")]
    Damaged {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        what: String,
    },
    /// It belongs to another run (settings, data or model shape differ).
    #[error("{path}: checkpoint of another run ({what}); remove it to start over")]
    OtherRun {
        /// The file.
        path: PathBuf,
        /// What differs.
        what: String,
    },
}

impl Checkpoint {
    /// The network with these weights and BatchNorm statistics, or `None` when their
    /// sizes do not fit `config` (checked before the network is built).
    pub fn network(&self) -> Option<crate::network::Network> {
        let (params, running) = crate::network::Network::sizes_of(&self.config, self.proj());
        if self.params.len() != params || !self.running.iter().map(Vec::len).eq(running) {
            return None;
        }
        let mut net = crate::network::Network::with_projector(self.config, self.proj(), 0);
        net.params.clone_from(&self.params);
        net.running.clone_from(&self.running);
        Some(net)
    }

    /// The projector's widths as the network takes them.
    fn proj(&self) -> Option<(usize, usize)> {
        self.projector.map(|(h, o)| (h as usize, o as usize))
    }
}

/// Checkpoints from before the framing (versions 1 to 5) had no magic and led with their
/// version, one byte: such a file is named by that version, so that the message says to
/// train again rather than that it is no checkpoint.
fn legacy_version(mut e: FrameError, bytes: &[u8]) -> FrameError {
    if let (Fault::BadMagic, Some(&v)) = (e.fault, bytes.first()) {
        if (1..FORMAT.version).contains(&u16::from(v)) {
            e.fault = Fault::Version {
                found: u16::from(v),
            };
        }
    }
    e
}

impl Checkpoint {
    /// Saves atomically.
    pub fn save(&self, path: &Path) -> Result<(), CheckpointError> {
        let payload = postcard::to_stdvec(self).map_err(|e| CheckpointError::Damaged {
            path: path.into(),
            what: e.to_string(),
        })?;
        crate::frame::write(path, &FORMAT, &payload).map_err(|source| CheckpointError::Io {
            path: path.into(),
            source,
        })
    }

    /// Loads and checks a checkpoint (see the module docs).
    pub fn load(path: &Path) -> Result<Checkpoint, CheckpointError> {
        let io = |source| CheckpointError::Io {
            path: path.into(),
            source,
        };
        let damaged = |what: String| CheckpointError::Damaged {
            path: path.into(),
            what,
        };
        let len = std::fs::metadata(path).map_err(io)?.len();
        if len > MAX_BYTES {
            return Err(damaged(format!(
                "{len} bytes, larger than any checkpoint ({MAX_BYTES} bytes)"
            )));
        }
        let bytes = std::fs::read(path).map_err(io)?;
        let body = FORMAT
            .open(&bytes)
            .map_err(|error| CheckpointError::Frame {
                path: path.into(),
                error: legacy_version(error, &bytes),
            })?;
        let (ck, rest) =
            postcard::take_from_bytes::<Checkpoint>(body).map_err(|e| damaged(e.to_string()))?;
        if !rest.is_empty() {
            return Err(damaged(format!(
                "{} bytes trail the checkpoint record",
                rest.len()
            )));
        }
        ck.check_values().map_err(damaged)?;
        Ok(ck)
    }

    /// The values a valid CRC does not vouch for.
    fn check_values(&self) -> Result<(), String> {
        self.config
            .validate()
            .map_err(|e| format!("its model shape is invalid: {e}"))?;
        let dim = |v: u32| (1..=MAX_DIM as u32).contains(&v);
        match self.projector {
            Some((h, o)) if !(dim(h) && dim(o)) => {
                return Err(format!(
                    "its projector ({h} x {o}) is outside 1..={MAX_DIM}"
                ));
            }
            _ => {}
        }
        let (want, running) = crate::network::Network::sizes_of(&self.config, self.proj());
        if self.params.len() != want {
            return Err(format!(
                "{} parameters for a model shape of {want}",
                self.params.len()
            ));
        }
        if !self.running.iter().map(Vec::len).eq(running) {
            return Err("its BatchNorm sizes do not fit its model shape".into());
        }
        let n = self.params.len();
        if self.adam_m.len() != n || self.adam_v.len() != n {
            return Err(format!(
                "Adam's moments hold {} and {} values for {n} parameters",
                self.adam_m.len(),
                self.adam_v.len()
            ));
        }
        if self.epoch_loss.len() != self.epochs_done as usize {
            return Err(format!(
                "{} epochs done but {} epoch losses",
                self.epochs_done,
                self.epoch_loss.len()
            ));
        }
        if self.region_poses.len() != self.config.k() {
            return Err(format!(
                "{} region anchors for {} regions",
                self.region_poses.len(),
                self.config.k()
            ));
        }
        fn finite<T: Copy + Into<f64>>(name: &str, v: &[T]) -> Result<(), String> {
            match v.iter().position(|&x| !x.into().is_finite()) {
                Some(i) => Err(format!("{name} value {i} is not finite")),
                None => Ok(()),
            }
        }
        finite("parameter", &self.params)?;
        finite("BatchNorm statistic", &self.running.concat())?;
        finite("Adam first moment", &self.adam_m)?;
        finite("Adam second moment", &self.adam_v)?;
        finite("translation mean", &self.translation_mean)?;
        if !(self.translation_factor.is_finite() && self.translation_factor > 0.0) {
            return Err(format!(
                "its translation factor {} is not a positive number",
                self.translation_factor
            ));
        }
        finite("region anchor", &self.region_poses.concat())?;
        Ok(())
    }
}
