//! Settings of every stage in one TOML file, with the reference's per-dataset settings
//! as named presets (`configs/*.toml`, compiled in).
//!
//! A file has the sections `[simulate]`, `[preprocess]`, `[buffer]`, `[model]`,
//! `[train]` and `[eval]`; each stage reads its own. Without a file the `demo` preset
//! applies; in a file, a missing section or key keeps the demo's value (the
//! simulator's spacing and sensor: the world's own); an unknown key is an error, so a
//! typo never goes unnoticed. `flashmix config <preset>` prints a preset to start from.

use crate::preprocess::{GroundCut, PreprocessConfig};
use crate::sim::{SimConfig, lidar::LidarModel, world::WorldKind};
use flashmix_core::model::ModelConfig;
use flashmix_train::regularise::Regulariser;
use flashmix_train::trainer::TrainConfig;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// The presets: name and TOML text.
pub const PRESETS: [(&str, &str); 6] = [
    ("demo", include_str!("../configs/demo.toml")),
    ("demo-quick", include_str!("../configs/demo-quick.toml")),
    ("oxford", include_str!("../configs/oxford.toml")),
    ("dcc", include_str!("../configs/dcc.toml")),
    ("vreloc", include_str!("../configs/vreloc.toml")),
    ("compact", include_str!("../configs/compact.toml")),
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
        why: &'static str,
    },
    /// The name is neither a file nor a preset.
    #[error("'{0}' is neither a file nor a preset ({names})", names = preset_names())]
    Unknown(String),
}

/// One range check of [`Config::validate`].
struct Check {
    key: &'static str,
    value: String,
    ok: bool,
    why: &'static str,
}

impl Check {
    fn new(key: &'static str, value: impl ToString, ok: bool, why: &'static str) -> Check {
        Check {
            key,
            value: value.to_string(),
            ok,
            why,
        }
    }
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
}

