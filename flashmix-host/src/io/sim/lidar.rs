//! A spinning LiDAR: beams at fixed elevations swept in azimuth, each ray cast exactly
//! against the world, with range noise, dropouts and a maximum range.

use super::geometry::{Shape, hit_ground};
use rand::rngs::SmallRng;
use rand::{Rng, SeedableRng};

/// The sensor's beam pattern and imperfections.
#[derive(Clone, Debug, PartialEq)]
pub struct LidarModel {
    /// Beam elevations in degrees.
    pub elevations_deg: Vec<f32>,
    /// Rays per revolution, per beam.
    pub azimuth_steps: usize,
    /// Returns beyond this range (metres) are lost.
    pub max_range: f32,
    /// Standard deviation of the range noise (metres).
    pub range_noise: f32,
    /// Probability that a ray returns nothing.
    pub dropout: f32,
}

fn linspace(lo: f32, hi: f32, n: usize) -> Vec<f32> {
    (0..n)
        .map(|i| lo + (hi - lo) * i as f32 / (n - 1) as f32)
        .collect()
}

impl LidarModel {
    /// Velodyne VLP-16: 16 beams over +-15 degrees, 0.2 degree azimuth, 100 m.
    pub fn vlp16() -> Self {
        LidarModel {
            elevations_deg: linspace(-15.0, 15.0, 16),
            azimuth_steps: 1800,
            max_range: 100.0,
            range_noise: 0.03,
            dropout: 0.02,
        }
    }
    /// Velodyne HDL-32E: 32 beams from -30.67 to +10.67 degrees, 0.2 degree azimuth.
    pub fn hdl32() -> Self {
        LidarModel {
            elevations_deg: linspace(-30.67, 10.67, 32),
            azimuth_steps: 1800,
            max_range: 100.0,
            range_noise: 0.02,
            dropout: 0.02,
        }
    }
    /// Ouster OS1-64: 64 beams over +-22.5 degrees, 1024 columns, 120 m.
    pub fn os64() -> Self {
        LidarModel {
            elevations_deg: linspace(-22.5, 22.5, 64),
            azimuth_steps: 1024,
            max_range: 120.0,
            range_noise: 0.015,
            dropout: 0.01,
        }
    }
    /// A preset by name: `vlp16`, `hdl32`, `os64`.
    pub fn preset(name: &str) -> Option<Self> {
        match name {
            "vlp16" => Some(Self::vlp16()),
            "hdl32" => Some(Self::hdl32()),
            "os64" => Some(Self::os64()),
            _ => None,
        }
    }

    /// Rays per revolution.
    pub fn rays(&self) -> usize {
        self.elevations_deg.len() * self.azimuth_steps
    }
}

/// Azimuth bins used to narrow each ray's candidate shapes.
const BINS: usize = 720;

/// One revolution from a sensor at `origin` with rotation `rot` (row-major, sensor to
/// world): points in the sensor frame, noise drawn from `seed`.
pub fn scan(
    model: &LidarModel,
    shapes: &[Shape],
    origin: [f32; 3],
    rot: [[f32; 3]; 3],
    ground: bool,
    seed: u64,
) -> Vec<[f32; 3]> {
    let mut rng = SmallRng::seed_from_u64(seed);
    let bins = azimuth_bins(shapes, origin, model.max_range);
    let mut out = Vec::with_capacity(model.rays() / 2);
    let to_world = |v: [f32; 3]| -> [f32; 3] {
        std::array::from_fn(|r| rot[r][0] * v[0] + rot[r][1] * v[1] + rot[r][2] * v[2])
    };
    for a in 0..model.azimuth_steps {
        let az = a as f32 / model.azimuth_steps as f32 * std::f32::consts::TAU;
        let (sa, ca) = az.sin_cos();
        for &el in &model.elevations_deg {
            let (se, ce) = el.to_radians().sin_cos();
            let ds = [ce * ca, ce * sa, se];
            let dw = to_world(ds);
            let world_az = dw[1].atan2(dw[0]).rem_euclid(std::f32::consts::TAU);
            let bin = ((world_az / std::f32::consts::TAU * BINS as f32) as usize).min(BINS - 1);
            let mut best = if ground {
                hit_ground(origin, dw).unwrap_or(f32::INFINITY)
            } else {
                f32::INFINITY
            };
            for &i in &bins[bin] {
                if let Some(t) = shapes[i as usize].hit(origin, dw) {
                    best = best.min(t);
                }
            }
            // Uniform draws first, so the noise sequence is the same whether or not a ray hits.
            let (u1, u2, drop): (f32, f32, f32) = (rng.random(), rng.random(), rng.random());
            if !best.is_finite() || best > model.max_range || drop < model.dropout {
                continue;
            }
            // Box-Muller normal range noise.
            let n = (-2.0 * u1.max(1e-12).ln()).sqrt() * (std::f32::consts::TAU * u2).cos();
            let r = best + n * model.range_noise;
            if r > 0.1 {
                out.push(ds.map(|v| v * r));
            }
        }
    }
    out
}

