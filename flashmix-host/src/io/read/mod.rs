//! Dataset readers. Each is a lazy iterator of [`PosedScan`]s in recording order: a
//! scan's file is read when the iterator reaches it, so a sequence of 30 000 scans is
//! never loaded at once. Pose files are read (and checked) up front, since pairing scans
//! with poses must be settled before the first scan is handed out.

pub mod benchmarks;
pub mod binary;
pub mod folder;
pub mod kitti;
pub mod mcap;
pub mod pcd;
pub mod ply;
pub mod timed;

use crate::io::error::ReadError;
use crate::io::scan::PosedScan;
use std::path::{Path, PathBuf};

/// A lazy sequence of posed scans.
pub type ScanIter = Box<dyn Iterator<Item = Result<PosedScan, ReadError>> + Send>;

/// Files in `dir` ending in `.ext`, ordered by their numeric stem where every stem is a
/// number (`2.pcd` before `10.pcd`), else by name.
pub fn list_files(dir: &Path, ext: &str) -> Result<Vec<PathBuf>, ReadError> {
    let entries = std::fs::read_dir(dir).map_err(|e| ReadError::io(dir, e))?;
    let mut files = Vec::new();
    for e in entries {
        let path = e.map_err(|e| ReadError::io(dir, e))?.path();
        if path
            .extension()
            .is_some_and(|x| x.eq_ignore_ascii_case(ext))
        {
            files.push(path);
        }
    }
    let stem_num = |p: &PathBuf| {
        p.file_stem()
            .and_then(|s| s.to_str())
            .and_then(|s| s.parse::<u64>().ok())
    };
    if files.iter().all(|p| stem_num(p).is_some()) {
        files.sort_by_key(stem_num);
    } else {
        files.sort();
    }
    Ok(files)
}
