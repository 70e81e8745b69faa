//! `refine.fmr`: the stored points a refinement registers against, beside the model.
//!
//! ```text
//! frame "FMRF" v2 ( header length u32 | header (postcard) |
//!   points N x 3 f32 | normals N x 3 f32 | training positions K x 3 f64 )
//! ```
//!
//! in the project's one framing ([`flashmix_core::frame`]: magic, version, length,
//! CRC-32); all little-endian. The header holds the voxel edge, the models' input source,
//! the checksums of the model blobs the file was written for, N and K. [`read`] maps the
//! file, checks the frame, the sizes and every value (finite points and positions,
//! normals of unit length or zero); [`check_model`] refuses a file written for another
//! model than the one about to use it.

use super::RefineError;
use super::map::RefineMap;
use flashmix_core::blob::InputSource;
use flashmix_core::frame::Format;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// The file's name inside a model folder.
pub const REFINE_FILE: &str = "refine.fmr";
/// The refine file's format: its magic and the version written and read.
pub const FORMAT: Format = Format {
    name: "refine file",
    magic: *b"FMRF",
    version: 2,
    remake: "export the model again with `flashmix export`",
};
/// Largest refine file read (the default cap of a million points is 24 MB).
pub const MAX_BYTES: u64 = 2 << 30;

#[derive(Serialize, Deserialize)]
struct Header {
    voxel: f32,
    source: InputSource,
    models: Vec<u32>,
    points: u64,
    positions: u64,
}

/// The bytes of `map` as a refine file.
pub fn encode(map: &RefineMap) -> Vec<u8> {
    let header = postcard::to_stdvec(&Header {
        voxel: map.voxel,
        source: map.source,
        models: map.models.clone(),
        points: map.points.len() as u64,
        positions: map.positions.len() as u64,
    })
    .unwrap_or_default();
    let mut out = Vec::with_capacity(4 + header.len() + 24 * map.points.len() + 24);
    out.extend_from_slice(&(header.len() as u32).to_le_bytes());
    out.extend_from_slice(&header);
    for v in map.points.iter().chain(&map.normals).flatten() {
        out.extend_from_slice(&v.to_le_bytes());
    }
    for v in map.positions.iter().flatten() {
        out.extend_from_slice(&v.to_le_bytes());
    }
    flashmix_train::frame::encode(&FORMAT, &out)
}

/// Writes `map` to `path` atomically.
pub fn write(path: &Path, map: &RefineMap) -> Result<(), RefineError> {
    crate::io::atomic::write(path, &encode(map)).map_err(|source| RefineError::Io {
        path: path.to_path_buf(),
        source,
    })
}

/// Reads and checks the refine file at `path`.
pub fn read(path: &Path) -> Result<RefineMap, RefineError> {
    let io = |source| RefineError::Io {
        path: path.to_path_buf(),
        source,
    };
    if !crate::io::files::present(path) {
        return Err(RefineError::Missing {
            path: path.to_path_buf(),
        });
    }
    crate::io::files::check(path, MAX_BYTES).map_err(io)?;
    let file = std::fs::File::open(path).map_err(io)?;
    // SAFETY: the map is only read, and a refine file is replaced by a rename, never
    // rewritten in place, so the mapped bytes do not change under it.
    let bytes = unsafe { memmap2::Mmap::map(&file) }.map_err(io)?;
    decode(&bytes, path)
}

/// Decodes and checks the bytes of a refine file; `path` names it in errors.
pub fn decode(b: &[u8], path: &Path) -> Result<RefineMap, RefineError> {
    let p = || path.to_path_buf();
    let damaged = |what: String| RefineError::Damaged { path: p(), what };
    let body = FORMAT
        .open(b)
        .map_err(|error| RefineError::Frame { path: p(), error })?;
    let hlen = body
        .get(..4)
        .map(|l| u32::from_le_bytes([l[0], l[1], l[2], l[3]]) as usize)
        .ok_or_else(|| damaged(format!("no header length in {} bytes", body.len())))?;
    let header_bytes = body
        .get(4..4usize.saturating_add(hlen))
        .ok_or_else(|| damaged(format!("a header of {hlen} bytes in a file of {}", b.len())))?;
    let h: Header = postcard::from_bytes(header_bytes)
        .map_err(|e| damaged(format!("unreadable header ({e})")))?;
    let data = &body[4 + hlen..];
    let (n, k) = (h.points as u128, h.positions as u128);
    let want = n * 24 + k * 24;
    if want != data.len() as u128 {
        return Err(damaged(format!(
            "{n} points and {k} positions need {want} bytes after the header, the file has {}",
            data.len()
        )));
    }
    if n == 0 || k == 0 {
        return Err(damaged("it holds no points or no positions".into()));
    }
    if !(h.voxel.is_finite() && h.voxel > 0.0) {
        return Err(damaged(format!("voxel edge {} is not positive", h.voxel)));
    }
    let n = n as usize;
    let f32s = |bytes: &[u8]| -> Vec<[f32; 3]> {
        bytes
            .chunks_exact(12)
            .map(|c| core::array::from_fn(|i| f32_at(c, 4 * i)))
            .collect()
    };
    let points = f32s(&data[..12 * n]);
    let normals = f32s(&data[12 * n..24 * n]);
    let positions: Vec<[f64; 3]> = data[24 * n..]
        .chunks_exact(24)
        .map(|c| core::array::from_fn(|i| f64_at(c, 8 * i)))
        .collect();
    if let Some(i) = points.iter().position(|p| !p.iter().all(|v| v.is_finite())) {
        return Err(damaged(format!("point {i} is not finite")));
    }
    if let Some(i) = normals.iter().position(|v| {
        let len2: f32 = v.iter().map(|x| x * x).sum();
        !(len2 == 0.0 || (len2 - 1.0).abs() < 1e-3)
    }) {
        return Err(damaged(format!(
            "normal {i} is neither of unit length nor zero"
        )));
    }
    if let Some(i) = positions
        .iter()
        .position(|p| !p.iter().all(|v| v.is_finite()))
    {
        return Err(damaged(format!("training position {i} is not finite")));
    }
    Ok(RefineMap {
        voxel: h.voxel,
        source: h.source,
        models: h.models,
        points,
        normals,
        positions,
    })
}

