//! Settings of every stage in one TOML file, with the reference's per-dataset settings
//! as named presets (`configs/*.toml`, compiled in).
//!
//! A file has the sections `[simulate]`, `[preprocess]`, `[buffer]`, `[model]`,
//! `[train]`, `[eval]` and `[refine]`; each stage reads its own. Without a file the `demo` preset
//! applies; in a file, a missing section or key keeps the demo's value (the
//! simulator's spacing and sensor: the world's own); an unknown key is an error, so a
//! typo never goes unnoticed. `flashmix config <preset>` prints a preset to start from.

use crate::io::sim::{SimConfig, lidar::LidarModel, world::WorldKind};
use crate::stages::backbone::Backbone;
use crate::stages::buffer::{Buffer, BuildConfig};
use crate::stages::frontend::{FrontEnd, PointAugment};
use crate::stages::preprocess::PreprocessConfig;
use crate::stages::refine::MapSettings;
use flashmix_core::model::ModelConfig;
use flashmix_train::regularise::Regulariser;
use flashmix_train::trainer::TrainConfig;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// The presets: name and TOML text.
pub const PRESETS: [(&str, &str); 6] = [
    ("demo", include_str!("../../configs/demo.toml")),
    ("demo-quick", include_str!("../../configs/demo-quick.toml")),
    ("oxford", include_str!("../../configs/oxford.toml")),
    ("dcc", include_str!("../../configs/dcc.toml")),
    ("vreloc", include_str!("../../configs/vreloc.toml")),
    ("compact", include_str!("../../configs/compact.toml")),
];

/// The preset names, comma-separated, for messages.
pub fn preset_names() -> String {
    PRESETS.map(|(n, _)| n).join(", ")
}

/// Why a configuration cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The file could not be read.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The operating system's error.
        #[source]
        source: std::io::Error,
    },
    /// The text is not valid TOML or has unknown keys or wrong types.
    #[error("{origin}: {message}")]
    Parse {
        /// The file, or `preset <name>`.
        origin: String,
        /// The parser's message (with line and column).
        message: String,
    },
    /// A value is out of range.
    #[error("{origin}: {key} = {value}: {why}")]
    Invalid {
        /// The file, or `preset <name>`.
        origin: String,
        /// The key, as `section.key`.
        key: &'static str,
        /// The value found.
        value: String,
        /// What it must be.
        why: String,
    },
    /// The name is neither a file nor a preset.
    #[error("'{0}' is neither a file nor a preset ({names})", names = preset_names())]
    Unknown(String),
}

/// The world to simulate.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum World {
    /// Streets between building blocks, a ~900 m loop.
    Outdoor,
    /// A 5 x 4 m room with obstacles.
    Indoor,
}

/// A simulated sensor.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum Lidar {
    /// 16 beams, +-15 degrees.
    Vlp16,
    /// 32 beams, -30.7 to +10.7 degrees.
    Hdl32,
    /// 64 beams, +-22.5 degrees.
    Os64,
}

/// `[simulate]`: the built-in world.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Simulate {
    /// Which world.
    pub world: World,
    /// World seed.
    pub seed: u64,
    /// Traversals of the route.
    pub traversals: usize,
    /// Sensor (default: hdl32 outdoors, vlp16 capped at 20 m indoors).
    pub lidar: Option<Lidar>,
    /// Metres between scans (default: 0.9 outdoors, 0.02 indoors).
    pub spacing: Option<f32>,
    /// At most this many scans per traversal.
    pub max_scans: Option<usize>,
}

impl Default for Simulate {
    fn default() -> Self {
        Simulate {
            world: World::Outdoor,
            seed: 1,
            traversals: 3,
            lidar: None,
            spacing: None,
            max_scans: None,
        }
    }
}

/// `[buffer]`: sampling.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct BufferSection {
    /// M, points kept per scan.
    pub points: usize,
    /// Seed of the sampling start points.
    pub seed: u64,
    /// Records per scan of a training buffer: the first as recorded, the others with
    /// their own sampling start and a pose-consistent turn and shift (test buffers: 1).
    pub passes: usize,
    /// Largest yaw turn of an extra pass (degrees).
    pub augment_yaw_deg: f32,
    /// Largest horizontal shift of an extra pass (metres).
    pub augment_shift_m: f32,
    /// Training buffers skip scans closer than this (metres) to the previous kept one
    /// of their sequence (Oxford: 1, as the reference; 0: every scan).
    pub min_spacing_m: f64,
}

