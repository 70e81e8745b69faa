//! The public benchmark layouts FlashMix is evaluated on, read as their publishers
//! document them. Each function opens one sequence folder as downloaded.
//!
//! | dataset | scans | poses |
//! |---|---|---|
//! | Oxford Radar RobotCar | `velodyne_left/<µs>.bin`, planar f32 x, y, z, i | `gps/ins.csv`: northing, easting, down, roll, pitch, yaw (by column name), µs |
//! | Mulran | `sensor_data/Ouster/<ns>.bin`, f32 x, y, z, i | `global_pose.csv`: ns, then the top 3x4 of the pose, row-major |
//! | NCLT | `velodyne_sync/<µs>.bin`, packed u16 (see [`BinLayout::Nclt`]) | `groundtruth_*.csv`: µs, x, y, z, roll, pitch, yaw (NaN rows skipped) |
//! | vReLoc | `seq-XX/frame-NNNNNN.bin`, planar f32 (all x, all y, all z, all i), as the reference reads them | `frame-NNNNNN.pose.txt`: 4x4 |
//!
//! Poses are those of the dataset's pose source at the scan time (INS or ground truth).
//! Oxford's are the LiDAR's where the dataset SDK's `extrinsics/` folder lies in the
//! sequence folder or beside it ([`oxford_extrinsic`]), as the authors' code takes them;
//! elsewhere the LiDAR-to-pose-source extrinsic is not applied (a fixed offset, the same
//! in training and test).

use super::binary::{self, BinLayout};
use super::timed::{self, parse_csv, read_csv};
use super::{ScanIter, list_files};
use crate::io::error::ReadError;
use crate::io::poses::{self, from_matrix_numbers};
use crate::io::scan::PosedScan;
use nalgebra::{Isometry3, Translation3, UnitQuaternion};
use std::path::Path;

fn euler_pose(x: f64, y: f64, z: f64, roll: f64, pitch: f64, yaw: f64) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(x, y, z),
        UnitQuaternion::from_euler_angles(roll, pitch, yaw),
    )
}

/// Oxford Radar RobotCar: `velodyne_left` (or `velodyne_right`) with `gps/ins.csv`.
pub fn oxford(dir: &Path, lidar: &str) -> Result<ScanIter, ReadError> {
    let ins = dir.join("gps/ins.csv");
    let text = crate::io::files::read_input_text(&ins, "a sensor file")
        .map_err(|e| ReadError::io(&ins, e))?;
    let header: Vec<&str> = text
        .lines()
        .next()
        .unwrap_or_default()
        .split(',')
        .map(str::trim)
        .collect();
    let col = |name: &str| {
        header
            .iter()
            .position(|h| *h == name)
            .ok_or_else(|| ReadError::Pose {
                path: ins.clone(),
                line: 1,
                reason: format!("no '{name}' column in {header:?}"),
            })
    };
    let idx = [
        col("timestamp")?,
        col("northing")?,
        col("easting")?,
        col("down")?,
        col("roll")?,
        col("pitch")?,
        col("yaw")?,
    ];
    // Non-numeric columns (ins_status, utm_zone) are blanked before parsing.
    let numeric: String = text
        .lines()
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            idx.iter()
                .map(|&i| f.get(i).copied().unwrap_or(""))
                .collect::<Vec<_>>()
                .join(",")
        })
        .collect::<Vec<_>>()
        .join("\n");
    let traj = parse_csv(&numeric, &ins, 1, |v| {
        if v.len() != 7 {
            return Err(format!("expected 7 fields, found {}", v.len()));
        }
        all_finite(v)?;
        Ok(Some((
            v[0] / 1e6,
            euler_pose(v[1], v[2], v[3], v[4], v[5], v[6]),
        )))
    })?;
    let scans = timed::open(&dir.join(lidar), BinLayout::XyziPlanar, 1e6, traj, &ins)?;
    Ok(match oxford_extrinsic(dir, lidar)? {
        None => scans,
        Some(ins_lidar) => Box::new(scans.map(move |r| {
            r.map(|mut s| {
                s.pose *= ins_lidar;
                s
            })
        })),
    })
}

