//! PCD files (any PCD 0.7 encoding: ascii, binary, binary_compressed; any field set with
//! `x`, `y`, `z`, optionally `intensity`), read with `pcd-rs`.

use super::ScanIter;
use crate::error::ReadError;
use crate::scan::Scan;
use pcd_rs::{DynReader, Field};
use std::path::Path;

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
    let scan = Scan::from_points(points, intensity);
    Ok(scan)
}

/// Opens a folder of PCD scans with their poses (see [`super::folder`]).
pub fn open(dir: &Path) -> Result<ScanIter, ReadError> {
    super::folder::open(dir, "pcd", read_pcd)
}