impl Default for BufferSection {
    fn default() -> Self {
        BufferSection {
            points: 128,
            seed: 0,
            passes: 4,
            augment_yaw_deg: 0.0,
            augment_shift_m: 0.0,
            min_spacing_m: 0.0,
        }
    }
}

/// `[model]`: the regressor's shape; M and d come from the buffer it trains on, the
/// token and channel MLP widths equal M and d as in the reference.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ModelSection {
    /// Mixer layers (0: the MLP+GAP aggregator; the paper uses 1).
    pub mixer_layers: u8,
    /// l, the global descriptor's width.
    pub descriptor: u16,
    /// Predictor layers.
    pub predictor_depth: u8,
    /// Predictor width.
    pub predictor_width: u16,
    /// Regions of the training positions the head classifies into before regressing the
    /// offset from the region's anchor pose (0: the paper's direct regression). A short
    /// recording gets fewer: at most one per 6 training positions, and none under 100
    /// positions.
    pub regions: u16,
}

impl Default for ModelSection {
    fn default() -> Self {
        ModelSection {
            mixer_layers: 0,
            descriptor: 256,
            predictor_depth: 3,
            predictor_width: 256,
            regions: 512,
        }
    }
}

/// The regulariser on the projector's output.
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

/// `[train]`: the training run (see [`TrainConfig`]).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrainSection {
    /// Passes over the buffer.
    pub epochs: usize,
    /// At least this many optimiser steps: a short recording runs more epochs (0: none).
    pub min_steps: usize,
    /// Scans per batch.
    pub batch: usize,
    /// Peak learning rate.
    pub max_lr: f32,
    /// Warm-up fraction of the one-cycle schedule.
    pub warmup: f32,
    /// Final learning rate.
    pub final_lr: f32,
    /// Weight of the rotation loss.
    pub rot_weight: f32,
    /// Factor of the translation targets, divided out again by the model (vReLoc: 5).
    pub translation_factor: f32,
    /// Gradient-norm clip; 0 turns clipping off.
    pub clip: f32,
    /// Predictor dropout.
    pub dropout: f32,
    /// Seed of initialisation, batching and dropout.
    pub seed: u64,
    /// `none`, `triplet`, `barlow_twins`, `nt_xent` or `siglip`.
    pub regulariser: RegulariserKind,
    /// Its weight s in `pose + s * reg`.
    pub reg_weight: f32,
    /// Triplet margin.
    pub margin: f32,
    /// Barlow Twins off-diagonal weight.
    pub off_diagonal: f32,
    /// NT-Xent temperature.
    pub temperature: f32,
    /// KMeans clusters of the training positions (same cluster = positive).
    pub clusters: usize,
    /// Projector hidden width.
    pub projector_hidden: usize,
    /// Projector output width.
    pub projector_out: usize,
    /// Passes over the buffer per epoch; all but the first augmented.
    pub passes: usize,
    /// Augmentation: relative scale change per scan.
    pub augment_scale: f32,
    /// Augmentation: shift per scan and channel.
    pub augment_shift: f32,
    /// Augmentation: noise per value.
    pub augment_jitter: f32,
    /// Weight of the region cross-entropy (a model with regions).
    pub region_weight: f32,
    /// Soft region labels: a Gaussian of the distance to each region's centre, this many
    /// times the typical spacing of neighbouring centres wide (0: one-hot).
    pub region_smoothing: f32,
    /// Least seconds between two checkpoints (the last epoch always writes one; 0: after
    /// every epoch).
    pub checkpoint_secs: f64,
}

impl Default for TrainSection {
    fn default() -> Self {
        TrainSection {
            epochs: 15,
            min_steps: 2000,
            batch: 32,
            max_lr: 0.01,
            warmup: 0.1,
            final_lr: 1e-5,
            rot_weight: 20.0,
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
            augment_scale: 0.1,
            augment_shift: 0.1,
            augment_jitter: 0.05,
            region_weight: 1.0,
            region_smoothing: 4.0,
            checkpoint_secs: 30.0,
        }
    }
}

