//! The `[model]` section: the regressor's shape. M and d come from the buffer it trains
//! on; the token and channel MLP widths equal M and d as in the reference.

use flashmix_core::model::ModelConfig;
use flashmix_core::model::{MAX_DIM, MAX_MIXER_LAYERS, MAX_PREDICTOR_DEPTH, MAX_REGIONS};
use flashmix_train::settings::Check;
use serde::{Deserialize, Serialize};

/// `[model]`: the regressor's shape but for the buffer's M and d.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ModelSettings {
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

impl Default for ModelSettings {
    fn default() -> Self {
        ModelSettings {
            mixer_layers: 0,
            descriptor: 256,
            predictor_depth: 3,
            predictor_width: 256,
            regions: 512,
        }
    }
}

impl ModelSettings {
    /// Every key's range check, within the core's limits.
    pub fn checks(&self) -> Vec<Check> {
        let dim = 1..=MAX_DIM as usize;
        vec![
            Check::within(
                "mixer_layers",
                self.mixer_layers as usize,
                0..=MAX_MIXER_LAYERS,
            ),
            Check::within("descriptor", self.descriptor as usize, dim.clone()),
            Check::within(
                "predictor_depth",
                self.predictor_depth as usize,
                1..=MAX_PREDICTOR_DEPTH,
            ),
            Check::within("predictor_width", self.predictor_width as usize, dim),
            Check::within("regions", self.regions, 0..=MAX_REGIONS),
        ]
    }

    /// The regressor for a buffer of `points` x `channels` descriptors.
    pub fn model_config(&self, points: u16, channels: u16) -> ModelConfig {
        ModelConfig {
            points,
            channels,
            mixer_layers: self.mixer_layers,
            token_hidden: points,
            channel_hidden: channels,
            descriptor: self.descriptor,
            predictor_depth: self.predictor_depth,
            predictor_width: self.predictor_width,
            regions: self.regions,
        }
    }
}
