//! What a file of the project is and what it holds, for `flashmix inspect`.
//!
//! A file is told by its magic: every format is the project's one framing
//! ([`flashmix_core::frame`]), which leads with it; a buffer's footer frame is found from
//! the buffer's last eight bytes. Where no magic matches, the name says what the file was
//! meant to be, and the answer says what is wrong with it (empty, shorter than a magic,
//! one byte off the magic), instead of reading it as something else.

use crate::stages::buffer::{self, Buffer};
use crate::stages::refine::file as refine_file;
use anyhow::{Context, Result, anyhow, bail};
use flashmix_core::frame::Format;
use flashmix_train::checkpoint::{self, Checkpoint};
use std::fmt::Write;
use std::io::{Read, Seek, SeekFrom};
use std::path::Path;

/// A kind of file the project writes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Kind {
    /// A model blob (`.fmx`).
    Blob,
    /// A board scan set (`.fms`).
    ScanSet,
    /// A descriptor buffer (`.fmb`).
    Buffer,
    /// A refine file (`.fmr`).
    Refine,
    /// A training checkpoint (`.fmc`).
    Checkpoint,
}

impl Kind {
    /// Every kind.
    pub const ALL: [Kind; 5] = [
        Kind::Blob,
        Kind::ScanSet,
        Kind::Buffer,
        Kind::Refine,
        Kind::Checkpoint,
    ];

    /// What a user calls it.
    pub fn noun(self) -> &'static str {
        match self {
            Kind::Blob => "model blob",
            Kind::ScanSet => "board scan set",
            Kind::Buffer => "descriptor buffer",
            Kind::Refine => "refine file",
            Kind::Checkpoint => "training checkpoint",
        }
    }

    /// The extension the project gives it.
    pub fn extension(self) -> &'static str {
        match self {
            Kind::Blob => "fmx",
            Kind::ScanSet => "fms",
            Kind::Buffer => "fmb",
            Kind::Refine => "fmr",
            Kind::Checkpoint => "fmc",
        }
    }

    /// Its format (for a buffer, its footer's).
    pub fn format(self) -> Format {
        match self {
            Kind::Blob => flashmix_core::blob::FORMAT,
            Kind::ScanSet => flashmix_core::scans::FORMAT,
            Kind::Buffer => buffer::format::FORMAT,
            Kind::Refine => refine_file::FORMAT,
            Kind::Checkpoint => checkpoint::FORMAT,
        }
    }

    /// The kind a file's name gives, by its extension (any case).
    pub fn by_name(path: &Path) -> Option<Kind> {
        let ext = path.extension()?.to_str()?.to_ascii_lowercase();
        Kind::ALL.into_iter().find(|k| k.extension() == ext)
    }
}

/// The first four bytes of a file (fewer where it is shorter), the four where the
/// footer frame its last eight bytes point at would start, and its length.
struct Ends {
    len: u64,
    head: Vec<u8>,
    /// `None` where the last eight bytes give no place inside the file.
    footer: Option<Vec<u8>>,
}

impl Ends {
    fn read(path: &Path) -> std::io::Result<Ends> {
        let len = crate::io::files::check(path, u64::MAX)?;
        let mut f = std::fs::File::open(path)?;
        let mut head = vec![0; len.min(4) as usize];
        f.read_exact(&mut head)?;
        let trailer = buffer::format::TRAILER as u64;
        let mut footer = None;
        if len >= trailer + 4 {
            let mut t = [0u8; 8];
            f.seek(SeekFrom::Start(len - trailer))?;
            f.read_exact(&mut t)?;
            if let Some(start) = (len - trailer)
                .checked_sub(u64::from_le_bytes(t))
                .filter(|s| s + 4 <= len - trailer)
            {
                let mut m = vec![0; 4];
                f.seek(SeekFrom::Start(start))?;
                f.read_exact(&mut m)?;
                footer = Some(m);
            }
        }
        Ok(Ends { len, head, footer })
    }

