//! Where the tests find real data, and what a test does when something it needs is not
//! on this machine.
//!
//! - [`shipped`]: the samples in the repository's `data/` folder (permissively licensed,
//!   each with its `NOTICE.md`); always there.
//! - [`external`]: the larger samples we may not ship (the nuScenes and Hilti pieces), in
//!   the folder `FLASHMIX_DATA` names, else `shared/data` beside the repository.
//! - [`require`]: a tool (QEMU, a Rust target, a GPU adapter).
//!
//! What is missing is skipped with one line on stderr, `skipped: <test> needs <what>;
//! <how to get it>`, and the test passes; under `CI=true` it fails the test with the same
//! sentence instead. Each skip is also appended as a line to the file `FLASHMIX_SKIPPED`
//! names, if set, so that a run can count them (cargo captures a passing test's stderr).

use std::io::Write;
use std::path::{Path, PathBuf};

/// The environment variable naming the folder of the external samples.
pub const DATA_ENV: &str = "FLASHMIX_DATA";
/// The environment variable naming a file every skip is appended to.
pub const SKIP_LOG_ENV: &str = "FLASHMIX_SKIPPED";

/// The repository's root.
pub fn repo_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .map(Path::to_path_buf)
        .unwrap_or_default()
}

/// The shipped sample `name` (a folder or file under the repository's `data/`).
pub fn shipped(name: &str) -> PathBuf {
    let p = repo_root().join("data").join(name);
    assert!(
        p.exists(),
        "the shipped sample {} is missing from this checkout",
        p.display()
    );
    p
}

/// The folder the external samples are looked for in: `FLASHMIX_DATA` if set, else
/// `shared/data` beside the repository.
pub fn external_root() -> PathBuf {
    match std::env::var_os(DATA_ENV) {
        Some(p) if !p.is_empty() => PathBuf::from(p),
        _ => repo_root().join("../shared/data"),
    }
}

/// The external sample `name` (`nuscenes-39`, `hilti-30`) for the test `test`, or `None`
/// when it is not here (skipped outside CI; a failure under CI).
pub fn external(test: &str, name: &str) -> Option<PathBuf> {
    let p = external_root().join(name);
    if p.is_dir() {
        return Some(p);
    }
    skip(
        test,
        &format!("the folder {}", p.display()),
        &format!("set {DATA_ENV} to the folder that holds {name}/"),
    );
    None
}

/// Whether `present`; if not, the test `test` is skipped (a failure under CI) with `what`
/// it needs and `how` to get it.
pub fn require(test: &str, present: bool, what: &str, how: &str) -> bool {
    if !present {
        skip(test, what, how);
    }
    present
}

/// Whether this run is CI's (`CI` set to anything but `false` or empty).
pub fn in_ci() -> bool {
    std::env::var("CI").is_ok_and(|v| !v.is_empty() && v != "false")
}

fn skip(test: &str, what: &str, how: &str) {
    let line = format!("skipped: {test} needs {what}; {how}");
    assert!(
        !in_ci(),
        "{test} needs {what}, which is missing under CI; {how}"
    );
    eprintln!("{line}");
    if let Some(log) = std::env::var_os(SKIP_LOG_ENV).filter(|p| !p.is_empty()) {
        // Best effort: a log that cannot be written must not fail the test that skipped.
        if let Ok(mut f) = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(log)
        {
            let _ = writeln!(f, "{line}");
        }
    }
}
