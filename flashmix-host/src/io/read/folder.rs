//! Folders of point-cloud files (PCD or PLY) with poses either one file per scan
//! (`poses/<stem>.txt`, any format of [`crate::io::poses::read_single`]) or one file per
//! sequence (`poses.txt`, any format of [`crate::io::poses::read_sequence`], one line per
//! scan in order).
//!
//! Scans are looked for in `<dir>/clouds/` and then `<dir>/` itself.

use super::{ScanIter, list_files};
use crate::io::error::ReadError;
use crate::io::poses;
use crate::io::scan::{PosedScan, Scan};
use nalgebra::Isometry3;
use std::path::{Path, PathBuf};

/// Opens a folder of `.ext` scans read by `read`, with their poses.
pub fn open(
    dir: &Path,
    ext: &str,
    read: fn(&Path) -> Result<Scan, ReadError>,
) -> Result<ScanIter, ReadError> {
    let clouds = if dir.join("clouds").is_dir() {
        dir.join("clouds")
    } else {
        dir.to_path_buf()
    };
    let scans = list_files(&clouds, ext)?;
    if scans.is_empty() {
        return Err(ReadError::Pairing {
            path: clouds,
            reason: format!("no .{ext} files"),
        });
    }
    let seq = dir.join("poses.txt");
    let per_scan = dir.join("poses");
    let poses: Vec<Isometry3<f64>> = if seq.is_file() {
        let p = poses::read_sequence(&seq)?;
        if p.len() != scans.len() {
            return Err(ReadError::Pairing {
                path: seq,
                reason: format!("{} poses for {} scans", p.len(), scans.len()),
            });
        }
        p.into_iter().map(|s| s.pose).collect()
    } else if per_scan.is_dir() {
        let mut v = Vec::with_capacity(scans.len());
        for s in &scans {
            let stem = s.file_stem().unwrap_or_default();
            let pose_file = per_scan.join(stem).with_extension("txt");
            if let Some(why) = crate::io::files::missing(&pose_file) {
                return Err(ReadError::Pairing {
                    path: s.clone(),
                    reason: format!("no pose: {} {why}", pose_file.display()),
                });
            }
            v.push(poses::read_single(&pose_file)?.pose);
        }
        // A pose file without its scan means a scan went missing (deleted, or never
        // copied): the recording is not what the poses describe.
        let stems: std::collections::HashSet<_> =
            scans.iter().filter_map(|s| s.file_stem()).collect();
        if let Some(orphan) = list_files(&per_scan, "txt")?
            .into_iter()
            .find(|p| p.file_stem().is_some_and(|st| !stems.contains(st)))
        {
            return Err(ReadError::Pairing {
                path: orphan.clone(),
                reason: format!(
                    "a pose without its scan: {} has no {}.{ext}",
                    clouds.display(),
                    orphan.file_stem().unwrap_or_default().to_string_lossy()
                ),
            });
        }
        v
    } else {
        return Err(ReadError::Pairing {
            path: dir.into(),
            reason: "no poses.txt and no poses/ folder: every scan needs a pose".into(),
        });
    };
    let items: Vec<(PathBuf, Isometry3<f64>)> = scans.into_iter().zip(poses).collect();
    Ok(Box::new(items.into_iter().enumerate().map(
        move |(i, (path, pose))| {
            let mut scan = read(&path)?;
            scan.timestamp = i as f64;
            Ok(PosedScan {
                scan,
                pose,
                source: path.display().to_string(),
            })
        },
    )))
}
