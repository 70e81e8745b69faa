//! The built-in LiDAR world (`flashmix simulate`): a seeded procedural world, a spinning
//! LiDAR cast exactly against it, and several traversals of the same route written as
//! ordinary KITTI-layout sequences, so everything downstream reads simulated and recorded
//! scans the same way.
//!
//! Traversals differ as real ones do: lateral offset in the lane, scan spacing (speed),
//! heading wobble, where the loop starts, which parked cars are there and where, the
//! moving objects, and the sensor noise.

pub mod geometry;
pub mod lidar;
pub mod settings;
pub mod world;

use crate::io::error::ReadError;
use crate::io::poses::write_kitti_line;
use indicatif::ProgressBar;
use lidar::LidarModel;
use nalgebra::{Isometry3, Rotation3, Translation3, UnitQuaternion, Vector3};
use rayon::prelude::*;
use std::path::{Path, PathBuf};
use world::{World, WorldKind};

/// What to simulate.
#[derive(Clone, Debug)]
pub struct SimConfig {
    /// Outdoor town or indoor room.
    pub kind: WorldKind,
    /// Seed of the static world.
    pub seed: u64,
    /// Number of traversals of the route.
    pub traversals: usize,
    /// Mean distance between scans (metres).
    pub spacing: f32,
    /// At most this many scans per traversal (the route is cut short), if set.
    pub max_scans: Option<usize>,
    /// The sensor.
    pub lidar: LidarModel,
}

impl SimConfig {
    /// The default outdoor world: 3 traversals of a ~900 m loop, a scan every 0.9 m
    /// (about 3000 scans), HDL-32.
    pub fn outdoor() -> Self {
        SimConfig {
            kind: WorldKind::Outdoor,
            seed: 1,
            traversals: 3,
            spacing: 0.9,
            max_scans: None,
            lidar: LidarModel::hdl32(),
        }
    }
    /// The indoor room: 3 traversals of an ~11 m loop, a scan every 2 cm, VLP-16 capped
    /// at 20 m.
    pub fn indoor() -> Self {
        let mut lidar = LidarModel::vlp16();
        lidar.max_range = 20.0;
        lidar.range_noise = 0.01;
        SimConfig {
            kind: WorldKind::Indoor,
            seed: 1,
            traversals: 3,
            spacing: 0.02,
            max_scans: None,
            lidar,
        }
    }
}

/// How one traversal departs from the route.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Traversal {
    /// Seed of parked cars, moving objects and noise.
    pub seed: u64,
    /// Constant lateral offset (metres, left positive).
    pub lateral: f32,
    /// Amplitude of a slow lateral weave (metres).
    pub weave: f32,
    /// Heading wobble amplitude (degrees).
    pub wobble_deg: f32,
    /// Scan spacing (metres).
    pub spacing: f32,
    /// Arc length where the traversal starts.
    pub start: f32,
    /// Speed (m/s), for timestamps and moving objects.
    pub speed: f32,
}

impl Traversal {
    /// The `k`-th traversal of `cfg`'s world.
    pub fn nth(cfg: &SimConfig, world: &World, k: usize) -> Traversal {
        use rand::{Rng, SeedableRng};
        let mut rng = rand::rngs::SmallRng::seed_from_u64(
            cfg.seed.wrapping_mul(1000).wrapping_add(k as u64 + 1),
        );
        let scale = match cfg.kind {
            WorldKind::Outdoor => 1.0,
            WorldKind::Indoor => 0.15,
        };
        Traversal {
            seed: rng.random(),
            lateral: rng.random_range(-1.0..1.0) * scale,
            weave: rng.random_range(0.1..0.5) * scale,
            wobble_deg: rng.random_range(0.5..3.0),
            spacing: cfg.spacing * rng.random_range(0.85..1.15),
            start: rng.random_range(0.0..world.route_length()),
            speed: match cfg.kind {
                WorldKind::Outdoor => rng.random_range(6.0..12.0),
                WorldKind::Indoor => rng.random_range(0.3..0.6),
            },
        }
    }

    /// Number of scans in one lap (or `max`).
    pub fn scans(&self, world: &World, max: Option<usize>) -> usize {
        let lap = (world.route_length() / self.spacing) as usize;
        max.map_or(lap, |m| m.min(lap))
    }

    /// Time (s) and sensor-to-world pose of scan `i`.
    pub fn pose(&self, world: &World, i: usize) -> (f64, Isometry3<f64>) {
        let d = i as f32 * self.spacing;
        let (p, dir) = world.point_at(self.start + d);
        let scale = world.route_length();
        let weave = self.weave * (std::f32::consts::TAU * d / (scale / 7.0).max(1.0)).sin();
        let off = self.lateral + weave;
        let pos = [p[0] - dir[1] * off, p[1] + dir[0] * off];
        let wobble = self.wobble_deg.to_radians()
            * (std::f32::consts::TAU * d / (scale / 11.0).max(0.5)).sin();
        let yaw = dir[1].atan2(dir[0]) + wobble;
        let pitch = 0.01 * (d * 0.37).sin();
        let roll = 0.01 * (d * 0.23).cos();
        let rot = Rotation3::from_euler_angles(roll as f64, pitch as f64, yaw as f64);
        let z = world.sensor_height + 0.03 * (d * 1.3).sin();
        let iso = Isometry3::from_parts(
            Translation3::new(pos[0] as f64, pos[1] as f64, z as f64),
            UnitQuaternion::from_rotation_matrix(&rot),
        );
        ((d / self.speed) as f64, iso)
    }
}

