//! PLY files (ascii, binary little- and big-endian), read with `ply-rs-bw`: the `vertex`
//! element's `x`, `y`, `z` of any scalar type, and `intensity` where present.

use super::ScanIter;
use crate::error::ReadError;
use crate::scan::Scan;
use ply_rs_bw::parser::Parser;
use ply_rs_bw::ply::{DefaultElement, Property};
use std::path::Path;

fn scalar(p: &Property) -> Option<f32> {
    Some(match *p {
        Property::Char(v) => v as f32,
        Property::UChar(v) => v as f32,
        Property::Short(v) => v as f32,
        Property::UShort(v) => v as f32,
        Property::Int(v) => v as f32,
        Property::UInt(v) => v as f32,
        Property::Float(v) => v,
        Property::Double(v) => v as f32,
        _ => return None,
    })
}

/// Reads one PLY file; non-finite points are dropped and counted.
pub fn read_ply(path: &Path) -> Result<Scan, ReadError> {
    let bad = |reason: String| ReadError::Format {
        path: path.into(),
        reason,
    };
    let f = std::fs::File::open(path).map_err(|e| ReadError::io(path, e))?;
    let mut r = std::io::BufReader::new(f);
    let ply = Parser::<DefaultElement>::new()
        .read_ply(&mut r)
        .map_err(|e| bad(format!("not a readable PLY file: {e}")))?;
    let verts = ply
        .payload
        .get("vertex")
        .ok_or_else(|| bad("no 'vertex' element".into()))?;
    let declared = ply.header.elements.get("vertex").map_or(0, |e| e.count);
    if verts.len() != declared {
        return Err(bad(format!(
            "header says {declared} vertices, file holds {}",
            verts.len()
        )));
    }
    let has_intensity = verts.first().is_some_and(|v| v.contains_key("intensity"));
    let mut points = Vec::with_capacity(verts.len());
    let mut intensity = has_intensity.then(|| Vec::with_capacity(verts.len()));
    for (k, v) in verts.iter().enumerate() {
        let get = |name: &str| {
            v.get(name)
                .and_then(scalar)
                .ok_or_else(|| bad(format!("vertex {k} lacks a scalar '{name}'")))
        };
        points.push([get("x")?, get("y")?, get("z")?]);
        if let Some(i) = intensity.as_mut() {
            i.push(get("intensity")?);
        }
    }
    let scan = Scan::from_points(points, intensity);
    Ok(scan)
}

/// Opens a folder of PLY scans with their poses (see [`super::folder`]).
pub fn open(dir: &Path) -> Result<ScanIter, ReadError> {
    super::folder::open(dir, "ply", read_ply)
}