/// For each azimuth bin around `origin`, the shapes within `max_range` that a ray in
/// that bin may hit (from their bounding boxes' angular extent).
fn azimuth_bins(shapes: &[Shape], origin: [f32; 3], max_range: f32) -> Vec<Vec<u32>> {
    let mut bins = vec![Vec::new(); BINS];
    let tau = std::f32::consts::TAU;
    for (i, s) in shapes.iter().enumerate() {
        let (lo, hi) = s.bounds();
        let nx = origin[0].clamp(lo[0], hi[0]);
        let ny = origin[1].clamp(lo[1], hi[1]);
        let dist = ((nx - origin[0]).powi(2) + (ny - origin[1]).powi(2)).sqrt();
        if dist > max_range {
            continue;
        }
        let inside =
            origin[0] >= lo[0] && origin[0] <= hi[0] && origin[1] >= lo[1] && origin[1] <= hi[1];
        if inside {
            bins.iter_mut().for_each(|b| b.push(i as u32));
            continue;
        }
        // Angular span of the four corners, taken around the direction to the centre.
        let cx = (lo[0] + hi[0]) / 2.0 - origin[0];
        let cy = (lo[1] + hi[1]) / 2.0 - origin[1];
        let mid = cy.atan2(cx);
        let (mut dmin, mut dmax) = (0.0f32, 0.0f32);
        for (x, y) in [
            (lo[0], lo[1]),
            (lo[0], hi[1]),
            (hi[0], lo[1]),
            (hi[0], hi[1]),
        ] {
            let a = (y - origin[1]).atan2(x - origin[0]) - mid;
            let a = (a + std::f32::consts::PI).rem_euclid(tau) - std::f32::consts::PI;
            dmin = dmin.min(a);
            dmax = dmax.max(a);
        }
        let first = ((mid + dmin).rem_euclid(tau) / tau * BINS as f32).floor() as isize - 1;
        let count = ((dmax - dmin) / tau * BINS as f32).ceil() as isize + 3;
        for k in first..first + count {
            bins[k.rem_euclid(BINS as isize) as usize].push(i as u32);
        }
    }
    bins
}

#[cfg(test)]
mod tests {
    use super::*;

    const IDENTITY: [[f32; 3]; 3] = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];

    #[test]
    fn a_wall_is_seen_at_its_distance() {
        let mut m = LidarModel::vlp16();
        m.range_noise = 0.0;
        m.dropout = 0.0;
        let wall = [Shape::Box {
            min: [10.0, -50.0, 0.0],
            max: [11.0, 50.0, 30.0],
        }];
        let pts = scan(&m, &wall, [0.0, 0.0, 1.5], IDENTITY, false, 1);
        assert!(!pts.is_empty());
        assert!(
            pts.iter().all(|p| (p[0] - 10.0).abs() < 1e-3),
            "every return on the wall face"
        );
        // The wall spans 157 degrees of azimuth; the lower beams pass under its base
        // (there is no ground here), so 30 % of all rays return.
        let frac = pts.len() as f32 / m.rays() as f32;
        assert!(frac > 0.29 && frac < 0.31, "{frac}");
    }

    #[test]
    fn binning_misses_nothing() {
        // Brute force over all shapes against the binned cast, on a cluttered scene.
        let mut m = LidarModel::vlp16();
        m.range_noise = 0.0;
        m.dropout = 0.0;
        m.azimuth_steps = 360;
        let shapes: Vec<Shape> = (0..40)
            .map(|i| {
                let a = i as f32 * 0.7;
                let r = 5.0 + i as f32;
                Shape::Cylinder {
                    center: [r * a.cos(), r * a.sin()],
                    radius: 0.3 + (i % 3) as f32,
                    z: [0.0, 4.0],
                }
            })
            .collect();
        let origin = [0.5, -0.3, 1.0];
        let got = scan(&m, &shapes, origin, IDENTITY, true, 3);
        let mut want = 0;
        for a in 0..m.azimuth_steps {
            let az = a as f32 / m.azimuth_steps as f32 * std::f32::consts::TAU;
            for &el in &m.elevations_deg {
                let d = [
                    el.to_radians().cos() * az.cos(),
                    el.to_radians().cos() * az.sin(),
                    el.to_radians().sin(),
                ];
                let best = shapes
                    .iter()
                    .filter_map(|s| s.hit(origin, d))
                    .chain(hit_ground(origin, d))
                    .fold(f32::INFINITY, f32::min);
                if best <= m.max_range {
                    want += 1;
                }
            }
        }
        assert_eq!(got.len(), want);
    }
}
