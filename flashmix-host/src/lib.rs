//! # flashmix-host
//!
//! Will hold the scan readers (KITTI, PCD, PLY, MCAP, public benchmark layouts), the
//! preprocessing, the frozen backbone, the descriptor buffer and the `flashmix` command.
//!
//! Not implemented yet: this crate currently exports nothing.