fn f32_at(b: &[u8], o: usize) -> f32 {
    f32::from_le_bytes([b[o], b[o + 1], b[o + 2], b[o + 3]])
}

fn f64_at(b: &[u8], o: usize) -> f64 {
    let mut a = [0u8; 8];
    a.copy_from_slice(&b[o..o + 8]);
    f64::from_le_bytes(a)
}

/// Fails unless `map` (read from `path`) was written for the blob at `model`, whose
/// checksum is `checksum`.
pub fn check_model(
    map: &RefineMap,
    path: &Path,
    model: &Path,
    checksum: u32,
) -> Result<(), RefineError> {
    if map.models.contains(&checksum) {
        Ok(())
    } else {
        Err(RefineError::OtherModel {
            path: path.to_path_buf(),
            model: model.to_path_buf(),
        })
    }
}

/// The refine file beside the model blob at `model` (in the same folder).
pub fn beside(model: &Path) -> PathBuf {
    model
        .parent()
        .map_or_else(|| PathBuf::from(REFINE_FILE), |d| d.join(REFINE_FILE))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn map() -> RefineMap {
        RefineMap {
            voxel: 0.25,
            source: InputSource::new("geometric", 3, 4),
            models: vec![11, 22],
            points: vec![[1.0, 2.0, 3.0], [-4.0, 5.5, 0.25]],
            normals: vec![[0.0, 0.0, 1.0], [0.0; 3]],
            positions: vec![[100.0, -3.0, 1.5]],
        }
    }

    #[test]
    fn a_refine_file_reads_back_as_written() {
        let d = tempfile::tempdir().unwrap();
        let path = d.path().join(REFINE_FILE);
        write(&path, &map()).unwrap();
        assert_eq!(read(&path).unwrap(), map());
        check_model(&map(), &path, Path::new("m.fmx"), 22).unwrap();
        let e = check_model(&map(), &path, Path::new("m.fmx"), 33)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("refine.fmr") && e.contains("another model than m.fmx"),
            "{e}"
        );
        assert_eq!(beside(&d.path().join("model.int8.fmx")), path);
    }

    #[test]
    fn damaged_cut_foreign_and_missing_files_are_refused_by_name() {
        let d = tempfile::tempdir().unwrap();
        let good = encode(&map());
        let path = d.path().join(REFINE_FILE);
        let mut flipped = good.clone();
        flipped[20] ^= 1;
        let mut future = good.clone();
        future[4] = 9;
        let cases: [(&[u8], &str); 5] = [
            (&flipped, "refine file is damaged: its CRC-32"),
            (&good[..good.len() - 7], "cut short or appended to"),
            (b"PK\x03\x04 a zip file", "not a FlashMix refine file"),
            (&future, "version 9"),
            (b"FMRF", "refine file is cut short"),
        ];
        for (bytes, want) in cases {
            std::fs::write(&path, bytes).unwrap();
            let e = read(&path).unwrap_err().to_string();
            assert!(e.contains("refine.fmr") && e.contains(want), "{want}: {e}");
        }
        std::fs::remove_file(&path).unwrap();
        let e = read(&path).unwrap_err().to_string();
        assert!(
            e.contains("refine.fmr") && e.contains("no refine file"),
            "{e}"
        );
        std::fs::create_dir(&path).unwrap();
        let e = read(&path).unwrap_err().to_string();
        assert!(e.contains("a directory"), "{e}");
    }

    #[test]
    fn values_a_valid_checksum_does_not_vouch_for_are_checked() {
        let p = Path::new("r.fmr");
        let mut m = map();
        m.points[1][2] = f32::NAN;
        let e = decode(&encode(&m), p).unwrap_err().to_string();
        assert!(e.contains("point 1 is not finite"), "{e}");
        let mut m = map();
        m.normals[0] = [0.0, 0.5, 0.0];
        let e = decode(&encode(&m), p).unwrap_err().to_string();
        assert!(e.contains("normal 0"), "{e}");
        let mut m = map();
        m.positions[0][0] = f64::INFINITY;
        let e = decode(&encode(&m), p).unwrap_err().to_string();
        assert!(e.contains("training position 0"), "{e}");
        let mut m = map();
        m.voxel = -1.0;
        let e = decode(&encode(&m), p).unwrap_err().to_string();
        assert!(e.contains("voxel edge"), "{e}");
        let mut m = map();
        m.points.clear();
        m.normals.clear();
        let e = decode(&encode(&m), p).unwrap_err().to_string();
        assert!(e.contains("no points"), "{e}");
        // A header whose counts do not match the data, with a valid checksum.
        let mut m = map();
        m.normals.pop();
        let e = decode(&encode(&m), p).unwrap_err().to_string();
        assert!(e.contains("need"), "{e}");
    }
}
