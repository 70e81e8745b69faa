//! Reading the files that matter: a regular file, no larger than its kind can be, checked
//! before a byte is read (a 2 GB file given as a model or a config used to be read whole
//! before any check).

use std::io::{Error, ErrorKind};
use std::path::Path;

/// Largest model blob read (the paper preset's f32 blob is 34 MB).
pub const MAX_BLOB_BYTES: u64 = 256 << 20;
/// Largest settings file read.
pub const MAX_CONFIG_BYTES: u64 = 1 << 20;

/// The setting that bounds every scan, pose and time file read whole: megabytes, from
/// the environment (default [`DEFAULT_MAX_INPUT_MB`]).
pub const MAX_INPUT_SETTING: &str = "FLASHMIX_MAX_INPUT_MB";
/// The default of [`MAX_INPUT_SETTING`]: far above any real scan (a 128-beam scan with
/// every field is some 20 MB) or pose file (a million TUM lines, about 100 MB), and
/// within what a robot's onboard computer can hold a few times over.
pub const DEFAULT_MAX_INPUT_MB: u64 = 512;

/// The largest scan, pose or time file read: [`MAX_INPUT_SETTING`] megabytes, or
/// [`DEFAULT_MAX_INPUT_MB`] where it is unset or not a whole number.
pub fn max_input_bytes() -> u64 {
    std::env::var(MAX_INPUT_SETTING)
        .ok()
        .and_then(|v| v.trim().parse::<u64>().ok())
        .unwrap_or(DEFAULT_MAX_INPUT_MB)
        .saturating_mul(1 << 20)
}

/// That `path` is a regular file no larger than [`max_input_bytes`], checked before a
/// byte is read; `what` names the kind (`a scan`, `a pose file`) in the refusal, which
/// also names the setting that raises the bound.
pub fn check_input(path: &Path, what: &str) -> std::io::Result<u64> {
    let max = max_input_bytes();
    let m = std::fs::metadata(path)?;
    if m.is_file() && m.len() > max {
        return Err(Error::new(
            ErrorKind::InvalidInput,
            format!(
                "{} bytes, larger than {what} can be ({} MB at most; {MAX_INPUT_SETTING} raises the bound)",
                m.len(),
                max >> 20
            ),
        ));
    }
    check(path, max)
}

/// The bytes of `path` after [`check_input`].
pub fn read_input(path: &Path, what: &str) -> std::io::Result<Vec<u8>> {
    check_input(path, what)?;
    std::fs::read(path)
}

/// The text of `path` after [`check_input`]; not UTF-8 is an error.
pub fn read_input_text(path: &Path, what: &str) -> std::io::Result<String> {
    String::from_utf8(read_input(path, what)?)
        .map_err(|_| Error::new(ErrorKind::InvalidData, "not UTF-8 text"))
}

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

/// Why nothing readable is at `path`, as the end of a sentence: `does not exist`, `is a
/// directory, not a file`, `is not a regular file`, or the system's reason it cannot be
/// looked at; `None` when a regular file is there (after links).
pub fn missing(path: &Path) -> Option<String> {
    match std::fs::metadata(path) {
        Ok(m) if m.is_file() => None,
        Ok(m) if m.is_dir() => Some("is a directory, not a file".into()),
        Ok(_) => Some("is not a regular file".into()),
        Err(e) if e.kind() == ErrorKind::NotFound => Some(if present(path) {
            "is a link to nothing".into()
        } else {
            "does not exist".into()
        }),
        Err(e) => Some(format!("cannot be read ({e})")),
    }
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
