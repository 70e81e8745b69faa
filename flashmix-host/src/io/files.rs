//! Reading the files that matter: a regular file, no larger than its kind can be, checked
//! before a byte is read (a 2 GB file given as a model or a config used to be read whole
//! before any check).

use std::io::{Error, ErrorKind};
use std::path::Path;

/// Largest model blob read (the paper preset's f32 blob is 34 MB).
pub const MAX_BLOB_BYTES: u64 = 256 << 20;
/// Largest settings file read.
pub const MAX_CONFIG_BYTES: u64 = 1 << 20;

/// That `path` is a regular file (after links) of at most `max` bytes; its length.
pub fn check(path: &Path, max: u64) -> std::io::Result<u64> {
    let m = std::fs::metadata(path)?;
    if !m.is_file() {
        let kind = if m.is_dir() {
            "a directory"
        } else {
            "not a regular file"
        };
        return Err(Error::new(
            ErrorKind::InvalidInput,
            format!("{kind}, not a file this command reads"),
        ));
    }
    if m.len() > max {
        return Err(Error::new(
            ErrorKind::InvalidInput,
            format!(
                "{} bytes, more than such a file holds ({max} at most)",
                m.len()
            ),
        ));
    }
    Ok(m.len())
}

/// Whether anything is at `path`: a file, a directory, or a link, even a dangling one or
/// a loop (which `Path::exists` reports as absent, so that a broken `calib.txt` link was
/// read as no calibration).
pub fn present(path: &Path) -> bool {
    std::fs::symlink_metadata(path).is_ok()
}

/// The bytes of `path` after [`check`].
pub fn read(path: &Path, max: u64) -> std::io::Result<Vec<u8>> {
    check(path, max)?;
    std::fs::read(path)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn directories_and_oversized_files_are_refused_before_reading() {
        let d = tempfile::tempdir().unwrap();
        let e = read(d.path(), 10).unwrap_err().to_string();
        assert!(e.contains("a directory"), "{e}");
        let f = d.path().join("f");
        std::fs::write(&f, [0u8; 11]).unwrap();
        let e = read(&f, 10).unwrap_err().to_string();
        assert!(e.contains("11 bytes") && e.contains("10 at most"), "{e}");
        assert_eq!(read(&f, 11).unwrap().len(), 11);
    }
}
