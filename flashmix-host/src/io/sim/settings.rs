//! The `[simulate]` section: which built-in world, how many traversals, which sensor.

use super::SimConfig;
use super::lidar::LidarModel;
use super::world::WorldKind;
use flashmix_train::settings::Check;
use serde::{Deserialize, Serialize};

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

/// `[simulate]`: the built-in world. Unset keys take the world's own values.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SimSettings {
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

impl Default for SimSettings {
    fn default() -> Self {
        SimSettings {
            world: World::Outdoor,
            seed: 1,
            traversals: 3,
            lidar: None,
            spacing: None,
            max_scans: None,
        }
    }
}

impl SimSettings {
    /// Every key's range check.
    pub fn checks(&self) -> Vec<Check> {
        vec![
            Check::new(
                "spacing",
                self.spacing.map_or("unset".to_string(), |v| v.to_string()),
                self.spacing.is_none_or(|v| v.is_finite() && v > 0.0),
                "must be a finite number > 0",
            ),
            Check::within("traversals", self.traversals, 1..=1000),
        ]
    }

    /// The simulator's settings.
    pub fn sim_config(&self) -> SimConfig {
        let mut c = match self.world {
            World::Outdoor => SimConfig::outdoor(),
            World::Indoor => SimConfig::indoor(),
        };
        c.seed = self.seed;
        c.traversals = self.traversals;
        c.max_scans = self.max_scans;
        if let Some(sp) = self.spacing {
            c.spacing = sp;
        }
        if let Some(l) = self.lidar {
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
}