/// What a simulation wrote.
#[derive(Clone, Debug, PartialEq)]
pub struct SimSummary {
    /// One KITTI-layout folder per traversal.
    pub sequences: Vec<PathBuf>,
    /// Scans written in all.
    pub scans: usize,
    /// Points written in all.
    pub points: usize,
}

/// Casts one scan of traversal `trav` and returns its points in the sensor frame.
pub fn cast(cfg: &SimConfig, world: &World, trav: &Traversal, i: usize) -> Vec<[f32; 3]> {
    let (t, pose) = trav.pose(world, i);
    let shapes = world.shapes_at(trav.seed, t as f32);
    let r = pose.rotation.to_rotation_matrix();
    let m = r.matrix();
    let rot: [[f32; 3]; 3] = std::array::from_fn(|a| std::array::from_fn(|b| m[(a, b)] as f32));
    let o: Vector3<f64> = pose.translation.vector;
    lidar::scan(
        &cfg.lidar,
        &shapes,
        [o.x as f32, o.y as f32, o.z as f32],
        rot,
        true,
        trav.seed ^ (i as u64).wrapping_mul(0x2545_F491_4F6C_DD1D),
    )
}

/// Simulates every traversal into `out/<world>-<k>/` (KITTI layout: `velodyne/*.bin`,
/// `poses.txt`, `times.txt`, `calib.txt`), casting scans in parallel. `poses.txt` is
/// written last, atomically: a folder without it is an interrupted simulation. What an
/// earlier, larger simulation left in `out` goes: scans past this traversal's last and
/// the folders of traversals past the last, so that the folder holds this world only.
pub fn simulate(
    cfg: &SimConfig,
    out: &Path,
    progress: &ProgressBar,
) -> Result<SimSummary, ReadError> {
    let world = World::new(cfg.kind, cfg.seed);
    let travs: Vec<Traversal> = (0..cfg.traversals)
        .map(|k| Traversal::nth(cfg, &world, k))
        .collect();
    let total: usize = travs.iter().map(|t| t.scans(&world, cfg.max_scans)).sum();
    progress.set_length(total as u64);
    let name = match cfg.kind {
        WorldKind::Outdoor => "outdoor",
        WorldKind::Indoor => "indoor",
    };
    let mut summary = SimSummary {
        sequences: Vec::new(),
        scans: 0,
        points: 0,
    };
    for (k, trav) in travs.iter().enumerate() {
        let dir = out.join(format!("{name}-{k}"));
        let velo = dir.join("velodyne");
        std::fs::create_dir_all(&velo).map_err(|e| ReadError::io(&velo, e))?;
        let n = trav.scans(&world, cfg.max_scans);
        let points: Result<Vec<usize>, ReadError> = (0..n)
            .into_par_iter()
            .map(|i| {
                let pts = cast(cfg, &world, trav, i);
                let scan = crate::io::scan::Scan {
                    points: pts,
                    ..Default::default()
                };
                crate::io::read::kitti::write_bin(&velo.join(format!("{i:06}.bin")), &scan)?;
                progress.inc(1);
                Ok(scan.points.len())
            })
            .collect();
        summary.points += points?.iter().sum::<usize>();
        remove_scans_from(&velo, n)?;
        let (mut poses, mut times) = (String::new(), String::new());
        for i in 0..n {
            let (t, pose) = trav.pose(&world, i);
            poses.push_str(&write_kitti_line(&pose));
            poses.push('\n');
            times.push_str(&format!("{t:.6}\n"));
        }
        write_atomic(&dir.join("calib.txt"), "Tr: 1 0 0 0 0 1 0 0 0 0 1 0\n")?;
        write_atomic(&dir.join("times.txt"), &times)?;
        write_atomic(&dir.join("poses.txt"), &poses)?;
        summary.scans += n;
        summary.sequences.push(dir);
    }
    for k in cfg.traversals.. {
        let dir = out.join(format!("{name}-{k}"));
        if !(dir.join("velodyne").is_dir() && dir.join("poses.txt").is_file()) {
            break;
        }
        std::fs::remove_dir_all(&dir).map_err(|e| ReadError::io(&dir, e))?;
    }
    progress.finish_and_clear();
    Ok(summary)
}

/// Removes the scans `NNNNNN.bin` numbered `n` or more from `velo`.
fn remove_scans_from(velo: &Path, n: usize) -> Result<(), ReadError> {
    for e in std::fs::read_dir(velo).map_err(|e| ReadError::io(velo, e))? {
        let path = e.map_err(|e| ReadError::io(velo, e))?.path();
        let index = path
            .file_name()
            .and_then(|f| f.to_str())
            .and_then(|f| f.strip_suffix(".bin"))
            .filter(|i| i.len() == 6)
            .and_then(|i| i.parse::<usize>().ok());
        if index.is_some_and(|i| i >= n) {
            std::fs::remove_file(&path).map_err(|e| ReadError::io(&path, e))?;
        }
    }
    Ok(())
}

/// Writes `text` to `path` atomically (see [`crate::io::atomic`]).
pub fn write_atomic(path: &Path, text: &str) -> Result<(), ReadError> {
    crate::io::atomic::write(path, text.as_bytes()).map_err(|e| ReadError::io(path, e))
}
