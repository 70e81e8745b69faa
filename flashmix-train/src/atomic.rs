//! Writes that are whole or absent: a temporary file beside the target, synced, then
//! renamed over it, so that a reader sees the old file or the new one, never half of one.
//! A symbolic link is written through, a directory or a device refused. One
//! implementation for the workspace: checkpoints here, every file the host writes.

use std::io::Write;
use std::path::{Path, PathBuf};

/// The file a write to `path` replaces: `path` itself, or for a symbolic link the file it
/// names (followed through further links), so that the rename of an atomic write
/// replaces the target and keeps the link. A path that is neither a regular file nor
/// absent (a directory, a device, a socket), or a loop of links, is an error.
pub fn write_target(path: &Path) -> std::io::Result<PathBuf> {
    use std::io::{Error, ErrorKind};
    let mut at = path.to_path_buf();
    for _ in 0..40 {
        match std::fs::symlink_metadata(&at) {
            Err(e) if e.kind() == ErrorKind::NotFound => return Ok(at),
            Err(e) => return Err(e),
            Ok(m) if m.file_type().is_symlink() => {
                let to = std::fs::read_link(&at)?;
                at = match at.parent() {
                    Some(dir) if to.is_relative() => dir.join(to),
                    _ => to,
                };
            }
            Ok(m) if m.is_file() => return Ok(at),
            Ok(_) => {
                return Err(Error::new(
                    ErrorKind::InvalidInput,
                    format!(
                        "{} is not a regular file (a directory or a device): give a file path",
                        at.display()
                    ),
                ));
            }
        }
    }
    Err(Error::new(
        ErrorKind::InvalidInput,
        "symbolic links loop (more than 40 in a row)",
    ))
}

/// Makes the folders above `path` that do not exist yet.
pub fn make_parent(path: &Path) -> std::io::Result<()> {
    match path.parent() {
        Some(dir) if !dir.as_os_str().is_empty() => std::fs::create_dir_all(dir),
        _ => Ok(()),
    }
}

/// Writes `bytes` to `path` through `<path>.tmp`, synced, and a rename; a symbolic link
/// is written through ([`write_target`]), and missing folders above the file are made.
/// A write that fails (a full disk, a quota) removes its temporary file and leaves
/// whatever was at `path` as it was.
pub fn write(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    write_with(path, |f| f.write_all(bytes))
}

/// [`write`] with the bytes written by `fill`.
fn write_with(
    path: &Path,
    fill: impl FnOnce(&mut std::fs::File) -> std::io::Result<()>,
) -> std::io::Result<()> {
    let path = &write_target(path)?;
    make_parent(path)?;
    let mut tmp = path.as_os_str().to_owned();
    tmp.push(".tmp");
    let tmp = PathBuf::from(tmp);
    let mut f = std::fs::File::create(&tmp)?;
    let written = fill(&mut f)
        .and_then(|()| f.sync_all())
        .and_then(|()| std::fs::rename(&tmp, path));
    if written.is_err() {
        drop(f);
        let _ = std::fs::remove_file(&tmp);
    }
    written
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_failed_write_leaves_the_old_file_and_no_temporary_file() {
        let d = tempfile::tempdir().unwrap();
        let path = d.path().join("poses.tum");
        write(&path, b"old").unwrap();
        let full = || std::io::Error::new(std::io::ErrorKind::StorageFull, "no space left");
        let e = write_with(&path, |f| {
            f.write_all(b"half")?;
            Err(full())
        })
        .unwrap_err();
        assert_eq!(e.kind(), std::io::ErrorKind::StorageFull);
        assert_eq!(std::fs::read(&path).unwrap(), b"old");
        let names: Vec<_> = std::fs::read_dir(d.path())
            .unwrap()
            .map(|e| e.unwrap().file_name())
            .collect();
        assert_eq!(names, ["poses.tum"], "the temporary file is gone");
    }

    #[test]
    fn a_link_is_written_through_and_a_directory_refused() {
        let d = tempfile::tempdir().unwrap();
        let target = d.path().join("real.json");
        let link = d.path().join("link.json");
        std::os::unix::fs::symlink(&target, &link).unwrap();
        write(&link, b"{}").unwrap();
        assert_eq!(std::fs::read(&target).unwrap(), b"{}");
        assert!(
            std::fs::symlink_metadata(&link)
                .unwrap()
                .file_type()
                .is_symlink()
        );
        assert!(write(d.path(), b"x").is_err());
    }
}
