//! # flashmix-host
//!
//! The host side of FlashMix: reading the scans robots record, cleaning them the way the
//! reference does, and (to come) the frozen backbone, the descriptor buffer and the
//! `flashmix` command.
//!
//! - [`scan`]: a scan, its pose, and the drops a reader reports;
//! - [`poses`]: pose files (KITTI 3x4 lines, 4x4 matrices, TUM lines);
//! - [`read`]: dataset readers, lazy iterators of posed scans (KITTI odometry folders,
//!   folders of PCD files with pose files);
//! - [`preprocess`]: range filter, ground cut, 0.5 m voxel grid.
//!
//! Every reader error is a [`ReadError`] that names the file and the problem; nothing
//! panics on input.

pub mod error;
pub mod poses;
pub mod preprocess;
pub mod read;
pub mod scan;
pub mod sim;

pub use error::ReadError;
pub use scan::{PosedScan, Scan};