/// `[eval]`: relocalisation thresholds.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EvalSection {
    /// Metres.
    pub reloc_m: f64,
    /// Degrees.
    pub reloc_deg: f64,
}

impl Default for EvalSection {
    fn default() -> Self {
        EvalSection {
            reloc_m: 5.0,
            reloc_deg: 5.0,
        }
    }
}

/// `[refine]`: the stored points `export` writes beside the model for `--refine`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RefineSection {
    /// Voxel edge the training scans' points are thinned to (metres).
    pub voxel: f32,
    /// At most this many stored points (the voxel grows until they fit).
    pub max_points: usize,
}

impl Default for RefineSection {
    fn default() -> Self {
        let d = MapSettings::default();
        RefineSection {
            voxel: d.voxel,
            max_points: d.max_points,
        }
    }
}

/// Settings of every stage; [`Default`] holds the values of missing keys (the `demo`
/// preset's, but for the simulator's spacing, which is the world's own).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Config {
    /// `[simulate]`.
    pub simulate: Simulate,
    /// `[preprocess]`.
    pub preprocess: PreprocessConfig,
    /// `[buffer]`.
    pub buffer: BufferSection,
    /// `[model]`.
    pub model: ModelSection,
    /// `[train]`.
    pub train: TrainSection,
    /// `[eval]`.
    pub eval: EvalSection,
    /// `[refine]`.
    pub refine: RefineSection,
}

impl Config {
    /// Parses TOML text; `origin` names it in errors.
    pub fn parse(text: &str, origin: &str) -> Result<Config, ConfigError> {
        let c: Config = toml::from_str(text).map_err(|e| ConfigError::Parse {
            origin: origin.to_string(),
            message: e.to_string().trim_end().to_string(),
        })?;
        c.validate(origin)?;
        Ok(c)
    }

    /// A preset by name.
    pub fn preset(name: &str) -> Option<Result<Config, ConfigError>> {
        PRESETS
            .iter()
            .find(|(n, _)| *n == name)
            .map(|(n, text)| Config::parse(text, &format!("preset {n}")))
    }

    /// A TOML file at `path`.
    pub fn load(path: &Path) -> Result<Config, ConfigError> {
        let io = |source| ConfigError::Io {
            path: path.to_path_buf(),
            source,
        };
        let bytes = crate::io::files::read(path, crate::io::files::MAX_CONFIG_BYTES).map_err(io)?;
        let text = String::from_utf8(bytes).map_err(|_| {
            io(std::io::Error::new(
                std::io::ErrorKind::InvalidData,
                "not UTF-8 text",
            ))
        })?;
        Config::parse(&text, &path.display().to_string())
    }

    /// `--config` resolved: an existing file, else a preset name, else the default. A
    /// file's name need not be UTF-8 (a preset's is).
    pub fn resolve(arg: Option<&std::ffi::OsStr>) -> Result<Config, ConfigError> {
        match arg {
            None => {
                Config::preset("demo").unwrap_or_else(|| Err(ConfigError::Unknown("demo".into())))
            }
            Some(a) if Path::new(a).is_file() => Config::load(Path::new(a)),
            Some(a) => {
                let name = a.to_string_lossy();
                Config::preset(&name)
                    .unwrap_or_else(|| Err(ConfigError::Unknown(name.into_owned())))
            }
        }
    }

    /// Checks the values a stage would otherwise refuse later or misuse.
    pub fn validate(&self, origin: &str) -> Result<(), ConfigError> {
        for c in self.checks() {
            if !c.ok {
                return Err(ConfigError::Invalid {
                    origin: origin.to_string(),
                    key: c.key,
                    value: c.value,
                    why: c.why,
                });
            }
        }
        Ok(())
    }

    /// The buffer build's settings: a training buffer's with the extra passes, a test
    /// buffer's with one.
    pub fn build_config(&self, training: bool) -> BuildConfig {
        let b = &self.buffer;
        BuildConfig {
            preprocess: self.preprocess,
            points: b.points,
            seed: b.seed,
            passes: if training { b.passes } else { 1 },
            min_spacing_m: if training { b.min_spacing_m } else { 0.0 },
            augment: PointAugment {
                yaw_deg: b.augment_yaw_deg,
                shift_m: b.augment_shift_m,
            },
            ..BuildConfig::default()
        }
    }

