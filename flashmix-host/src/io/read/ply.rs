//! PLY files (ascii, binary little- and big-endian), read with `ply-rs-bw`: the `vertex`
//! element's `x`, `y`, `z` of any scalar type, and `intensity` where present.

use super::ScanIter;
use crate::io::error::ReadError;
use crate::io::scan::Scan;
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
    crate::io::files::check_input(path, "a scan").map_err(|e| ReadError::io(path, e))?;
    let f = std::fs::File::open(path).map_err(|e| ReadError::io(path, e))?;
    let mut r = std::io::BufReader::new(f);
    let parser = Parser::<DefaultElement>::new();
    let ply = match parser.read_ply(&mut r) {
        Ok(ply) => ply,
        Err(e) => {
            // ply-rs-bw's ascii grammar has no nan or inf; read those as a float too large
            // for f32, which the scan then drops as non-finite, like the binary path's.
            let retry = std::fs::read(path)
                .ok()
                .and_then(|b| non_finite_stand_ins(&String::from_utf8_lossy(&b)));
            match retry.map(|text| parser.read_ply(&mut text.as_bytes())) {
                Some(Ok(ply)) => ply,
                _ => return Err(bad(format!("not a readable PLY file: {}", sentence(&e)))),
            }
        }
    };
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

/// The parser's error (several lines: where, then each nested cause with the text it
/// read) as one sentence: where, and the text quoted once.
fn sentence(e: &dyn std::fmt::Display) -> String {
    let text = e.to_string();
    let first = text
        .lines()
        .next()
        .unwrap_or("")
        .trim()
        .trim_end_matches('.');
    let read = text
        .split("String: '")
        .nth(1)
        .and_then(|rest| rest.split('\'').next())
        .map(|s| s.trim());
    let mut out = first.replacen("Line ", "line ", 1);
    if let Some(s) = read.filter(|s| !s.is_empty()) {
        out.push_str(&format!(" ('{}')", crate::io::words::quote(s)));
    }
    out
}

/// An ascii PLY's text with each `nan` or `inf` word of the body (any case and sign)
/// replaced by `1e39` (`-1e39` for a negative infinity), or `None` if it is not ascii or
/// has none.
fn non_finite_stand_ins(text: &str) -> Option<String> {
    let end = text.find("end_header")?;
    let (head, body) = text.split_at(end);
    if !head
        .lines()
        .any(|l| l.trim_start().starts_with("format ascii"))
    {
        return None;
    }
    let mut out = String::with_capacity(text.len());
    out.push_str(head);
    let mut replaced = false;
    for piece in body.split_inclusive(char::is_whitespace) {
        let word = piece.trim_end();
        let lower = word.to_ascii_lowercase();
        let unsigned = lower.trim_start_matches(['+', '-']);
        if matches!(unsigned, "nan" | "inf" | "infinity") {
            replaced = true;
            out.push_str(if lower.starts_with('-') && unsigned != "nan" {
                "-1e39"
            } else {
                "1e39"
            });
            out.push_str(&piece[word.len()..]);
        } else {
            out.push_str(piece);
        }
    }
    replaced.then_some(out)
}

/// Opens a folder of PLY scans with their poses (see [`super::folder`]).
pub fn open(dir: &Path) -> Result<ScanIter, ReadError> {
    super::folder::open(dir, "ply", read_ply)
}