impl Default for BufferSection {
    fn default() -> Self {
        BufferSection {
            points: 128,
            seed: 0,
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
}

impl Default for ModelSection {
    fn default() -> Self {
        ModelSection {
            mixer_layers: 0,
            descriptor: 256,
            predictor_depth: 3,
            predictor_width: 256,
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
}

impl Default for TrainSection {
    fn default() -> Self {
        TrainSection {
            epochs: 60,
            batch: 32,
            max_lr: 0.01,
            warmup: 0.1,
            final_lr: 1e-5,
            rot_weight: 20.0,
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
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        Config::parse(&text, &path.display().to_string())
    }

    /// `--config` resolved: an existing file, else a preset name, else the default.
    pub fn resolve(arg: Option<&str>) -> Result<Config, ConfigError> {
        match arg {
            None => {
                Config::preset("demo").unwrap_or_else(|| Err(ConfigError::Unknown("demo".into())))
            }
            Some(a) if Path::new(a).is_file() => Config::load(Path::new(a)),
            Some(a) => Config::preset(a).unwrap_or_else(|| Err(ConfigError::Unknown(a.into()))),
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

    /// Every range check, one per key.
    fn checks(&self) -> Vec<Check> {
        use flashmix_core::model::{MAX_DIM, MAX_MIXER_LAYERS, MAX_PREDICTOR_DEPTH};
        let (p, m, t, e) = (&self.preprocess, &self.model, &self.train, &self.eval);
        let pos = |v: f32| v.is_finite() && v > 0.0;
        let nonneg = |v: f32| v.is_finite() && v >= 0.0;
        let unit = |v: f32| (0.0..1.0).contains(&v);
        let dim = |v: usize| (1..=MAX_DIM as usize).contains(&v);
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
                format!("{:?}", p.ground),
                ground_ok,
                "a height must be finite; a RANSAC threshold > 0 with iterations > 0",
            ),
            Check::new(
                "buffer.points",
                self.buffer.points,
                dim(self.buffer.points),
                "must be 1..=8192",
            ),
            Check::new(
                "simulate.spacing",
                sim.spacing.map_or("unset".to_string(), |v| v.to_string()),
                sim.spacing.is_none_or(pos),
                "must be a finite number > 0",
            ),
            Check::new(
                "simulate.traversals",
                sim.traversals,
                (1..=1000).contains(&sim.traversals),
                "must be 1..=1000",
            ),
            Check::new(
                "model.mixer_layers",
                m.mixer_layers,
                m.mixer_layers as usize <= MAX_MIXER_LAYERS,
                "must be 0..=4",
            ),
            Check::new(
                "model.descriptor",
                m.descriptor,
                dim(m.descriptor as usize),
                "must be 1..=8192",
            ),
            Check::new(
                "model.predictor_depth",
                m.predictor_depth,
                (1..=MAX_PREDICTOR_DEPTH).contains(&(m.predictor_depth as usize)),
                "must be 1..=8",
            ),
            Check::new(
                "model.predictor_width",
                m.predictor_width,
                dim(m.predictor_width as usize),
                "must be 1..=8192",
            ),
            Check::new(
                "train.epochs",
                t.epochs,
                (1..=100_000).contains(&t.epochs),
                "must be 1..=100000",
            ),
            Check::new(
                "train.batch",
                t.batch,
                (1..=65_536).contains(&t.batch),
                "must be 1..=65536",
            ),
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
                "train.clusters",
                t.clusters,
                (1..=100_000).contains(&t.clusters),
                "must be 1..=100000",
            ),
            Check::new(
                "train.projector_hidden",
                t.projector_hidden,
                dim(t.projector_hidden),
                "must be 1..=8192",
            ),
            Check::new(
                "train.projector_out",
                t.projector_out,
                dim(t.projector_out),
                "must be 1..=8192",
            ),
            Check::new(
                "train.passes",
                t.passes,
                (1..=64).contains(&t.passes),
                "must be 1..=64",
            ),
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
        ]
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
        }
    }

    /// The training run's settings.
    pub fn train_config(&self) -> TrainConfig {
        let t = &self.train;
        TrainConfig {
            epochs: t.epochs,
            batch: t.batch,
            max_lr: t.max_lr,
            warmup: t.warmup,
            final_lr: t.final_lr,
            rot_weight: t.rot_weight,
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
        }
    }

    /// As TOML text (what `flashmix config` prints for an edited configuration).
    pub fn to_toml(&self) -> String {
        toml::to_string(self).unwrap_or_default()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_preset_parses_and_the_default_is_the_demo() {
        for (name, _) in PRESETS {
            Config::preset(name).unwrap().unwrap();
        }
        let demo = Config::preset("demo").unwrap().unwrap();
        assert_eq!(Config::resolve(None).unwrap(), demo);
        let mut fallback = demo.clone();
        fallback.simulate.spacing = None;
        assert_eq!(fallback, Config::default());
        assert!(Config::preset("nope").is_none());
    }

    #[test]
    fn presets_carry_the_reference_settings() {
        let dcc = Config::preset("dcc").unwrap().unwrap();
        assert_eq!(
            dcc.preprocess.ground,
            crate::preprocess::GroundCut::Height(-0.9)
        );
        assert_eq!(dcc.preprocess, PreprocessConfig::DCC);
        assert_eq!(dcc.train.rot_weight, 50.0);
        assert_eq!(
            dcc.train_config().regulariser,
            Regulariser::Triplet { margin: 0.05 }
        );
        assert_eq!(dcc.train.reg_weight, 1.0);
        let ox = Config::preset("oxford").unwrap().unwrap();
        assert_eq!(ox.preprocess, PreprocessConfig::OXFORD);
        assert_eq!(ox.train_config().clip, None);
        assert_eq!(
            ox.model_config(1024, 32),
            flashmix_core::model::ModelConfig::PAPER
        );
        let vr = Config::preset("vreloc").unwrap().unwrap();
        assert_eq!(vr.buffer.points, 512);
        assert_eq!(vr.eval.reloc_m, 0.25);
        assert_eq!(vr.train.batch, 1280);
        assert_eq!(vr.train.regulariser, RegulariserKind::BarlowTwins);
        assert_eq!((vr.train.reg_weight, vr.train.clusters), (1e-4, 50));
        let c = Config::preset("compact").unwrap().unwrap();
        assert_eq!(
            c.model_config(c.buffer.points as u16, 32),
            flashmix_core::model::ModelConfig::COMPACT
        );
    }

    #[test]
    fn every_bad_value_names_its_own_key() {
        let cases = [
            ("[preprocess]\nmin_range = -1.0", "preprocess.min_range"),
            ("[preprocess]\nmax_range = nan", "preprocess.max_range"),
            ("[preprocess]\nvoxel = 0.0", "preprocess.voxel"),
            (
                "[preprocess]\nground = { height = nan }",
                "preprocess.ground",
            ),
            (
                "[preprocess]\nground = { ransac = { threshold = -1.0, iterations = 10 } }",
                "preprocess.ground",
            ),
            ("[buffer]\npoints = 0", "buffer.points"),
            ("[simulate]\nspacing = -1.0", "simulate.spacing"),
            ("[simulate]\ntraversals = 0", "simulate.traversals"),
            ("[model]\nmixer_layers = 5", "model.mixer_layers"),
            ("[model]\ndescriptor = 0", "model.descriptor"),
            ("[model]\npredictor_depth = 9", "model.predictor_depth"),
            ("[model]\npredictor_width = 65535", "model.predictor_width"),
            ("[train]\nepochs = 9223372036854775807", "train.epochs"),
            ("[train]\nbatch = 0", "train.batch"),
            ("[train]\nmax_lr = 0.0", "train.max_lr"),
            ("[train]\nfinal_lr = -1.0", "train.final_lr"),
            ("[train]\nwarmup = 1.0", "train.warmup"),
            ("[train]\nrot_weight = nan", "train.rot_weight"),
            ("[train]\nclip = -1.0", "train.clip"),
            ("[train]\ndropout = 1.0", "train.dropout"),
            ("[train]\nreg_weight = -1.0", "train.reg_weight"),
            ("[train]\nmargin = nan", "train.margin"),
            ("[train]\noff_diagonal = inf", "train.off_diagonal"),
            ("[train]\ntemperature = 0.0", "train.temperature"),
            ("[train]\nclusters = 0", "train.clusters"),
            (
                "[train]\nprojector_hidden = 1099511627776",
                "train.projector_hidden",
            ),
            ("[train]\nprojector_out = 0", "train.projector_out"),
            ("[train]\npasses = 0", "train.passes"),
            ("[train]\naugment_scale = -1.0", "train.augment_scale"),
            ("[train]\naugment_shift = nan", "train.augment_shift"),
            ("[train]\naugment_jitter = -0.5", "train.augment_jitter"),
            ("[eval]\nreloc_m = nan", "eval.reloc_m"),
            ("[eval]\nreloc_deg = -1.0", "eval.reloc_deg"),
        ];
        for (text, key) in cases {
            match Config::parse(text, "test.toml") {
                Err(ConfigError::Invalid { key: k, origin, .. }) => {
                    assert_eq!(k, key, "{text}");
                    assert_eq!(origin, "test.toml");
                }
                other => panic!("{text}: expected an error naming {key}, got {other:?}"),
            }
        }
        // Every key checked is covered above.
        let checked: Vec<&str> = Config::default().checks().iter().map(|c| c.key).collect();
        for k in checked {
            assert!(cases.iter().any(|(_, key)| *key == k), "{k} has no test");
        }
    }

    #[test]
    fn round_trips_through_toml() {
        for (name, _) in PRESETS {
            let c = Config::preset(name).unwrap().unwrap();
            assert_eq!(Config::parse(&c.to_toml(), "round trip").unwrap(), c);
        }
    }

    #[test]
    fn typos_and_bad_values_are_errors_naming_the_key() {
        let e = Config::parse("[train]\nepochz = 3\n", "my.toml").unwrap_err();
        let s = e.to_string();
        assert!(s.contains("my.toml") && s.contains("epochz"), "{s}");
        let e = Config::parse("[buffer]\npoints = 0\n", "my.toml").unwrap_err();
        assert!(e.to_string().contains("buffer.points"), "{e}");
        let e = Config::parse("[train]\nepochs = \"many\"\n", "my.toml").unwrap_err();
        assert!(matches!(e, ConfigError::Parse { .. }), "{e}");
        let e = Config::parse("[preprocess]\nground = { slope = 1 }\n", "x").unwrap_err();
        assert!(matches!(e, ConfigError::Parse { .. }), "{e}");
        assert!(matches!(
            Config::resolve(Some("no-such-preset")),
            Err(ConfigError::Unknown(_))
        ));
    }

    #[test]
    fn ground_cuts_parse_in_all_forms() {
        use crate::preprocess::GroundCut;
        let g = |s: &str| {
            Config::parse(&format!("[preprocess]\nground = {s}\n"), "x")
                .unwrap()
                .preprocess
                .ground
        };
        assert_eq!(g("\"none\""), GroundCut::None);
        assert_eq!(g("{ height = -1.5 }"), GroundCut::Height(-1.5));
        assert_eq!(
            g("{ ransac = { threshold = 0.2, iterations = 50 } }"),
            GroundCut::Ransac {
                threshold: 0.2,
                iterations: 50
            }
        );
    }
}
