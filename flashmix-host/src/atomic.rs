//! Atomic file writes: a temporary file beside the target, synced, then renamed over it,
//! so a reader sees the old file or the new one, never half of one. (One implementation
//! for the whole project, in `flashmix-train`, which writes checkpoints.)

pub use flashmix_train::checkpoint::write_atomic as write;
