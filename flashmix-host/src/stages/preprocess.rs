//! The reference's scan cleaning: drop points at the origin and outside the range band,
//! cut the ground (by height as the reference does, or by a RANSAC plane), and keep the
//! first point of each 0.5 m voxel.

use flashmix_train::settings::Check;
use rand::rngs::SmallRng;
use rand::{Rng, SeedableRng};
use rustc_hash::FxHashSet;

/// How the ground is removed. In TOML: `"none"`, `{ height = -0.9 }` or
/// `{ ransac = { threshold = 0.2, iterations = 200 } }`.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase", deny_unknown_fields)]
pub enum GroundCut {
    /// Keep everything (the reference on Oxford and vReLoc).
    None,
    /// Drop points with `z <= level` (the reference on Mulran DCC: -0.9 m).
    Height(f32),
    /// Fit the dominant near-horizontal plane by RANSAC and drop the points within
    /// `threshold` metres of it (for tilted or uneven mounts). Seeded, deterministic.
    Ransac {
        /// Inlier distance in metres.
        threshold: f32,
        /// Planes tried.
        iterations: u32,
    },
}

/// As the TOML value is written (`"none"`, `{ height = -0.9 }`, ...).
impl std::fmt::Display for GroundCut {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            GroundCut::None => write!(f, "\"none\""),
            GroundCut::Height(h) => write!(f, "{{ height = {h} }}"),
            GroundCut::Ransac {
                threshold,
                iterations,
            } => write!(
                f,
                "{{ ransac = {{ threshold = {threshold}, iterations = {iterations} }} }}"
            ),
        }
    }
}

/// Preprocessing settings; [`Default`] is the reference's outdoor setting.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PreprocessConfig {
    /// Points nearer than this (metres) are dropped.
    pub min_range: f32,
    /// Points farther than this (metres) are dropped.
    pub max_range: f32,
    /// Ground removal.
    pub ground: GroundCut,
    /// Voxel edge (metres): points are keyed by `round(xyz / voxel)`.
    pub voxel: f32,
}

impl Default for PreprocessConfig {
    fn default() -> Self {
        PreprocessConfig {
            min_range: 0.1,
            max_range: 80.0,
            ground: GroundCut::None,
            voxel: 0.5,
        }
    }
}

impl PreprocessConfig {
    /// Oxford Radar RobotCar: no ground cut.
    pub const OXFORD: PreprocessConfig = PreprocessConfig {
        min_range: 0.1,
        max_range: 80.0,
        ground: GroundCut::None,
        voxel: 0.5,
    };
    /// Mulran DCC: ground cut at z = -0.9 m.
    pub const DCC: PreprocessConfig = PreprocessConfig {
        min_range: 0.1,
        max_range: 80.0,
        ground: GroundCut::Height(-0.9),
        voxel: 0.5,
    };
    /// vReLoc (indoor): no ground cut.
    pub const VRELOC: PreprocessConfig = PreprocessConfig {
        min_range: 0.1,
        max_range: 80.0,
        ground: GroundCut::None,
        voxel: 0.5,
    };

    /// Every key's range check (the `[preprocess]` section).
    pub fn checks(&self) -> Vec<Check> {
        let ground_ok = match self.ground {
            GroundCut::None => true,
            GroundCut::Height(z) => z.is_finite(),
            GroundCut::Ransac {
                threshold,
                iterations,
            } => threshold.is_finite() && threshold > 0.0 && iterations > 0,
        };
        vec![
            Check::non_negative("min_range", self.min_range),
            Check::new(
                "max_range",
                self.max_range,
                self.max_range.is_finite() && self.max_range > self.min_range,
                "must be finite and exceed min_range",
            ),
            Check::positive("voxel", self.voxel),
            Check::new(
                "ground",
                self.ground,
                ground_ok,
                "a height must be finite; a RANSAC threshold > 0 with iterations > 0",
            ),
        ]
    }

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
    let in_band = |p: &[f32; 3]| {
        let r2 = p[0] * p[0] + p[1] * p[1] + p[2] * p[2];
        // Written so that NaN ranges are dropped too.
        *p != [0.0; 3] && r2 > lo && r2 < hi
    };
    let plane = match cfg.ground {
        GroundCut::Ransac {
            threshold,
            iterations,
        } => {
            let in_range: Vec<[f32; 3]> = points.iter().copied().filter(in_band).collect();
            ransac_plane(&in_range, threshold, iterations)
        }
        _ => None,
    };
    let fate = |p: &[f32; 3]| {
        if !in_band(p) {
            return Fate::Range;
        }
        let ground = match (cfg.ground, plane) {
            (GroundCut::Height(g), _) => p[2] <= g,
            (GroundCut::Ransac { threshold, .. }, Some(pl)) => {
                plane_distance(&pl, p).abs() <= threshold
            }
            _ => false,
        };
        if ground { Fate::Ground } else { Fate::Voxel }
    };
    let voxel = cfg.voxel;
    let key = |p: &[f32; 3]| p.map(|v| round_to_i32(v / voxel));
    // In the range band every key is below `max_range / voxel` in magnitude.
    let out = if (cfg.max_range / voxel).abs() < PACKED_KEY_LIMIT {
        first_per_voxel(points, fate, |p| pack_key(key(p)), &mut stats)
    } else {
        first_per_voxel(points, fate, key, &mut stats)
    };
    (out, stats)
}

