//! # flashmix-core
//!
//! The part of FlashMix that runs on the robot: `no_std`, no allocator, no `unsafe`.
//!
//! Given the voxel points of one LiDAR scan and the frozen backbone's descriptor for each
//! point, the core
//!
//! 1. picks `M` points by farthest point sampling ([`fps`]),
//! 2. standardises their descriptors and runs the MLP-Mixer scene regressor ([`infer`]),
//!    in f32, f16 or int8 weights through one layer structure ([`linear`], [`quant`]),
//! 3. decodes the head: the region anchor for a model with regions ([`region`]), and the
//!    predicted log-quaternion as a rotation ([`pose`]),
//! 4. where asked, keeps the most central of the estimates of several sampling starts of
//!    the scan, and says how far they disagree ([`starts`]).
//!
//! Every multiply-add of an int8 model is an exact integer dot product, which a target
//! may compute with its own machine code ([`kernel`]: the boards' `SMLAD` assembly)
//! and still give the same poses bit for bit.
//!
//! The regressor comes as a postcard blob ([`blob`]) that is read in place: weight slices
//! borrow the blob's bytes, so on a board they stay in flash. Its shape is a
//! [`model::ModelConfig`], with the reference's `paper` preset and a `compact` preset sized
//! for a Cortex-M7. All working memory is one caller-provided `&mut [f32]` whose length
//! [`model::ModelConfig::scratch_len`] gives. Every file the project writes, the blob and
//! the scan set ([`scans`]) among them, is one [`frame`]: magic, version, length, payload,
//! CRC-32.
//!
//! ```
//! use flashmix_core::model::ModelConfig;
//! let cfg = ModelConfig::PAPER;
//! assert_eq!(cfg.points, 1024);
//! assert!(cfg.param_count() > 8_400_000 && cfg.param_count() < 8_500_000);
//! ```
#![no_std]
#![forbid(unsafe_code)]
#![warn(missing_docs)]

#[cfg(test)]
extern crate std;

pub mod blob;
mod error;
pub mod fps;
pub mod frame;
pub mod infer;
pub mod kernel;
pub mod linear;
pub mod model;
pub mod pose;
pub mod quant;
pub mod region;
pub mod scans;
pub mod starts;

pub use blob::{Blob, BlobError};
pub use fps::FpsError;
pub use infer::{Certainty, InferError, PoseBits, PoseEstimate, Regressor};
pub use kernel::DotKernel;
pub use model::{ModelConfig, Precision};
pub use pose::{Pose, Quat};
pub use starts::Agreement;
