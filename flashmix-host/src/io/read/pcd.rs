//! PCD files (any PCD 0.7 encoding: ascii, binary, binary_compressed; any field set with
//! `x`, `y`, `z`, optionally `intensity`), read with `pcd-rs`.

use super::ScanIter;
use crate::io::error::ReadError;
use crate::io::scan::Scan;
use pcd_rs::{DynReader, Field};
use std::io::{BufRead, Read};
use std::path::Path;

/// Longest header read before its `DATA` line (a PCD header is a dozen short lines).
const MAX_HEADER_BYTES: u64 = 64 * 1024;
/// Most points reserved up front; a larger scan grows as it is read, so a header cannot
/// make the reader allocate what the file does not hold.
const MAX_RESERVE: usize = 1 << 20;

/// What the header declares about the data section.
struct Layout {
    points: u64,
    record_bytes: u64,
    data: String,
    /// Offset of the data section.
    data_at: u64,
}

/// Reads the header from `r` (the file's start) up to and including its `DATA` line.
fn header_layout(r: &mut impl BufRead) -> Result<Layout, String> {
    let mut r = r.take(MAX_HEADER_BYTES);
    let (mut points, mut sizes, mut counts, mut at) = (None, Vec::new(), Vec::new(), 0u64);
    let mut line = Vec::new();
    loop {
        line.clear();
        let n = r
            .read_until(b'\n', &mut line)
            .map_err(|e| format!("reading the header: {e}"))?;
        if n == 0 {
            return Err(format!(
                "no DATA line in the first {MAX_HEADER_BYTES} bytes (not a PCD file?)"
            ));
        }
        at += n as u64;
        let text = String::from_utf8_lossy(&line);
        let mut words = text.split_whitespace();
        let (Some(key), rest) = (words.next(), words) else {
            continue;
        };
        let numbers = |rest: std::str::SplitWhitespace<'_>| -> Result<Vec<u64>, String> {
            rest.map(|w| {
                w.parse::<u64>().map_err(|_| {
                    format!("{key} holds '{}', not a count", crate::io::words::quote(w))
                })
            })
            .collect()
        };
        match key {
            "POINTS" => points = numbers(rest)?.first().copied(),
            "SIZE" => sizes = numbers(rest)?,
            "COUNT" => counts = numbers(rest)?,
            "DATA" => {
                let data = rest.collect::<Vec<_>>().join(" ");
                let points = points.ok_or("the header has no POINTS line")?;
                if counts.is_empty() {
                    counts = vec![1; sizes.len()];
                }
                if counts.len() != sizes.len() {
                    return Err(format!(
                        "SIZE names {} fields and COUNT {}",
                        sizes.len(),
                        counts.len()
                    ));
                }
                let record_bytes = sizes
                    .iter()
                    .zip(&counts)
                    .try_fold(0u64, |acc, (s, c)| acc.checked_add(s.checked_mul(*c)?))
                    .ok_or("SIZE times COUNT overflows")?;
                return Ok(Layout {
                    points,
                    record_bytes,
                    data,
                    data_at: at,
                });
            }
            _ => {}
        }
    }
}

/// Checks that the data section can hold what the header declares, before `pcd-rs`
/// reads it (it trusts the header: a binary_compressed file with more points than it
/// holds makes it index out of range, fewer make it misread the fields).
fn check_layout(path: &Path) -> Result<(), String> {
    let f = std::fs::File::open(path).map_err(|e| format!("cannot open: {e}"))?;
    let len = f.metadata().map_err(|e| format!("cannot stat: {e}"))?.len();
    let mut r = std::io::BufReader::new(f);
    let l = header_layout(&mut r)?;
    let data_bytes = len.saturating_sub(l.data_at);
    let declared = l.points.checked_mul(l.record_bytes);
    match l.data.as_str() {
        "binary" if declared.is_none_or(|d| d > data_bytes) => Err(format!(
            "header says {} points of {} bytes, the data section holds {data_bytes} bytes",
            l.points, l.record_bytes
        )),
        "binary_compressed" => {
            // The reader stands right after the header.
            let mut sizes = [0u8; 8];
            r.read_exact(&mut sizes)
                .map_err(|_| "the compressed data section is missing its sizes".to_string())?;
            let compressed = u32::from_le_bytes([sizes[0], sizes[1], sizes[2], sizes[3]]) as u64;
            let raw = u32::from_le_bytes([sizes[4], sizes[5], sizes[6], sizes[7]]) as u64;
            if declared != Some(raw) {
                return Err(format!(
                    "header says {} points of {} bytes, the compressed data unpacks to {raw} bytes",
                    l.points, l.record_bytes
                ));
            }
            if compressed > data_bytes.saturating_sub(8) {
                return Err(format!(
                    "the compressed data says {compressed} bytes, the file holds {}",
                    data_bytes.saturating_sub(8)
                ));
            }
            Ok(())
        }
        _ => Ok(()),
    }
}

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
    crate::io::files::check_input(path, "a scan").map_err(|e| ReadError::io(path, e))?;
    check_layout(path).map_err(|reason| bad(format!("not a readable PCD file: {reason}")))?;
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
    let reserve = (meta.num_points as usize).min(MAX_RESERVE);
    let mut points = Vec::with_capacity(reserve);
    let mut intensity = ii.map(|_| Vec::with_capacity(reserve));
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
