//! Scans named by their timestamp, paired with a pose trajectory by interpolation: the
//! shape shared by Oxford Radar RobotCar, Mulran and NCLT.

use super::binary::{self, BinLayout};
use super::{ScanIter, list_files};
use crate::io::error::ReadError;
use crate::io::poses::Trajectory;
use crate::io::scan::PosedScan;
use std::path::{Path, PathBuf};

/// Largest gap (seconds) between two trajectory poses that a scan time may fall into.
pub const MAX_POSE_GAP_S: f64 = 1.0;

/// Opens `dir`'s `.bin` scans (file stem = integer timestamp, `ticks_per_s` per second)
/// decoded in `layout`, each posed by `trajectory` at its time. A scan outside the
/// trajectory, or in a gap of more than [`MAX_POSE_GAP_S`], is a
/// [`ReadError::Pairing`] naming it: scans are never silently paired with a far pose.
pub fn open(
    dir: &Path,
    layout: BinLayout,
    ticks_per_s: f64,
    trajectory: Trajectory,
    pose_file: &Path,
) -> Result<ScanIter, ReadError> {
    let files = list_files(dir, "bin")?;
    if files.is_empty() {
        return Err(ReadError::Pairing {
            path: dir.into(),
            reason: "no .bin scans".into(),
        });
    }
    let mut items: Vec<(PathBuf, f64)> = Vec::with_capacity(files.len());
    for f in files {
        let stem = f.file_stem().and_then(|s| s.to_str()).unwrap_or_default();
        let Ok(ticks) = stem.parse::<u64>() else {
            return Err(ReadError::Pairing {
                path: f.clone(),
                reason: format!("file name '{stem}' is not a timestamp"),
            });
        };
        items.push((f, ticks as f64 / ticks_per_s));
    }
    let pose_file = pose_file.to_path_buf();
    Ok(Box::new(items.into_iter().map(move |(path, t)| {
        let pose = trajectory
            .at(t, MAX_POSE_GAP_S)
            .map_err(|e| ReadError::Pairing {
                path: path.clone(),
                reason: format!("{e} (in {})", pose_file.display()),
            })?;
        let mut scan = binary::read(&path, layout)?;
        scan.timestamp = t;
        Ok(PosedScan {
            scan,
            pose,
            source: path.display().to_string(),
        })
    })))
}

/// Parses a CSV of poses, one per line, with `parse(fields) -> (time_s, pose)`; `header`
/// lines are skipped. Errors name the line.
pub fn read_csv(
    path: &Path,
    header: usize,
    parse: impl Fn(&[f64]) -> Result<Option<(f64, nalgebra::Isometry3<f64>)>, String>,
) -> Result<Trajectory, ReadError> {
    let text = crate::io::files::read_input_text(path, "a pose or time file")
        .map_err(|e| ReadError::io(path, e))?;
    parse_csv(&text, path, header, parse)
}

/// [`read_csv`] on text already read from `path` (named in errors).
pub fn parse_csv(
    text: &str,
    path: &Path,
    header: usize,
    parse: impl Fn(&[f64]) -> Result<Option<(f64, nalgebra::Isometry3<f64>)>, String>,
) -> Result<Trajectory, ReadError> {
    let mut entries = Vec::new();
    for (i, line) in text.lines().enumerate().skip(header) {
        if line.trim().is_empty() {
            continue;
        }
        let bad = |reason: String| ReadError::Pose {
            path: path.into(),
            line: i + 1,
            reason,
        };
        let nums: Vec<f64> = line
            .split(',')
            .map(|s| crate::io::words::number(s.trim()).map_err(bad))
            .collect::<Result<_, _>>()?;
        if let Some(e) = parse(&nums).map_err(bad)? {
            entries.push(e);
        }
    }
    Trajectory::new(entries).map_err(|e| ReadError::Pose {
        path: path.into(),
        line: 0,
        reason: e.to_string(),
    })
}
