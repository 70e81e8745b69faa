//! Atomic file writes, for every file the host writes: a temporary file beside the
//! target, synced, then renamed over it, so a reader sees the old file or the new one,
//! never half of one; a failed write removes its temporary file. The implementation is
//! the workspace's one, in `flashmix-train` (which writes checkpoints).

pub use flashmix_train::atomic::{make_parent, write, write_target};
