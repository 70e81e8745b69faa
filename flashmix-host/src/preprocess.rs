//! The reference's scan cleaning: drop points at the origin and outside the range band,
//! cut the ground by height, and keep the first point of each 0.5 m voxel.

use std::collections::HashSet;

/// Preprocessing settings; [`Default`] is the reference's outdoor setting.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PreprocessConfig {
    /// Points nearer than this (metres) are dropped.
    pub min_range: f32,
    /// Points farther than this (metres) are dropped.
    pub max_range: f32,
    /// Points with `z <= ground_z` are dropped (`None`: no ground cut).
    pub ground_z: Option<f32>,
    /// Voxel edge (metres): points are keyed by `round(xyz / voxel)`.
    pub voxel: f32,
}

impl Default for PreprocessConfig {
    fn default() -> Self {
        PreprocessConfig {
            min_range: 0.1,
            max_range: 80.0,
            ground_z: None,
            voxel: 0.5,
        }
    }
}

impl PreprocessConfig {
    /// Oxford Radar RobotCar: no ground cut.
    pub const OXFORD: PreprocessConfig = PreprocessConfig {
        min_range: 0.1,
        max_range: 80.0,
        ground_z: None,
        voxel: 0.5,
    };
    /// Mulran DCC: ground cut at z = -0.9 m.
    pub const DCC: PreprocessConfig = PreprocessConfig {
        min_range: 0.1,
        max_range: 80.0,
        ground_z: Some(-0.9),
        voxel: 0.5,
    };
    /// vReLoc (indoor): no ground cut.
    pub const VRELOC: PreprocessConfig = PreprocessConfig {
        min_range: 0.1,
        max_range: 80.0,
        ground_z: None,
        voxel: 0.5,
    };

    /// A preset by dataset name: `oxford`, `dcc`, `vreloc`.
    pub fn preset(name: &str) -> Option<PreprocessConfig> {
        match name {
            "oxford" => Some(Self::OXFORD),
            "dcc" => Some(Self::DCC),
            "vreloc" => Some(Self::VRELOC),
            _ => None,
        }
    }
}

/// How many points each step removed.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct PreprocessStats {
    /// Points given.
    pub input: usize,
    /// Dropped: exactly at the origin, non-finite, or outside the range band.
    pub range: usize,
    /// Dropped by the ground cut.
    pub ground: usize,
    /// Dropped as later points of an occupied voxel.
    pub voxel: usize,
}

/// Cleans one scan (sensor frame) and returns the kept points in input order.
pub fn preprocess(points: &[[f32; 3]], cfg: &PreprocessConfig) -> (Vec<[f32; 3]>, PreprocessStats) {
    let mut stats = PreprocessStats {
        input: points.len(),
        ..Default::default()
    };
    let (lo, hi) = (cfg.min_range * cfg.min_range, cfg.max_range * cfg.max_range);
    let mut seen = HashSet::with_capacity(points.len());
    let mut out = Vec::with_capacity(points.len() / 2);
    for p in points {
        let r2 = p[0] * p[0] + p[1] * p[1] + p[2] * p[2];
        // `!(..)` so that NaN ranges are dropped too.
        if *p == [0.0; 3] || !(r2 > lo && r2 < hi) {
            stats.range += 1;
            continue;
        }
        if cfg.ground_z.is_some_and(|g| p[2] <= g) {
            stats.ground += 1;
            continue;
        }
        let key = p.map(|v| (v / cfg.voxel).round() as i32);
        if seen.insert(key) {
            out.push(*p);
        } else {
            stats.voxel += 1;
        }
    }
    (out, stats)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn range_ground_and_voxel_steps() {
        let pts = [
            [0.0, 0.0, 0.0],  // origin
            [0.05, 0.0, 0.0], // too near
            [90.0, 0.0, 0.0], // too far
            [f32::NAN, 1.0, 1.0],
            [5.0, 0.0, -1.5], // ground for DCC
            [5.0, 0.0, 1.0],  // kept
            [5.1, 0.1, 1.1],  // same voxel (round(10.2)=10, round(0.2)=0, round(2.2)=2)
            [5.3, 0.0, 1.0],  // next voxel (round(10.6) = 11)
        ];
        let (kept, s) = preprocess(&pts, &PreprocessConfig::DCC);
        assert_eq!(kept, vec![[5.0, 0.0, 1.0], [5.3, 0.0, 1.0]]);
        assert_eq!(
            s,
            PreprocessStats {
                input: 8,
                range: 4,
                ground: 1,
                voxel: 1
            }
        );
        let (kept, _) = preprocess(&pts, &PreprocessConfig::default());
        assert_eq!(kept.len(), 3, "no ground cut by default");
    }

    #[test]
    fn presets_follow_the_reference() {
        assert_eq!(
            PreprocessConfig::preset("dcc").unwrap().ground_z,
            Some(-0.9)
        );
        assert_eq!(PreprocessConfig::preset("oxford").unwrap().ground_z, None);
        assert!(PreprocessConfig::preset("nope").is_none());
    }
}
