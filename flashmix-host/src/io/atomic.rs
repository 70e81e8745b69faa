//! Atomic file writes: a temporary file beside the target, synced, then renamed over it,
//! so a reader sees the old file or the new one, never half of one; a symbolic link is
//! written through, and a directory or device refused. (One implementation
//! for the whole project, in `flashmix-train`, which writes checkpoints.)

pub use flashmix_train::checkpoint::{make_parent, write_atomic as write, write_target};