    /// The bytes where `kind`'s magic belongs.
    fn at_magic(&self, kind: Kind) -> Option<&[u8]> {
        match kind {
            Kind::Buffer => self.footer.as_deref(),
            _ => Some(&self.head),
        }
    }

    /// The kind whose magic is where it belongs.
    fn kind(&self) -> Option<Kind> {
        Kind::ALL
            .into_iter()
            .find(|&k| self.at_magic(k).is_some_and(|b| k.format().is_magic(b)))
    }

    /// Why a file named as `kind` is not one, from its magic's place.
    fn why_not(&self, kind: Kind) -> String {
        let magic = kind.format().magic;
        let name = String::from_utf8_lossy(&magic).into_owned();
        if self.len == 0 {
            return "the file is empty".into();
        }
        if self.len < 4 {
            return format!(
                "it is {} bytes long, shorter than the 4-byte magic {name}",
                self.len
            );
        }
        let (place, bytes) = match (kind, self.at_magic(kind)) {
            (Kind::Buffer, None) => {
                return format!(
                    "its last 8 bytes do not give the place of a {name} footer inside the file: \
                     it was not written as one, or was cut short"
                );
            }
            (Kind::Buffer, Some(b)) => ("the 4 bytes where its footer should start", b),
            (_, b) => ("its first 4 bytes", b.unwrap_or(&self.head)),
        };
        let off = bytes.iter().zip(&magic).filter(|(a, b)| a != b).count();
        let shown: Vec<String> = bytes.iter().map(|b| format!("{b:02x}")).collect();
        if off == 1 {
            format!(
                "{place} ({}) are one byte off the magic {name}: the file is damaged",
                shown.join(" ")
            )
        } else {
            format!(
                "{place} ({}) are not the magic {name}: it was not written as one, or was cut short",
                shown.join(" ")
            )
        }
    }
}

/// A description of the file at `path`: its kind, its format version, its shape and
/// whether its checksums hold, as `flashmix inspect` prints it (one line per fact, each
/// ending in a newline). A file that is not what its name or magic says is an error
/// naming the file, the kind it was taken for and what is wrong.
pub fn inspect(file: &Path) -> Result<String> {
    let ends = Ends::read(file).with_context(|| format!("reading {}", file.display()))?;
    let kind = match (ends.kind(), Kind::by_name(file)) {
        (Some(k), _) => k,
        (None, Some(named)) => match older_version(file, named) {
            Some(e) => bail!("{e}"),
            None => bail!(
                "{}: named as a {} (.{}), but {}",
                file.display(),
                named.noun(),
                named.extension(),
                ends.why_not(named)
            ),
        },
        (None, None) => bail!(
            "{}: not a file FlashMix writes: no model blob, scan set, refine file or checkpoint \
             magic at its start, no buffer footer at its end, and its name is none of theirs",
            file.display()
        ),
    };
    let mut out = String::new();
    match kind {
        Kind::Blob | Kind::ScanSet => {
            let bytes = crate::io::files::read(file, crate::io::files::MAX_BLOB_BYTES)
                .with_context(|| format!("reading {}", file.display()))?;
            if kind == Kind::Blob {
                blob(&mut out, file, &bytes)?;
            } else {
                scans(&mut out, file, &bytes)?;
            }
        }
        Kind::Buffer => buffer_file(&mut out, file)?,
        Kind::Refine => refine(&mut out, file, ends.len)?,
        Kind::Checkpoint => checkpoint_file(&mut out, file, ends.len)?,
    }
    Ok(out)
}

/// The reader's own refusal of a file of an older format version, where it has one: a
/// buffer or a checkpoint from before the framing has no magic where this build looks.
fn older_version(file: &Path, kind: Kind) -> Option<String> {
    let error = match kind {
        Kind::Buffer => match Buffer::open(file) {
            Err(buffer::BufferError::Frame { error, .. }) => error,
            _ => return None,
        },
        Kind::Checkpoint => match Checkpoint::load(file) {
            Err(checkpoint::CheckpointError::Frame { error, .. }) => error,
            _ => return None,
        },
        _ => return None,
    };
    matches!(error.fault, flashmix_core::frame::Fault::Version { .. })
        .then(|| format!("{}: {error}", file.display()))
}