/// What preprocessing does with a point.
#[derive(Clone, Copy)]
enum Fate {
    /// Dropped by the range filter.
    Range,
    /// Dropped by the ground cut.
    Ground,
    /// Kept if it is the first point of its voxel.
    Voxel,
}

/// The points whose [`Fate`] is [`Fate::Voxel`] and whose `key` is new, in input order;
/// the others counted in `stats`.
fn first_per_voxel<K: std::hash::Hash + Eq>(
    points: &[[f32; 3]],
    fate: impl Fn(&[f32; 3]) -> Fate,
    key: impl Fn(&[f32; 3]) -> K,
    stats: &mut PreprocessStats,
) -> Vec<[f32; 3]> {
    let mut seen =
        FxHashSet::with_capacity_and_hasher(points.len() / POINTS_PER_VOXEL, Default::default());
    let mut out = Vec::with_capacity(points.len() / POINTS_PER_VOXEL);
    for p in points {
        match fate(p) {
            Fate::Range => stats.range += 1,
            Fate::Ground => stats.ground += 1,
            Fate::Voxel if seen.insert(key(p)) => out.push(*p),
            Fate::Voxel => stats.voxel += 1,
        }
    }
    out
}

/// Voxel keys below this in magnitude fit [`pack_key`]'s 21 bits a coordinate.
const PACKED_KEY_LIMIT: f32 = (1 << 19) as f32;

/// Input points per kept voxel that the voxel set and the output are first sized for
/// (a smaller, denser table is faster to probe; it grows when a scan has more voxels).
const POINTS_PER_VOXEL: usize = 8;

/// A voxel key of magnitude below 2^20 per coordinate as one word (cheaper to hash and
/// store than three).
fn pack_key(k: [i32; 3]) -> u64 {
    k.iter()
        .enumerate()
        .map(|(i, &v)| (v.wrapping_add(1 << 20) as u64 & 0x1F_FFFF) << (21 * i))
        .fold(0, |a, b| a | b)
}

/// `x.round() as i32` (halves away from zero, saturating, NaN to 0) without the `roundf`
/// call a baseline x86-64 build makes for `round()`: below 2^23 in magnitude the
/// truncation's remainder `x - trunc(x)` is exact, so comparing it with one half
/// rounds exactly as `round()` does (checked for every f32).
fn round_to_i32(x: f32) -> i32 {
    if x.abs() < 8_388_608.0 {
        let t = x as i32;
        let rest = x - t as f32;
        // Without branches: the remainder's side of one half is a coin toss per point.
        t + i32::from(rest >= 0.5) - i32::from(rest <= -0.5)
    } else {
        x.round() as i32
    }
}

/// Plane `n . p + d = 0` with unit normal.
type Plane = ([f32; 3], f32);

fn plane_distance(pl: &Plane, p: &[f32; 3]) -> f32 {
    pl.0[0] * p[0] + pl.0[1] * p[1] + pl.0[2] * p[2] + pl.1
}

