//! Folders of PCD files (any PCD 0.7 encoding: ascii, binary, binary_compressed; any field
//! set with `x`, `y`, `z`, optionally `intensity`) with poses either one file per scan
//! (`poses/<stem>.txt`, any format of [`crate::poses::read_single`]) or one file per
//! sequence (`poses.txt`, any format of [`crate::poses::read_sequence`], one line per
//! scan in order).
//!
//! Scans are looked for in `<dir>/clouds/` and then `<dir>/` itself.

use super::{ScanIter, list_files};
use crate::error::ReadError;
use crate::poses;
use crate::scan::{PosedScan, Scan};
use nalgebra::Isometry3;
use pcd_rs::{DynReader, Field};
use std::path::{Path, PathBuf};

fn first_f32(f: &Field) -> Option<f32> {
    Some(match f {
        Field::F32(v) => *v.first()?,
        Field::F64(v) => *v.first()? as f32,
        Field::I8(v) => *v.first()? as f32,
        Field::I16(v) => *v.first()? as f32,
        Field::I32(v) => *v.first()? as f32,
        Field::I64(v) => *v.first()? as f32,
        Field::U8(v) => *v.first()? as f32,
        Field::U16(v) => *v.first()? as f32,
        Field::U32(v) => *v.first()? as f32,
        Field::U64(v) => *v.first()? as f32,
    })
}

/// Reads one PCD file: x, y, z (and intensity where present); non-finite points are
/// dropped and counted.
pub fn read_pcd(path: &Path) -> Result<Scan, ReadError> {
    let bad = |reason: String| ReadError::Format {
        path: path.into(),
        reason,
    };
    let reader = DynReader::open(path).map_err(|e| bad(format!("not a readable PCD file: {e}")))?;
    let meta = reader.meta().clone();
    let index = |name: &str| meta.field_defs.fields.iter().position(|f| f.name == name);
    let (Some(ix), Some(iy), Some(iz)) = (index("x"), index("y"), index("z")) else {
        let names: Vec<&str> = meta
            .field_defs
            .fields
            .iter()
            .map(|f| f.name.as_str())
            .collect();
        return Err(bad(format!("fields {names:?} lack x, y or z")));
    };
    let ii = index("intensity");
    let mut points = Vec::with_capacity(meta.num_points as usize);
    let mut intensity = ii.map(|_| Vec::with_capacity(meta.num_points as usize));
    for (k, rec) in reader.enumerate() {
        let rec = rec.map_err(|e| bad(format!("point {k}: {e}")))?;
        let get = |i: usize| {
            rec.0
                .get(i)
                .and_then(first_f32)
                .ok_or_else(|| bad(format!("point {k}: missing field")))
        };
        points.push([get(ix)?, get(iy)?, get(iz)?]);
        if let (Some(i), Some(v)) = (ii, intensity.as_mut()) {
            v.push(get(i)?);
        }
    }
    if points.len() as u64 != meta.num_points {
        return Err(bad(format!(
            "header says {} points, file holds {}",
            meta.num_points,
            points.len()
        )));
    }
    let mut scan = Scan {
        points,
        intensity,
        ..Default::default()
    };
    scan.drop_non_finite();
    Ok(scan)
}

/// Opens a folder of PCD scans with their poses.
pub fn open(dir: &Path) -> Result<ScanIter, ReadError> {
    let clouds = if dir.join("clouds").is_dir() {
        dir.join("clouds")
    } else {
        dir.to_path_buf()
    };
    let scans = list_files(&clouds, "pcd")?;
    if scans.is_empty() {
        return Err(ReadError::Pairing {
            path: clouds,
            reason: "no .pcd files".into(),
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
            if !pose_file.is_file() {
                return Err(ReadError::Pairing {
                    path: s.clone(),
                    reason: format!("no pose: {} does not exist", pose_file.display()),
                });
            }
            v.push(poses::read_single(&pose_file)?.pose);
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
        |(i, (path, pose))| {
            let mut scan = read_pcd(&path)?;
            scan.timestamp = i as f64;
            Ok(PosedScan {
                scan,
                pose,
                source: path.display().to_string(),
            })
        },
    )))
}