/// `writeln!` into a `String`, which cannot fail.
macro_rules! say {
    ($out:expr, $($arg:tt)*) => {
        let _ = writeln!($out, $($arg)*);
    };
}

fn buffer_file(out: &mut String, file: &Path) -> Result<()> {
    let b = Buffer::open(file)?;
    let f = b.footer();
    say!(out, "buffer {}", file.display());
    let scans = b.scans();
    let records = if scans.len() as u64 == f.count {
        String::new()
    } else {
        format!(" ({} records: sampling starts of each)", f.count)
    };
    say!(
        out,
        "  format version {}, {} scans{records}, M={} d={}, all record checksums ok",
        buffer::format::FORMAT.version,
        scans.len(),
        f.points,
        f.channels
    );
    say!(
        out,
        "  backbone {} (config {:016x}), preprocessing {:016x}",
        f.backbone_id,
        f.backbone_hash,
        f.preprocess_hash
    );
    let size = std::fs::metadata(file).map(|m| m.len()).unwrap_or(0);
    say!(
        out,
        "  {} bytes, {} per record",
        size,
        buffer::format::record_size(f.points as usize, f.channels as usize)
    );
    let mut per_seq = vec![0usize; f.sequences.len()];
    for scan in &scans {
        per_seq[b.record(scan.start)?.sequence as usize] += 1;
    }
    for (name, n) in f.sequences.iter().zip(per_seq) {
        say!(out, "  sequence {name}: {n} scans");
    }
    let fmt = |v: &[f32]| {
        v.iter()
            .map(|x| format!("{x:.3}"))
            .collect::<Vec<_>>()
            .join(" ")
    };
    say!(out, "  mean {}", fmt(&f.mean));
    say!(out, "  std  {}", fmt(&f.std));
    Ok(())
}

fn refine(out: &mut String, file: &Path, len: u64) -> Result<()> {
    let m = refine_file::read(file)?;
    let surfaced = m.normals.iter().filter(|n| **n != [0.0; 3]).count();
    say!(out, "refine file {}", file.display());
    say!(
        out,
        "  format version {}, {len} bytes (checksum ok)",
        refine_file::FORMAT.version
    );
    say!(
        out,
        "  {} stored points at a {:.3} m voxel ({} with a surface normal), {} training positions",
        m.points.len(),
        m.voxel,
        surfaced,
        m.positions.len()
    );
    let s = m.source;
    say!(
        out,
        "  for the models with crc32 {} (inputs: backbone {}, config {:016x}, preprocessing {:016x})",
        m.models
            .iter()
            .map(|c| format!("{c:08x}"))
            .collect::<Vec<_>>()
            .join(" "),
        s.backbone_id(),
        s.backbone_hash,
        s.preprocess_hash
    );
    Ok(())
}

fn shape(out: &mut String, c: &flashmix_core::model::ModelConfig) {
    say!(
        out,
        "  M={} d={} mixer_layers={} token_hidden={} channel_hidden={} l={} predictor={}x{} regions={}",
        c.points,
        c.channels,
        c.mixer_layers,
        c.token_hidden,
        c.channel_hidden,
        c.descriptor,
        c.predictor_depth,
        c.predictor_width,
        c.regions
    );
}

fn blob(out: &mut String, file: &Path, bytes: &[u8]) -> Result<()> {
    let b =
        flashmix_core::Blob::new_checked(bytes).map_err(|e| anyhow!("{}: {e}", file.display()))?;
    let c = b.config;
    say!(out, "model blob {}", file.display());
    say!(
        out,
        "  format version {}, precision {:?}, {} bytes, crc32 {:08x} (ok)",
        flashmix_core::blob::FORMAT.version,
        b.precision,
        bytes.len(),
        b.checksum
    );
    shape(out, &c);
    let s = b.source;
    say!(
        out,
        "  inputs: backbone {} (config {:016x}), preprocessing {:016x}",
        match s.backbone_id() {
            "" => "unknown",
            id => id,
        },
        s.backbone_hash,
        s.preprocess_hash
    );
    say!(
        out,
        "  parameters={} multiply_adds={} scratch_f32={}",
        c.param_count(),
        c.multiply_adds(),
        c.forward_scratch_len()
    );
    Ok(())
}

