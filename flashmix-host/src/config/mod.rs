//! Settings of every stage in one TOML file, with the reference's per-dataset settings
//! as named presets (`configs/*.toml`, compiled in).
//!
//! A file has the sections `[simulate]`, `[preprocess]`, `[buffer]`, `[model]`,
//! `[train]`, `[eval]` and `[refine]`; each stage reads its own. Without a file the `demo` preset
//! applies; in a file, a missing section or key keeps the demo's value (the
//! simulator's spacing and sensor: the world's own); an unknown key is an error, so a
//! typo never goes unnoticed. `flashmix config <preset>` prints a preset to start from.

use crate::io::sim::SimConfig;
use crate::io::sim::settings::SimSettings;
use crate::stages::backbone::Backbone;
use crate::stages::buffer::settings::BufferSettings;
use crate::stages::buffer::{Buffer, BuildConfig};
use crate::stages::frontend::FrontEnd;
use crate::stages::model::settings::ModelSettings;
use crate::stages::preprocess::PreprocessConfig;
use crate::stages::refine::MapSettings;
use flashmix_core::model::ModelConfig;
use flashmix_train::settings::TrainConfig;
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
        key: String,
        /// The value found.
        value: String,
        /// What it must be.
        why: String,
    },
    /// The name is neither a file nor a preset.
    #[error("'{0}' is neither a file nor a preset ({names})", names = preset_names())]
    Unknown(String),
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
    pub simulate: SimSettings,
    /// `[preprocess]`.
    pub preprocess: PreprocessConfig,
    /// `[buffer]`.
    pub buffer: BufferSettings,
    /// `[model]`.
    pub model: ModelSettings,
    /// `[train]`.
    pub train: TrainConfig,
    /// `[eval]`.
    pub eval: EvalSection,
    /// `[refine]`: how `export` thins the stored points of the refine file.
    pub refine: MapSettings,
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
        for (section, c) in self.checks() {
            if !c.ok {
                return Err(ConfigError::Invalid {
                    origin: origin.to_string(),
                    key: format!("{section}.{}", c.key),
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
        self.buffer.build_config(self.preprocess, training)
    }

    /// The front end of the configured preprocessing and sampling: what `localize` and
    /// `board-data` run on each scan, as the buffers were built, with the configured
    /// starts ([`crate::stages::buffer::settings::BufferSettings::starts`]).
    pub fn front_end<'b>(&self, backbone: &'b dyn Backbone) -> FrontEnd<'b> {
        FrontEnd {
            starts: self.buffer.starts,
            ..FrontEnd::seeded(
                self.preprocess,
                self.buffer.points,
                self.buffer.seed,
                backbone,
            )
        }
    }

    /// The simulator's settings.
    pub fn sim_config(&self) -> SimConfig {
        self.simulate.sim_config()
    }

    /// The regressor for the buffer `buf` trains it on (M and d from its footer).
    pub fn model_for(&self, buf: &Buffer) -> ModelConfig {
        let f = buf.footer();
        self.model_config(f.points as u16, f.channels as u16)
    }

    /// The regressor for a buffer of `points` x `channels` descriptors.
    pub fn model_config(&self, points: u16, channels: u16) -> ModelConfig {
        self.model.model_config(points, channels)
    }

    /// As TOML text (what `flashmix config` prints for an edited configuration).
    pub fn to_toml(&self) -> String {
        toml::to_string(self).unwrap_or_default()
    }
}

#[cfg(test)]
mod tests;
mod validate;