    /// The front end of the configured preprocessing and sampling: what `localize` and
    /// `board-data` run on each scan, as the buffers were built.
    pub fn front_end<'b>(&self, backbone: &'b dyn Backbone) -> FrontEnd<'b> {
        FrontEnd::seeded(
            self.preprocess,
            self.buffer.points,
            self.buffer.seed,
            backbone,
        )
    }

    /// How `export` thins the stored points of the refine file.
    pub fn map_settings(&self) -> MapSettings {
        MapSettings {
            voxel: self.refine.voxel,
            max_points: self.refine.max_points,
        }
    }

    /// The simulator's settings.
    pub fn sim_config(&self) -> SimConfig {
        let s = &self.simulate;
        let mut c = match s.world {
            World::Outdoor => SimConfig::outdoor(),
            World::Indoor => SimConfig::indoor(),
        };
        c.seed = s.seed;
        c.traversals = s.traversals;
        c.max_scans = s.max_scans;
        if let Some(sp) = s.spacing {
            c.spacing = sp;
        }
        if let Some(l) = s.lidar {
            let max_range = c.lidar.max_range;
            c.lidar = match l {
                Lidar::Vlp16 => LidarModel::vlp16(),
                Lidar::Hdl32 => LidarModel::hdl32(),
                Lidar::Os64 => LidarModel::os64(),
            };
            if c.kind == WorldKind::Indoor {
                c.lidar.max_range = max_range;
            }
        }
        c
    }

    /// The regressor for the buffer `buf` trains it on (M and d from its footer).
    pub fn model_for(&self, buf: &Buffer) -> ModelConfig {
        let f = buf.footer();
        self.model_config(f.points as u16, f.channels as u16)
    }

    /// The regressor for a buffer of `points` x `channels` descriptors.
    pub fn model_config(&self, points: u16, channels: u16) -> ModelConfig {
        let m = &self.model;
        ModelConfig {
            points,
            channels,
            mixer_layers: m.mixer_layers,
            token_hidden: points,
            channel_hidden: channels,
            descriptor: m.descriptor,
            predictor_depth: m.predictor_depth,
            predictor_width: m.predictor_width,
            regions: m.regions,
        }
    }

    /// The training run's settings.
    pub fn train_config(&self) -> TrainConfig {
        let t = &self.train;
        TrainConfig {
            epochs: t.epochs,
            min_steps: t.min_steps,
            batch: t.batch,
            max_lr: t.max_lr,
            warmup: t.warmup,
            final_lr: t.final_lr,
            rot_weight: t.rot_weight,
            translation_factor: t.translation_factor,
            clip: (t.clip > 0.0).then_some(t.clip),
            dropout: t.dropout,
            seed: t.seed,
            regulariser: match t.regulariser {
                RegulariserKind::None => Regulariser::None,
                RegulariserKind::Triplet => Regulariser::Triplet { margin: t.margin },
                RegulariserKind::BarlowTwins => Regulariser::BarlowTwins {
                    off_diagonal: t.off_diagonal,
                },
                RegulariserKind::NtXent => Regulariser::NtXent {
                    temperature: t.temperature,
                },
                RegulariserKind::Siglip => Regulariser::SigLip,
            },
            reg_weight: t.reg_weight,
            clusters: t.clusters,
            projector: (t.projector_hidden, t.projector_out),
            passes: t.passes,
            augment: flashmix_train::trainer::Augment {
                scale: t.augment_scale,
                shift: t.augment_shift,
                jitter: t.augment_jitter,
            },
            region_weight: t.region_weight,
            region_smoothing: t.region_smoothing,
            checkpoint_every: std::time::Duration::try_from_secs_f64(t.checkpoint_secs)
                .unwrap_or_default(),
        }
    }

    /// As TOML text (what `flashmix config` prints for an edited configuration).
    pub fn to_toml(&self) -> String {
        toml::to_string(self).unwrap_or_default()
    }
}

#[cfg(test)]
mod tests;
mod validate;
