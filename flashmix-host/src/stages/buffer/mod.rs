//! The descriptor buffer: every recorded scan cleaned, described by the frozen backbone
//! and sampled to M points, once per scene. Training reads only this.

pub mod build;
pub mod format;
pub mod settings;

pub use build::{BuildConfig, BuildSummary, build};
pub use format::{Buffer, Footer, Record};

use crate::io::error::ReadError;
use std::path::PathBuf;

/// Why a buffer could not be built or read.
#[derive(Debug, thiserror::Error)]
pub enum BufferError {
    /// The file could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The operating system's error.
        #[source]
        source: std::io::Error,
    },
    /// The file does not end with a buffer footer.
    #[error("{path}: not a FlashMix buffer (no FMBF footer at its end)")]
    NotABuffer {
        /// The file.
        path: PathBuf,
    },
    /// The footer's frame is damaged, or of another version.
    #[error("{path}: {error}")]
    Frame {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        error: flashmix_core::frame::FrameError,
    },
    /// The footer or the layout is inconsistent.
    #[error("{path}: damaged buffer: {what}")]
    Damaged {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        what: String,
    },
    /// A record's checksum does not match.
    #[error("{path}: record {index} is damaged (checksum mismatch)")]
    RecordChecksum {
        /// The file.
        path: PathBuf,
        /// The record.
        index: usize,
    },
    /// The buffer was written by another backbone or backbone config.
    #[error("{path}: written by backbone {found}, expected {expected}")]
    BackboneMismatch {
        /// The file.
        path: PathBuf,
        /// Backbone id and hash in the file.
        found: String,
        /// Backbone id and hash expected.
        expected: String,
    },
    /// A scan could not go through the front end (nothing left after preprocessing).
    #[error(transparent)]
    FrontEnd(#[from] crate::stages::frontend::FrontEndError),
    /// Reading the input failed.
    #[error(transparent)]
    Read(#[from] ReadError),
    /// Another process is building the same buffer.
    #[error("{path}: another process is building this buffer (the partial file is locked)")]
    Busy {
        /// The partial file.
        path: PathBuf,
    },
    /// The build was interrupted (by request); the partial file is kept for resuming.
    #[error("{path}: build interrupted after {done} scans; run it again to resume")]
    Interrupted {
        /// The partial file.
        path: PathBuf,
        /// Scans stored.
        done: usize,
    },
}

impl BufferError {
    /// An I/O error on `path`.
    pub fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        BufferError::Io {
            path: path.into(),
            source,
        }
    }
}
