//! Build-script helper of the boards: takes the board data folder named by the
//! `FLASHMIX_BOARD_DATA` environment variable (written by `flashmix board-data`),
//! checks its model blob and scan set with `flashmix-core`, copies them into `OUT_DIR`
//! for `include_bytes!`, and writes `OUT_DIR/sizes.rs` with the exact working memory the
//! firmware needs for them:
//!
//! ```text
//! pub const SCRATCH_LEN: usize;   // f32s: ModelConfig::forward_scratch_len()
//! pub const MAX_POINTS: usize;    // points of the largest scan (the sampler's buffers)
//! pub const TREE_LEN: usize;      // the sampler's kd-tree nodes: fps::tree_len(MAX_POINTS)
//! pub const SAMPLES: usize;       // M, the points sampled per scan
//! pub const SCANS: usize;         // scans in the set
//! pub const STARTS: usize;        // sampling starts of each scan (the folder's starts.txt; 1 without)
//! pub const MULTIPLY_ADDS: u64;   // of the regressor, per start
//! ```

use flashmix_core::scans::ScanSet;
use flashmix_core::{Blob, Regressor};
use std::path::{Path, PathBuf};

/// The environment variable naming the board data folder.
pub const ENV: &str = "FLASHMIX_BOARD_DATA";

/// The board data file holding the sampling starts of each scan, one number (written by
/// `flashmix board-data --starts`); a folder without it asks for one start.
pub const STARTS_FILE: &str = "starts.txt";

/// Embeds the board data for a build script; every problem is an `Err` naming the file.
pub fn embed() -> Result<(), String> {
    println!("cargo:rerun-if-env-changed={ENV}");
    let dir = std::env::var_os(ENV).map(PathBuf::from).ok_or_else(|| {
        format!(
            "{ENV} is not set: point it at a folder written by \
             `flashmix board-data --model <blob> --input <scans> --out <dir>` (see boards/README.md)"
        )
    })?;
    let out = PathBuf::from(std::env::var_os("OUT_DIR").ok_or("OUT_DIR is not set")?);
    let read = |name: &str| -> Result<Vec<u8>, String> {
        let p = dir.join(name);
        println!("cargo:rerun-if-changed={}", p.display());
        std::fs::read(&p).map_err(|e| format!("{}: {e}", p.display()))
    };
    let (model, scans) = (read("model.fmx")?, read("scans.fms")?);
    let blob = Blob::new_checked(&model)
        .map_err(|e| format!("{}: not a model blob: {e}", dir.join("model.fmx").display()))?;
    Regressor::new(&blob).map_err(|e| format!("model.fmx: {e}"))?;
    // Check the scan set from an aligned copy (the firmware embeds it aligned).
    let mut words = vec![0u32; scans.len().div_ceil(4)];
    for (w, c) in words.iter_mut().zip(scans.chunks(4)) {
        let mut b = [0u8; 4];
        b[..c.len()].copy_from_slice(c);
        *w = u32::from_ne_bytes(b);
    }
    let aligned: Vec<u8> = words.iter().flat_map(|w| w.to_ne_bytes()).collect();
    let set = ScanSet::new_checked(&aligned[..scans.len()])
        .map_err(|e| format!("{}: not a scan set: {e}", dir.join("scans.fms").display()))?;
    if set.channels != blob.config.d() {
        return Err(format!(
            "{}: scans have d={}, the model wants d={}",
            dir.display(),
            set.channels,
            blob.config.d()
        ));
    }
    let starts = read_starts(&dir)?;
    let largest = set.iter().map(|s| s.points.len()).max().unwrap_or(0);
    let sizes = format!(
        "/// f32s of the regressor's working memory.\npub const SCRATCH_LEN: usize = {};\n\
         /// Points of the largest scan.\npub const MAX_POINTS: usize = {};\n\
         /// Nodes of the sampler's kd-tree.\npub const TREE_LEN: usize = {};\n\
         /// Points sampled per scan (M).\npub const SAMPLES: usize = {};\n\
         /// Scans in the set.\npub const SCANS: usize = {};\n\
         /// Sampling starts of each scan.\npub const STARTS: usize = {};\n\
         /// Multiply-adds of the regressor per start.\npub const MULTIPLY_ADDS: u64 = {};\n",
        blob.config.forward_scratch_len(),
        largest,
        flashmix_core::fps::tree_len(largest),
        blob.config.m(),
        set.count,
        starts,
        blob.config.multiply_adds()
    );
    write(&out.join("model.fmx"), &model)?;
    write(&out.join("scans.fms"), &scans)?;
    write(&out.join("sizes.rs"), sizes.as_bytes())
}

