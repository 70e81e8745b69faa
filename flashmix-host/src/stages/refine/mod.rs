//! Refinement: the regressed pose as the prior of a registration against what the
//! training buffer already stores, for a centimetre pose on the onboard computer.
//!
//! The regressor needs no map, but its answer is decimetres to metres off while the
//! training scans it learnt from lie a few centimetres to a few decimetres from any test
//! scan. [`RefineMap::from_buffer`] gathers the sampled points of every training record
//! into the world frame (each record's own pose), keeps one per voxel and gives each a
//! surface normal; [`Refiner::refine`] registers a scan's sampled points to them by
//! point-to-plane ICP with a Cauchy kernel, from the regressed pose, and keeps the
//! regressed pose whenever the registration does not clearly agree better with the
//! stored points than the prior did ([`Outcome`]).
//!
//! - [`map`]: the stored points, built from a training buffer;
//! - [`mod@file`]: `refine.fmr`, the file beside the model that carries them;
//! - [`icp`]: the registration and the checks that decide whether it is kept;
//! - [`near`]: the nearest stored points of the scan points, step after step;
//! - [`grid`]: the stored points in columns, for the neighbourhoods' queries.

pub mod file;
pub mod grid;
pub mod icp;
pub mod map;
pub mod near;

pub use file::REFINE_FILE;
pub use icp::{IcpSettings, Outcome, Refinement, Refiner};
pub use map::{MapSettings, RefineMap};

use std::path::PathBuf;

/// Why a refine file could not be written, read or used.
#[derive(Debug, thiserror::Error)]
pub enum RefineError {
    /// The file could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The operating system's error.
        #[source]
        source: std::io::Error,
    },
    /// No refine file where one is needed.
    #[error(
        "{path}: no refine file (`flashmix train` and `flashmix export` write it beside the model)"
    )]
    Missing {
        /// Where it was looked for.
        path: PathBuf,
    },
    /// Its frame is damaged, or of another format or version.
    #[error("{path}: {error}")]
    Frame {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        error: flashmix_core::frame::FrameError,
    },
    /// The layout or a value is wrong although the checksum matches.
    #[error("{path}: damaged refine file: {what}")]
    Damaged {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        what: String,
    },
    /// The file was written for another model.
    #[error(
        "{path}: written for another model than {model} (export that model again to write its refine file)"
    )]
    OtherModel {
        /// The refine file.
        path: PathBuf,
        /// The model blob.
        model: PathBuf,
    },
    /// The training buffer holds nothing to register against.
    #[error("{path}: the training buffer holds no points to refine against")]
    Empty {
        /// The buffer.
        path: PathBuf,
    },
}
