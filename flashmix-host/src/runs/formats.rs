//! Every file format the project reads, from bytes, behind one entry point: what the fuzz
//! targets (`fuzz/`, cargo-fuzz on a nightly toolchain) and the corpus replay in
//! `cargo test` (`tests/corpus.rs`) feed. A reader must answer any bytes with `Ok` or a
//! typed error: never a panic, a hang or an allocation the bytes did not pay for.

use crate::stages::buffer::Buffer;
use flashmix_core::{Blob, Regressor};
use std::path::Path;

/// A file format.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Format {
    /// Model blob (`.fmx`), parsed and run once on zero descriptors.
    Blob,
    /// Board scan set (`.fms`).
    Scans,
    /// Descriptor buffer (`.fmb`).
    Buffer,
    /// Training checkpoint (`.fmc`).
    Checkpoint,
    /// PCD scan.
    Pcd,
    /// PLY scan.
    Ply,
    /// KITTI `.bin` scan.
    KittiBin,
    /// Pose file: KITTI 3x4 lines or TUM lines.
    Poses,
    /// Settings (TOML).
    Config,
    /// Refine file (`.fmr`).
    Refine,
    /// Packet capture (`.pcap`): every payload to the Velodyne data port decoded and cut
    /// into revolutions as each supported sensor model's, bad packets skipped as the live
    /// mode skips them.
    Pcap,
}

impl Format {
    /// Every format, with the folder name its corpus lives in.
    pub const ALL: [(Format, &'static str); 11] = [
        (Format::Blob, "blob"),
        (Format::Scans, "scans"),
        (Format::Buffer, "buffer"),
        (Format::Checkpoint, "checkpoint"),
        (Format::Pcd, "pcd"),
        (Format::Ply, "ply"),
        (Format::KittiBin, "kitti-bin"),
        (Format::Poses, "poses"),
        (Format::Config, "config"),
        (Format::Refine, "refine"),
        (Format::Pcap, "pcap"),
    ];
}

/// Largest forward pass the blob check runs (floats of scratch).
const MAX_FORWARD_SCRATCH: usize = 1 << 22;

/// Reads `bytes` as `format` (readers that take a path get a file in `dir`); the error's
/// text where it is refused.
pub fn read(format: Format, bytes: &[u8], dir: &Path) -> Result<(), String> {
    let file = |ext: &str| -> Result<std::path::PathBuf, String> {
        let p = dir.join(format!("input.{ext}"));
        std::fs::write(&p, bytes).map_err(|e| e.to_string())?;
        Ok(p)
    };
    match format {
        Format::Blob => run_blob(bytes),
        Format::Scans => {
            done(flashmix_core::scans::ScanSet::new_checked(bytes).map(|s| s.iter().count()))
        }
        Format::Buffer => done(Buffer::open(&file("fmb")?)),
        Format::Checkpoint => done(flashmix_train::checkpoint::Checkpoint::load(&file("fmc")?)),
        Format::Pcd => done(crate::io::read::pcd::read_pcd(&file("pcd")?)),
        Format::Ply => done(crate::io::read::ply::read_ply(&file("ply")?)),
        Format::KittiBin => done(crate::io::read::kitti::read_bin(&file("bin")?)),
        Format::Poses => done(crate::io::poses::read_sequence(&file("txt")?)),
        Format::Config => done(crate::config::Config::parse(
            &String::from_utf8_lossy(bytes),
            "input",
        )),
        Format::Refine => done(crate::stages::refine::file::decode(
            bytes,
            Path::new("input.fmr"),
        )),
        Format::Pcap => read_pcap(&file("pcap")?),
    }
}

/// A capture's data packets through the decoder and the revolution cutter of every
/// model.
fn read_pcap(path: &Path) -> Result<(), String> {
    use crate::io::velodyne::{DATA_PORT, Decoder, Model, Revolutions, source::Capture};
    for model in [Model::Vlp16, Model::Vlp32c, Model::Hdl32e] {
        let mut cap = Capture::open(path, DATA_PORT).map_err(|e| e.to_string())?;
        let mut revs = Revolutions::new(Decoder::new(model));
        while let Some((t, p)) = cap.next_payload().map_err(|e| e.to_string())? {
            // A packet that does not decode is skipped, as the live mode skips it.
            let _ = revs.push(&p, t);
            while revs.pop().is_some() {}
        }
        revs.finish();
    }
    Ok(())
}

/// A blob parsed, then run once on zero descriptors where its forward pass is small.
fn run_blob(bytes: &[u8]) -> Result<(), String> {
    let b = Blob::new_checked(bytes).map_err(|e| e.to_string())?;
    let r = Regressor::new(&b).map_err(|e| e.to_string())?;
    let cfg = b.config;
    if cfg.forward_scratch_len() <= MAX_FORWARD_SCRATCH {
        let tokens = vec![0.0f32; cfg.m() * cfg.d()];
        let mut scratch = vec![0.0f32; cfg.forward_scratch_len()];
        r.forward(&tokens, &mut scratch, &mut ())
            .map_err(|e| e.to_string())?;
    }
    Ok(())
}

/// A reader's answer, its value dropped, its error as text.
fn done<T, E: std::fmt::Display>(r: Result<T, E>) -> Result<(), String> {
    r.map(drop).map_err(|e| e.to_string())
}