fn scans(out: &mut String, file: &Path, bytes: &[u8]) -> Result<()> {
    // The scan set is read in place as f32s: copy it into aligned memory first.
    let mut aligned = vec![0u32; bytes.len().div_ceil(4)];
    bytemuck::cast_slice_mut::<u32, u8>(&mut aligned)[..bytes.len()].copy_from_slice(bytes);
    let view = &bytemuck::cast_slice::<u32, u8>(&aligned)[..bytes.len()];
    let set = flashmix_core::scans::ScanSet::new_checked(view)
        .map_err(|e| anyhow!("{}: {e}", file.display()))?;
    say!(out, "scan set {}", file.display());
    say!(
        out,
        "  {} scans, d={}, {} bytes (checksum ok)",
        set.count,
        set.channels,
        bytes.len()
    );
    for (i, s) in set.iter().enumerate() {
        say!(out, "  scan {i}: {} points", s.points.len());
    }
    Ok(())
}

fn checkpoint_file(out: &mut String, file: &Path, len: u64) -> Result<()> {
    let c = Checkpoint::load(file)?;
    say!(out, "training checkpoint {}", file.display());
    say!(
        out,
        "  format version {}, {len} bytes (checksum ok)",
        checkpoint::FORMAT.version
    );
    shape(out, &c.config);
    let last = c
        .epoch_loss
        .last()
        .map_or("none".to_string(), |l| format!("{l:.6}"));
    say!(
        out,
        "  epochs done {}, optimiser steps {}, last epoch's loss {last}, run {:016x}",
        c.epochs_done,
        c.adam_t,
        c.run_hash
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn why(name: &str, bytes: &[u8]) -> String {
        let d = tempfile::tempdir().unwrap();
        let p = d.path().join(name);
        std::fs::write(&p, bytes).unwrap();
        inspect(&p).unwrap_err().to_string()
    }

    #[test]
    fn a_damaged_file_is_named_for_what_it_was_meant_to_be() {
        let e = why("model.int8.fmx", b"F");
        assert!(
            e.contains("named as a model blob (.fmx)") && e.contains("1 bytes long"),
            "{e}"
        );
        let e = why("model.int8.fmx", b"FMQB and more");
        assert!(e.contains("one byte off the magic FMXB"), "{e}");
        let e = why("scans.fms", b"");
        assert!(
            e.contains("board scan set (.fms)") && e.contains("empty"),
            "{e}"
        );
        let e = why("scans.fms", b"abc");
        assert!(e.contains("3 bytes long"), "{e}");
        let e = why("scans.fms", b"FMXT....");
        assert!(e.contains("one byte off the magic FMXS"), "{e}");
        let e = why("train.fmb", b"0123456789abcdef");
        assert!(e.contains("its last 8 bytes") && e.contains("FMBF"), "{e}");
        let mut b = b"FMBG....".to_vec();
        b.extend_from_slice(&8u64.to_le_bytes());
        let e = why("train.fmb", &b);
        assert!(
            e.contains("where its footer should start") && e.contains("one byte off"),
            "{e}"
        );
        let e = why("poses.txt", b"1 0 0 0 0 1 0 0 0 0 1 0\n");
        assert!(e.contains("not a file FlashMix writes"), "{e}");
        let e = why("checkpoint.fmc", &[5, 6, 4, 1, 0, 0, 0, 0]);
        assert!(
            e.contains("checkpoint format version 5") && e.contains("train again"),
            "{e}"
        );
        let e = why("checkpoint.fmc", b"junk");
        assert!(
            e.contains("training checkpoint (.fmc)") && e.contains("not the magic FMXC"),
            "{e}"
        );
    }
}
