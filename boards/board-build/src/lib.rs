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
//! pub const MULTIPLY_ADDS: u64;   // of the regressor, per scan
//! ```

use flashmix_core::scans::ScanSet;
use flashmix_core::{Blob, Regressor};
use std::path::{Path, PathBuf};

/// The environment variable naming the board data folder.
pub const ENV: &str = "FLASHMIX_BOARD_DATA";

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
    let largest = set.iter().map(|s| s.points.len()).max().unwrap_or(0);
    let sizes = format!(
        "/// f32s of the regressor's working memory.\npub const SCRATCH_LEN: usize = {};\n\
         /// Points of the largest scan.\npub const MAX_POINTS: usize = {};\n\
         /// Nodes of the sampler's kd-tree.\npub const TREE_LEN: usize = {};\n\
         /// Points sampled per scan (M).\npub const SAMPLES: usize = {};\n\
         /// Scans in the set.\npub const SCANS: usize = {};\n\
         /// Multiply-adds of the regressor per scan.\npub const MULTIPLY_ADDS: u64 = {};\n",
        blob.config.forward_scratch_len(),
        largest,
        flashmix_core::fps::tree_len(largest),
        blob.config.m(),
        set.count,
        blob.config.multiply_adds()
    );
    write(&out.join("model.fmx"), &model)?;
    write(&out.join("scans.fms"), &scans)?;
    write(&out.join("sizes.rs"), sizes.as_bytes())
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
