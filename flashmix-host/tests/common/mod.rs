//! Helpers the host's test files share.

use std::path::PathBuf;

/// The folder of the real LiDAR sample `name` (`nuscenes-39`, `hilti-30`) in
/// `shared/data` beside the repository root; fails clearly when it is missing.
pub fn real_data(name: &str) -> PathBuf {
    let p = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../shared/data")
        .join(name);
    assert!(
        p.is_dir(),
        "real LiDAR samples missing: {} (shared/data beside the repository)",
        p.display()
    );
    p
}
