//! The bottom layer: bytes in and out. Scans and their poses, the dataset readers, the
//! packet decoder, the simulator that writes datasets, size-checked reads, atomic writes
//! and checksums. Nothing here knows a backbone, a buffer or a model.
//!
//! - [`scan`]: a scan, its pose, and the drops a reader reports;
//! - [`poses`]: pose files (KITTI 3x4 lines, 4x4 matrices, TUM lines);
//! - [`read`]: dataset readers, lazy iterators of posed scans: KITTI odometry folders,
//!   folders of PCD or PLY files with pose files, ROS 2 MCAP bags, and the Oxford Radar
//!   RobotCar, Mulran, NCLT and vReLoc layouts;
//! - [`dataset`]: what `--input` points at, opened as named sequences;
//! - [`velodyne`]: a spinning LiDAR's UDP packets (VLP-16, VLP-32C, HDL-32E) decoded and
//!   cut into one scan per revolution, from a capture file or a live socket;
//! - [`sim`]: the built-in LiDAR world behind `flashmix simulate`;
//! - [`files`], [`atomic`], [`checksum`]: reads checked before a byte is read, writes
//!   that are whole or absent, the CRC-64 of config hashes;
//! - [`plot`]: trajectory pictures.

pub mod atomic;
pub mod checksum;
pub mod dataset;
pub mod error;
pub mod files;
pub mod plot;
pub mod poses;
pub mod read;
pub mod scan;
pub mod sim;
pub mod velodyne;
pub mod words;

pub use error::ReadError;
pub use scan::{PosedScan, Scan};
