//! KITTI odometry layout: `velodyne/NNNNNN.bin` (float32 x, y, z, intensity per point),
//! `poses.txt` (one 3x4 camera pose per scan), `calib.txt` (`Tr:` the velodyne-to-camera
//! transform) and optionally `times.txt` (seconds per scan).
//!
//! LiDAR poses are `Tr⁻¹ · P · Tr`: the camera poses expressed for the LiDAR, in the
//! frame of the first scan's LiDAR. Without `calib.txt`, `Tr` is the identity (poses
//! already belong to the LiDAR, as `flashmix simulate` writes them).

use super::binary::{self, BinLayout};
use super::{ScanIter, list_files};
use crate::error::ReadError;
use crate::poses::{self, from_matrix_numbers};
use crate::scan::{PosedScan, Scan};
use nalgebra::Isometry3;
use std::path::{Path, PathBuf};

/// Reads one KITTI `.bin` scan; a length that is not a multiple of 16 bytes is
/// [`ReadError::Truncated`]. Non-finite points are dropped and counted.
pub fn read_bin(path: &Path) -> Result<Scan, ReadError> {
    binary::read(path, BinLayout::XyziInterleaved)
}

/// Writes a KITTI `.bin` (x, y, z, intensity; intensity 0 where absent).
pub fn write_bin(path: &Path, scan: &Scan) -> Result<(), ReadError> {
    std::fs::write(path, binary::encode(scan, BinLayout::XyziInterleaved))
        .map_err(|e| ReadError::io(path, e))
}

/// The `Tr` of a KITTI `calib.txt`.
pub fn read_calib(path: &Path) -> Result<Isometry3<f64>, ReadError> {
    let text = std::fs::read_to_string(path).map_err(|e| ReadError::io(path, e))?;
    for (i, line) in text.lines().enumerate() {
        if let Some(rest) = line.trim().strip_prefix("Tr:") {
            let nums: Result<Vec<f64>, _> = rest.split_whitespace().map(str::parse).collect();
            let bad = |reason: String| ReadError::Pose {
                path: path.into(),
                line: i + 1,
                reason,
            };
            let nums = nums.map_err(|_| bad("Tr: has a value that is not a number".into()))?;
            return from_matrix_numbers(&nums).map_err(bad);
        }
    }
    Err(ReadError::Format {
        path: path.into(),
        reason: "no 'Tr:' line".into(),
    })
}

/// Opens a KITTI sequence folder.
pub fn open(dir: &Path) -> Result<ScanIter, ReadError> {
    let scans = list_files(&dir.join("velodyne"), "bin")?;
    let pose_path = dir.join("poses.txt");
    if !crate::files::present(&pose_path) {
        return Err(ReadError::Pairing {
            path: pose_path,
            reason: "no poses.txt: every scan needs a pose".into(),
        });
    }
    let cam = poses::read_sequence(&pose_path)?;
    if cam.len() != scans.len() {
        return Err(ReadError::Pairing {
            path: pose_path,
            reason: format!("{} poses for {} scans in velodyne/", cam.len(), scans.len()),
        });
    }
    let calib = dir.join("calib.txt");
    let tr = if crate::files::present(&calib) {
        read_calib(&calib)?
    } else {
        Isometry3::identity()
    };
    let times = read_times(&dir.join("times.txt"), scans.len())?;
    let tr_inv = tr.inverse();
    let items: Vec<(PathBuf, Isometry3<f64>, f64)> = scans
        .into_iter()
        .zip(cam)
        .enumerate()
        .map(|(i, (p, c))| {
            (
                p,
                tr_inv * c.pose * tr,
                times.as_ref().map_or(i as f64, |t| t[i]),
            )
        })
        .collect();
    Ok(Box::new(items.into_iter().map(|(path, pose, t)| {
        let mut scan = read_bin(&path)?;
        scan.timestamp = t;
        Ok(PosedScan {
            scan,
            pose,
            source: path.display().to_string(),
        })
    })))
}

/// `times.txt`, if present: one time per scan, increasing.
fn read_times(path: &Path, n: usize) -> Result<Option<Vec<f64>>, ReadError> {
    if !crate::files::present(path) {
        return Ok(None);
    }
    let text = std::fs::read_to_string(path).map_err(|e| ReadError::io(path, e))?;
    let mut out = Vec::with_capacity(n);
    for (i, l) in text
        .lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
    {
        let bad = |reason: String| ReadError::Pose {
            path: path.into(),
            line: i + 1,
            reason,
        };
        let t = super::finite_number(l.trim()).map_err(|e| bad(format!("{e} (a time)")))?;
        if out.last().is_some_and(|&p| t < p) {
            return Err(bad(format!(
                "time {t} is before the previous one: timestamps must not decrease"
            )));
        }
        out.push(t);
    }
    if out.len() != n {
        return Err(ReadError::Pairing {
            path: path.into(),
            reason: format!("{} times for {n} scans", out.len()),
        });
    }
    Ok(Some(out))
}
