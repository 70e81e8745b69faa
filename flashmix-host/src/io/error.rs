//! Reader errors: each names the file and what is wrong with it.

use std::path::PathBuf;

/// Why a dataset could not be read.
#[derive(Debug, thiserror::Error)]
pub enum ReadError {
    /// The file or folder could not be opened or read.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The operating system's error.
        #[source]
        source: std::io::Error,
    },
    /// A binary scan's length is not a whole number of points.
    #[error("{path}: {len} bytes is not a whole number of {point_bytes}-byte points (truncated?)")]
    Truncated {
        /// The file.
        path: PathBuf,
        /// Its length in bytes.
        len: u64,
        /// Bytes per point of the format.
        point_bytes: usize,
    },
    /// A point cloud file's header or body is malformed.
    #[error("{path}: {reason}")]
    Format {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        reason: String,
    },
    /// A pose line does not parse or is not a rigid transform.
    #[error("{path}:{line}: {reason}")]
    Pose {
        /// The pose file.
        path: PathBuf,
        /// 1-based line number.
        line: usize,
        /// What is wrong.
        reason: String,
    },
    /// Scans and poses do not pair up.
    #[error("{path}: {reason}")]
    Pairing {
        /// The scan or pose file.
        path: PathBuf,
        /// What does not match.
        reason: String,
    },
}

impl ReadError {
    /// The file the error is about.
    pub fn path(&self) -> &std::path::Path {
        match self {
            ReadError::Io { path, .. }
            | ReadError::Truncated { path, .. }
            | ReadError::Format { path, .. }
            | ReadError::Pose { path, .. }
            | ReadError::Pairing { path, .. } => path,
        }
    }

    /// An I/O error on `path`.
    pub fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        ReadError::Io {
            path: path.into(),
            source,
        }
    }
}