/// The starts of `dir`'s [`STARTS_FILE`], 1 where there is none; a number out of
/// 1 to `flashmix_core::starts::MAX` is refused, naming the file.
pub fn read_starts(dir: &Path) -> Result<usize, String> {
    let p = dir.join(STARTS_FILE);
    println!("cargo:rerun-if-changed={}", p.display());
    let text = match std::fs::read_to_string(&p) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(1),
        Err(e) => return Err(format!("{}: {e}", p.display())),
    };
    let max = flashmix_core::starts::MAX;
    text.trim()
        .parse::<usize>()
        .ok()
        .filter(|k| (1..=max).contains(k))
        .ok_or_else(|| {
            format!(
                "{}: \"{}\" is not a number of sampling starts from 1 to {max}",
                p.display(),
                text.trim()
            )
        })
}

fn write(path: &Path, bytes: &[u8]) -> Result<(), String> {
    std::fs::write(path, bytes).map_err(|e| format!("{}: {e}", path.display()))
}

/// The whole build script of a board: [`embed`], [`memory_x`] of the board crate, and
/// each of `linker_scripts` (`link.x`, `defmt.x`) passed to the linker. Exits the build
/// with the error on stderr when the data are missing or damaged.
pub fn build_script(linker_scripts: &[&str]) {
    let dir = PathBuf::from(std::env::var_os("CARGO_MANIFEST_DIR").unwrap_or_default());
    if let Err(e) = embed().and_then(|()| memory_x(&dir)) {
        eprintln!("error: {e}");
        std::process::exit(1);
    }
    for script in linker_scripts {
        println!("cargo:rustc-link-arg-bins=-T{script}");
    }
}

/// Copies `memory.x` of the board crate into `OUT_DIR` and puts it on the link path.
pub fn memory_x(manifest_dir: &Path) -> Result<(), String> {
    let out = PathBuf::from(std::env::var_os("OUT_DIR").ok_or("OUT_DIR is not set")?);
    let src = manifest_dir.join("memory.x");
    println!("cargo:rerun-if-changed={}", src.display());
    let bytes = std::fs::read(&src).map_err(|e| format!("{}: {e}", src.display()))?;
    write(&out.join("memory.x"), &bytes)?;
    println!("cargo:rustc-link-search={}", out.display());
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_starts_file_is_read_checked_and_optional() {
        let dir = std::env::temp_dir().join(format!("board-build-starts-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let _ = std::fs::remove_file(dir.join(STARTS_FILE));
        assert_eq!(read_starts(&dir), Ok(1), "no file: one start");
        for (text, want) in [("4\n", Some(4)), (" 16 ", Some(16)), ("1", Some(1))] {
            std::fs::write(dir.join(STARTS_FILE), text).unwrap();
            assert_eq!(read_starts(&dir).ok(), want, "{text:?}");
        }
        for text in ["0\n", "17\n", "four", ""] {
            std::fs::write(dir.join(STARTS_FILE), text).unwrap();
            let e = read_starts(&dir).unwrap_err();
            assert!(
                e.contains("starts.txt") && e.contains("from 1 to 16"),
                "{e}"
            );
        }
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
