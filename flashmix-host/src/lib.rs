//! # flashmix-host
//!
//! The host side of FlashMix: reading the scans robots record, cleaning them the way the
//! reference does, the frozen backbone, the descriptor buffer, and the `flashmix`
//! command that wires them together.
//!
//! - [`scan`]: a scan, its pose, and the drops a reader reports;
//! - [`poses`]: pose files (KITTI 3x4 lines, 4x4 matrices, TUM lines);
//! - [`read`]: dataset readers, lazy iterators of posed scans: KITTI odometry folders,
//!   folders of PCD or PLY files with pose files, ROS 2 MCAP bags, and the Oxford Radar
//!   RobotCar, Mulran, NCLT and vReLoc layouts;
//! - [`preprocess`]: range filter, ground cut (height or RANSAC plane), 0.5 m voxel grid;
//! - [`sim`]: the built-in LiDAR world behind `flashmix simulate`;
//! - [`backbone`]: the frozen per-point descriptor (`geometric` by default);
//! - [`buffer`]: the descriptor buffer file, its resumable parallel build and its reader;
//! - [`frontend`]: one scan through preprocessing, FPS and the backbone, for every caller;
//! - [`dataset`]: what `--input` points at, opened as named sequences;
//! - [`refine`]: the regressed pose registered to the training scans' stored points;
//! - [`velodyne`]: a spinning LiDAR's UDP packets (VLP-16, VLP-32C, HDL-32E) decoded and
//!   cut into one scan per revolution, from a capture file or a live socket;
//! - [`localize`]: the streaming [`localize::Localizer`], one scan in, one pose out, and
//!   the recorded-scan and live runs built on it.
//!
//! Every reader error is a [`ReadError`] that names the file and the problem; nothing
//! panics on input.

pub mod accuracy;
pub mod atomic;
pub mod backbone;
pub mod board;
pub mod buffer;
pub mod config;
pub mod dataset;
pub mod error;
pub mod evaluate;
pub mod files;
pub mod formats;
pub mod frontend;
pub mod localize;
pub mod model;
pub mod pipeline;
pub mod plot;
pub mod poses;
pub mod preprocess;
pub mod read;
pub mod refine;
pub mod scan;
pub mod sim;
pub mod velodyne;

pub use error::ReadError;
pub use scan::{PosedScan, Scan};