/// The near-horizontal plane (normal within 25 degrees of vertical) with the most inliers.
fn ransac_plane(points: &[[f32; 3]], threshold: f32, iterations: u32) -> Option<Plane> {
    if points.len() < 3 {
        return None;
    }
    let mut rng = SmallRng::seed_from_u64(0x6A09_E667);
    let mut best: Option<(usize, Plane)> = None;
    // Score on a strided subset for speed; the winner is refitted on nothing more.
    let stride = (points.len() / 4000).max(1);
    for _ in 0..iterations {
        let [a, b, c] = [0; 3].map(|_| points[rng.random_range(0..points.len())]);
        let u = [b[0] - a[0], b[1] - a[1], b[2] - a[2]];
        let v = [c[0] - a[0], c[1] - a[1], c[2] - a[2]];
        let n = [
            u[1] * v[2] - u[2] * v[1],
            u[2] * v[0] - u[0] * v[2],
            u[0] * v[1] - u[1] * v[0],
        ];
        let len = (n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt();
        if len < 1e-6 || (n[2] / len).abs() < 0.9 {
            continue;
        }
        let n = n.map(|x| x / len);
        let pl = (n, -(n[0] * a[0] + n[1] * a[1] + n[2] * a[2]));
        let count = points
            .iter()
            .step_by(stride)
            .filter(|p| plane_distance(&pl, p).abs() <= threshold)
            .count();
        if best.is_none_or(|(c, _)| count > c) {
            best = Some((count, pl));
        }
    }
    best.map(|b| b.1)
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    proptest! {
        #[test]
        fn rounding_equals_round(bits in any::<u32>(), near in -1000i32..1000, off in -2i32..=2) {
            // Any f32 at all, and values at and next to the halves, where rounding turns.
            let x = f32::from_bits(bits);
            prop_assert_eq!(round_to_i32(x), x.round() as i32);
            let half = near as f32 + 0.5;
            let y = f32::from_bits((half.to_bits() as i32 + off) as u32);
            prop_assert_eq!(round_to_i32(y), y.round() as i32, "{}", y);
        }
    }

    proptest! {
        #[test]
        fn packed_keys_are_distinct_exactly_when_the_keys_are(
            a in prop::array::uniform3(-(1i32 << 20) + 1..1 << 20),
            d in prop::array::uniform3(-2i32..=2),
        ) {
            // Neighbouring keys, and keys at both ends of the packed range.
            let b = [0, 1, 2].map(|i| (a[i] + d[i]).clamp(-(1 << 20) + 1, (1 << 20) - 1));
            prop_assert_eq!(pack_key(a) == pack_key(b), a == b);
        }

        #[test]
        fn both_voxel_sets_keep_the_same_points(
            pts in prop::collection::vec(prop::array::uniform3(-80f32..80.0), 1..300),
            voxel in 0.05f32..3.0,
        ) {
            // The packed set (what the default settings use) against the wide one.
            let fate = |_: &[f32; 3]| Fate::Voxel;
            let key = |p: &[f32; 3]| p.map(|v| round_to_i32(v / voxel));
            let (mut s1, mut s2) = (PreprocessStats::default(), PreprocessStats::default());
            let packed = first_per_voxel(&pts, fate, |p| pack_key(key(p)), &mut s1);
            let wide = first_per_voxel(&pts, fate, key, &mut s2);
            prop_assert_eq!(packed, wide);
            prop_assert_eq!(s1, s2);
        }
    }

    #[test]
    fn a_fine_voxel_over_a_long_range_takes_the_wide_keys() {
        // 10 um voxels out to 80 m: keys up to 8 * 10^6, past the packed ones' 21 bits.
        let cfg = PreprocessConfig {
            voxel: 1e-5,
            ..Default::default()
        };
        assert!(cfg.max_range / cfg.voxel >= PACKED_KEY_LIMIT);
        // x keys 10^6 and 10^6 + 2^21: one packed word if the 21 bits were kept.
        let far = 10.0 + (1 << 21) as f32 * 1e-5;
        let pts = [[10.0, 0.0, 0.0], [far, 0.0, 0.0], [10.0, 0.0, 0.0]];
        let (kept, s) = preprocess(&pts, &cfg);
        assert_eq!(kept, vec![pts[0], pts[1]]);
        assert_eq!(s.voxel, 1);
    }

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
    fn ransac_finds_a_tilted_ground() {
        // A ground plane tilted 5 degrees about x, 1.7 m below the sensor, and a wall.
        let tilt = 5f32.to_radians().tan();
        let mut pts = Vec::new();
        for i in 0..60 {
            for j in 0..60 {
                let (x, y) = (i as f32 * 0.5 - 15.0, j as f32 * 0.5 - 15.0);
                pts.push([x, y, -1.7 + y * tilt]);
            }
        }
        let wall: Vec<[f32; 3]> = (0..400)
            .map(|k| [8.0, (k % 20) as f32 * 0.5, (k / 20) as f32 * 0.25])
            .collect();
        pts.extend(&wall);
        let mut cfg = PreprocessConfig {
            voxel: 0.01,
            ..Default::default()
        };
        cfg.ground = GroundCut::Ransac {
            threshold: 0.1,
            iterations: 200,
        };
        let (kept, s) = preprocess(&pts, &cfg);
        assert_eq!(s.ground, 3600, "every ground point and no wall point");
        assert_eq!(kept.len(), wall.len());
        // A height cut at -1.5 m cannot do this: the tilted ground rises above it.
        cfg.ground = GroundCut::Height(-1.5);
        assert!(preprocess(&pts, &cfg).1.ground < 3600);
    }

    #[test]
    fn presets_follow_the_reference() {
        assert_eq!(
            PreprocessConfig::preset("dcc").unwrap().ground,
            GroundCut::Height(-0.9)
        );
        assert_eq!(
            PreprocessConfig::preset("oxford").unwrap().ground,
            GroundCut::None
        );
        assert!(PreprocessConfig::preset("nope").is_none());
    }
}
