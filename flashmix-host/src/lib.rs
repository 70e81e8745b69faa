//! # flashmix-host
//!
//! The host side of FlashMix: reading the scans robots record, cleaning them the way the
//! reference does, the frozen backbone, the descriptor buffer, and the `flashmix`
//! command that wires them together.
//!
//! Three layers, each importing only the ones below it:
//!
//! - [`io`]: readers, poses, datasets, the packet decoder, the simulator, checked reads,
//!   atomic writes;
//! - [`stages`]: preprocessing, the front end, the backbone, the buffer, refinement and
//!   the model files;
//! - [`runs`]: training, evaluation, localisation, the accuracy protocol, the board's
//!   data, the demo and the learned backbone's training.
//!
//! [`config`] gathers the stages' settings into one TOML file and its presets, for the
//! runs.
//!
//! Every reader error is a [`ReadError`] that names the file and the problem; nothing
//! panics on input.

pub mod config;
pub mod io;
pub mod runs;
pub mod stages;

pub use io::{PosedScan, ReadError, Scan};