/// The LiDAR in the INS frame, from the Oxford SDK's `extrinsics/ins.txt` and
/// `extrinsics/<lidar>.txt` (each one line `x y z roll pitch yaw`: the sensor in the
/// stereo camera's frame), found in `dir` or its parent folder: `inv(T_ins) T_lidar`.
/// `None` where neither folder holds both files.
pub fn oxford_extrinsic(dir: &Path, lidar: &str) -> Result<Option<Isometry3<f64>>, ReadError> {
    let read = |path: &Path| -> Result<Isometry3<f64>, ReadError> {
        let text = crate::io::files::read_input_text(path, "a pose or time file")
            .map_err(|e| ReadError::io(path, e))?;
        let v: Vec<f64> = text
            .split_whitespace()
            .map(str::parse)
            .collect::<Result<_, _>>()
            .map_err(|_| ReadError::Pose {
                path: path.into(),
                line: 1,
                reason: "not six numbers (x y z roll pitch yaw)".into(),
            })?;
        if v.len() != 6 || all_finite(&v).is_err() {
            return Err(ReadError::Pose {
                path: path.into(),
                line: 1,
                reason: format!(
                    "expected six finite numbers (x y z roll pitch yaw), found {}",
                    v.len()
                ),
            });
        }
        Ok(euler_pose(v[0], v[1], v[2], v[3], v[4], v[5]))
    };
    for at in [Some(dir), dir.parent()].into_iter().flatten() {
        let ext = at.join("extrinsics");
        let (ins, sensor) = (ext.join("ins.txt"), ext.join(format!("{lidar}.txt")));
        if ins.is_file() && sensor.is_file() {
            return Ok(Some(read(&ins)?.inverse() * read(&sensor)?));
        }
    }
    Ok(None)
}

/// That every field of a row is a finite number (NCLT's reader skips such rows instead).
fn all_finite(v: &[f64]) -> Result<(), String> {
    match v.iter().position(|x| !x.is_finite()) {
        Some(k) => Err(format!("field {} is not a finite number", k + 1)),
        None => Ok(()),
    }
}

/// Mulran: `sensor_data/Ouster` with `global_pose.csv`.
pub fn mulran(dir: &Path) -> Result<ScanIter, ReadError> {
    let gp = dir.join("global_pose.csv");
    let traj = read_csv(&gp, 0, |v| {
        if v.len() != 13 {
            return Err(format!(
                "expected a time and 12 numbers, found {} fields",
                v.len()
            ));
        }
        all_finite(v)?;
        Ok(Some((v[0] / 1e9, from_matrix_numbers(&v[1..])?)))
    })?;
    timed::open(
        &dir.join("sensor_data/Ouster"),
        BinLayout::XyziInterleaved,
        1e9,
        traj,
        &gp,
    )
}

/// NCLT: `velodyne_sync` with the first `groundtruth*.csv` in the folder.
pub fn nclt(dir: &Path) -> Result<ScanIter, ReadError> {
    let gt = list_files(dir, "csv")?
        .into_iter()
        .find(|p| {
            p.file_name()
                .and_then(|n| n.to_str())
                .is_some_and(|n| n.starts_with("groundtruth"))
        })
        .ok_or_else(|| ReadError::Pairing {
            path: dir.into(),
            reason: "no groundtruth*.csv".into(),
        })?;
    let traj = read_csv(&gt, 0, |v| {
        if v.len() != 7 {
            return Err(format!(
                "expected utime, x, y, z, roll, pitch, yaw; found {} fields",
                v.len()
            ));
        }
        if v.iter().any(|x| !x.is_finite()) {
            return Ok(None);
        }
        Ok(Some((
            v[0] / 1e6,
            euler_pose(v[1], v[2], v[3], v[4], v[5], v[6]),
        )))
    })?;
    timed::open(&dir.join("velodyne_sync"), BinLayout::Nclt, 1e6, traj, &gt)
}

/// vReLoc: one `seq-XX` folder of `frame-NNNNNN.bin` scans and `frame-NNNNNN.pose.txt`.
pub fn vreloc(seq: &Path) -> Result<ScanIter, ReadError> {
    let scans = list_files(seq, "bin")?;
    if scans.is_empty() {
        return Err(ReadError::Pairing {
            path: seq.into(),
            reason: "no frame-*.bin scans".into(),
        });
    }
    let mut items = Vec::with_capacity(scans.len());
    for s in scans {
        let stem = s
            .file_stem()
            .and_then(|x| x.to_str())
            .unwrap_or_default()
            .to_string();
        let pose_file = seq.join(format!("{stem}.pose.txt"));
        if let Some(why) = crate::io::files::missing(&pose_file) {
            return Err(ReadError::Pairing {
                path: s,
                reason: format!("no pose: {} {why}", pose_file.display()),
            });
        }
        items.push((s, poses::read_single(&pose_file)?.pose));
    }
    Ok(Box::new(items.into_iter().enumerate().map(
        |(i, (path, pose))| {
            // The reference reads these files as `reshape((4, -1))`: planar.
            let mut scan = binary::read(&path, BinLayout::XyziPlanar)?;
            scan.timestamp = i as f64;
            Ok(PosedScan {
                scan,
                pose,
                source: path.display().to_string(),
            })
        },
    )))
}
