//! The descriptor buffer file (`.fmb`): one fixed-size record per scan, then the footer.
//!
//! ```text
//! record 0 | record 1 | ... | frame "FMBF" v3 ( footer (postcard) ) | that frame's length u64
//! ```
//!
//! A record (little-endian) is `sequence u32, voxel points u32, timestamp f64, pose
//! (t x y z, q w x y z) 7 x f64, M x 3 f32 sampled xyz, M x d f16 descriptors, CRC-32 of the
//! record's preceding bytes`. Fixed-size records make the file memory-mappable with O(1)
//! access to scan `i`; records come first so a build can stream them to disk and append
//! the footer (count, statistics) once it knows them. The footer is the project's one
//! framing ([`flashmix_core::frame`]: magic, version, length, CRC-32), found from the
//! file's last eight bytes.
//!
//! [`Buffer::open`] checks the footer's frame, the sizes, and every record's CRC, then the
//! values a valid CRC does not vouch for: finite statistics and standard deviations at
//! least 0, and in every record a finite timestamp, a finite pose with a unit
//! quaternion, and finite points and descriptors. Damage is a [`BufferError`] naming the
//! file and the record.

use super::BufferError;
use flashmix_core::frame::{self, CRC_LEN, Fault, Format, FrameError};
use flashmix_core::infer::standardising_std;
use half::f16;
use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// The buffer footer's format: its magic and the version written and read.
pub const FORMAT: Format = Format {
    name: "buffer footer",
    magic: *b"FMBF",
    version: 3,
    remake: "build the buffer again with `flashmix buffer`",
};
/// Bytes after the footer's frame: its length.
pub const TRAILER: usize = 8;
const FIXED: usize = 4 + 4 + 8 + 7 * 8;

/// CRC-32 (ISO-HDLC), each record's checksum.
pub fn crc32(b: &[u8]) -> u32 {
    frame::crc32(b)
}

/// Where the footer's frame sits in a file of these bytes (`None` if the last eight
/// bytes do not give a place inside the file).
pub fn footer_frame(bytes: &[u8]) -> Option<std::ops::Range<usize>> {
    let n = bytes.len();
    let len = u64::from_le_bytes(bytes.get(n.checked_sub(TRAILER)?..)?.try_into().ok()?);
    let start = (n - TRAILER).checked_sub(usize::try_from(len).ok()?)?;
    Some(start..n - TRAILER)
}

/// The version of a buffer from before the framing (versions 1 and 2: footer, its length
/// u32, its CRC u32, `FMBF` last; the footer led by its version, one byte), if `bytes`
/// end like one.
fn legacy_version(bytes: &[u8]) -> Option<u16> {
    let n = bytes.len();
    if n < 12 || bytes[n - 4..] != FORMAT.magic {
        return None;
    }
    let flen = u32::from_le_bytes(bytes[n - 12..n - 8].try_into().ok()?) as usize;
    let v = *bytes.get((n - 12).checked_sub(flen)?)?;
    (1..FORMAT.version)
        .contains(&u16::from(v))
        .then_some(u16::from(v))
}

/// Bytes of one record for M points of d channels.
pub const fn record_size(m: usize, d: usize) -> usize {
    FIXED + 12 * m + 2 * m * d + 4
}

/// Everything about a buffer but its records.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Footer {
    /// M, sampled points per scan.
    pub points: u32,
    /// d, descriptor channels.
    pub channels: u32,
    /// Records.
    pub count: u64,
    /// Backbone name.
    pub backbone_id: String,
    /// Backbone config hash.
    pub backbone_hash: u64,
    /// Hash of the preprocessing settings ([`crate::stages::frontend::preprocess_hash`]).
    pub preprocess_hash: u64,
    /// Names of the sequences, indexed by a record's `sequence`.
    pub sequences: Vec<String>,
    /// Per-channel mean of the descriptors over the whole buffer.
    pub mean: Vec<f32>,
    /// Per-channel standard deviation over the whole buffer.
    pub std: Vec<f32>,
}

/// One scan's entry, decoded.
#[derive(Clone, Debug, PartialEq)]
pub struct Record {
    /// Index into [`Footer::sequences`].
    pub sequence: u32,
    /// Voxel points before sampling.
    pub voxel_points: u32,
    /// Scan time (seconds).
    pub timestamp: f64,
    /// Sensor-to-world pose.
    pub pose: Isometry3<f64>,
    /// M sampled points, sensor frame.
    pub xyz: Vec<[f32; 3]>,
    /// M x d descriptors.
    pub descriptors: Vec<f16>,
}

impl Record {
    /// Serialises into exactly [`record_size`] bytes (CRC included).
    pub fn encode(&self, out: &mut Vec<u8>) {
        let start = out.len();
        out.extend_from_slice(&self.sequence.to_le_bytes());
        out.extend_from_slice(&self.voxel_points.to_le_bytes());
        out.extend_from_slice(&self.timestamp.to_le_bytes());
        let t = self.pose.translation.vector;
        let q = self.pose.rotation;
        for v in [t.x, t.y, t.z, q.w, q.i, q.j, q.k] {
            out.extend_from_slice(&v.to_le_bytes());
        }
        let values = out.len();
        out.resize(values + 12 * self.xyz.len() + 2 * self.descriptors.len(), 0);
        let (xyz, desc) = out[values..].split_at_mut(12 * self.xyz.len());
        for (b, v) in xyz.chunks_exact_mut(4).zip(self.xyz.iter().flatten()) {
            b.copy_from_slice(&v.to_le_bytes());
        }
        for (b, v) in desc.chunks_exact_mut(2).zip(&self.descriptors) {
            b.copy_from_slice(&v.to_bits().to_le_bytes());
        }
        let crc = crc32(&out[start..]);
        out.extend_from_slice(&crc.to_le_bytes());
    }

    /// Decodes a record of M points and d channels; `None` if its CRC does not match.
    pub fn decode(b: &[u8], m: usize, d: usize) -> Option<Record> {
        if b.len() != record_size(m, d) || !crc_ok(b) {
            return None;
        }
        let u32_at = |o: usize| u32::from_le_bytes([b[o], b[o + 1], b[o + 2], b[o + 3]]);
        let f32_at = |o: usize| f32::from_le_bytes([b[o], b[o + 1], b[o + 2], b[o + 3]]);
        let pose = pose_field(b);
        let xo = FIXED;
        let xyz = (0..m)
            .map(|i| {
                [
                    f32_at(xo + 12 * i),
                    f32_at(xo + 12 * i + 4),
                    f32_at(xo + 12 * i + 8),
                ]
            })
            .collect();
        let descriptors = descriptor_values(b, m, d).collect();
        Some(Record {
            sequence: u32_at(0),
            voxel_points: u32_at(4),
            timestamp: time_field(b),
            pose,
            xyz,
            descriptors,
        })
    }
}

/// The timestamp of a record (0 if it is short).
fn time_field(b: &[u8]) -> f64 {
    f64::from_le_bytes(
        b.get(8..16)
            .and_then(|x| x.try_into().ok())
            .unwrap_or([0; 8]),
    )
}

/// The pose of a record, as stored (its quaternion was unit when written).
fn pose_field(b: &[u8]) -> Isometry3<f64> {
    let p = pose_fields(b);
    Isometry3::from_parts(
        Translation3::new(p[0], p[1], p[2]),
        UnitQuaternion::new_unchecked(Quaternion::new(p[3], p[4], p[5], p[6])),
    )
}

/// The seven pose numbers of a record (`t x y z, q w x y z`); zeros if it is short.
fn pose_fields(b: &[u8]) -> [f64; 7] {
    std::array::from_fn(|k| {
        let o = 16 + 8 * k;
        f64::from_le_bytes(
            b.get(o..o + 8)
                .and_then(|x| x.try_into().ok())
                .unwrap_or([0; 8]),
        )
    })
}

/// The `M x d` f16 descriptors of a record's bytes, in order (none if it is short).
pub fn descriptor_values(b: &[u8], m: usize, d: usize) -> impl Iterator<Item = f16> + '_ {
    let off = FIXED + 12 * m;
    b.get(off..off + 2 * m * d)
        .unwrap_or(&[])
        .chunks_exact(2)
        .map(|c| f16::from_bits(u16::from_le_bytes([c[0], c[1]])))
}

/// Whether a record's trailing CRC matches its bytes.
pub fn crc_ok(b: &[u8]) -> bool {
    if b.len() < 4 {
        return false;
    }
    let (body, c) = b.split_at(b.len() - 4);
    crc32(body) == u32::from_le_bytes([c[0], c[1], c[2], c[3]])
}

/// The footer's frame and its length: the bytes that close a buffer.
pub fn encode_footer(f: &Footer) -> Result<Vec<u8>, postcard::Error> {
    let mut out = flashmix_train::frame::encode(&FORMAT, &postcard::to_stdvec(f)?);
    let len = out.len() as u64;
    out.extend_from_slice(&len.to_le_bytes());
    Ok(out)
}

/// A buffer opened for reading, memory-mapped.
pub struct Buffer {
    path: PathBuf,
    map: memmap2::Mmap,
    footer: Footer,
    footer_crc: u32,
    record_size: usize,
}

impl std::fmt::Debug for Buffer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Buffer")
            .field("path", &self.path)
            .field("footer", &self.footer)
            .finish()
    }
}

impl Buffer {
    /// Opens and fully verifies the buffer at `path`.
    pub fn open(path: &Path) -> Result<Buffer, BufferError> {
        crate::io::files::check(path, u64::MAX).map_err(|e| BufferError::io(path, e))?;
        let file = std::fs::File::open(path).map_err(|e| BufferError::io(path, e))?;
        // SAFETY: the map is only read; a buffer is not modified once written (builds
        // write to a separate `.partial` file and rename it into place).
        let map = unsafe { memmap2::Mmap::map(&file) }.map_err(|e| BufferError::io(path, e))?;
        let damaged = |what: String| BufferError::Damaged {
            path: path.into(),
            what,
        };
        let at = footer_frame(&map).filter(|r| FORMAT.is_magic(&map[r.clone()]));
        let Some(at) = at else {
            return Err(match legacy_version(&map) {
                Some(found) => BufferError::Frame {
                    path: path.into(),
                    error: FrameError {
                        format: FORMAT,
                        fault: Fault::Version { found },
                    },
                },
                None => BufferError::NotABuffer { path: path.into() },
            });
        };
        let fbytes = FORMAT
            .open(&map[at.clone()])
            .map_err(|error| BufferError::Frame {
                path: path.into(),
                error,
            })?;
        let c = &map[at.end - CRC_LEN..at.end];
        let fcrc = u32::from_le_bytes([c[0], c[1], c[2], c[3]]);
        let footer: Footer = postcard::from_bytes(fbytes)
            .map_err(|e| damaged(format!("footer does not decode: {e}")))?;
        let rs = record_size(footer.points as usize, footer.channels as usize);
        let body = at.start;
        if footer.count.checked_mul(rs as u64) != Some(body as u64) {
            return Err(damaged(format!(
                "{} records of {rs} bytes do not fill the {body} bytes before the footer",
                footer.count
            )));
        }
        if footer.mean.len() != footer.channels as usize
            || footer.std.len() != footer.channels as usize
        {
            return Err(damaged("statistics do not match the channel count".into()));
        }
        let buf = Buffer {
            path: path.into(),
            map,
            footer,
            footer_crc: fcrc,
            record_size: rs,
        };
        buf.check_statistics().map_err(damaged)?;
        // One pass over the records: checksum first, then what it does not vouch for.
        for index in 0..buf.len() {
            if !crc_ok(buf.raw(index)) {
                return Err(BufferError::RecordChecksum {
                    path: path.into(),
                    index,
                });
            }
            buf.check_record(index)
                .map_err(|what| damaged(format!("record {index}: {what}")))?;
        }
        Ok(buf)
    }

    /// The footer's statistics: finite, standard deviations >= 0.
    fn check_statistics(&self) -> Result<(), String> {
        let f = &self.footer;
        let channel = |v: &[f32], name: &str, ok: fn(f32) -> bool| {
            v.iter().position(|x| !ok(*x)).map_or(Ok(()), |c| {
                Err(format!("the {name} of channel {c} is {}", v[c]))
            })
        };
        channel(&f.mean, "mean", f32::is_finite)?;
        channel(&f.std, "standard deviation", |x| x.is_finite() && x >= 0.0)
    }

    /// What record `i`'s checksum does not vouch for (see the module docs).
    fn check_record(&self, i: usize) -> Result<(), String> {
        let f = &self.footer;
        if self.sequence_of(i) as usize >= f.sequences.len() {
            return Err(format!(
                "it names sequence {} of {}",
                self.sequence_of(i),
                f.sequences.len()
            ));
        }
        let (m, d) = (f.points as usize, f.channels as usize);
        let b = self.raw(i);
        let time = time_field(b);
        if !time.is_finite() {
            return Err(format!("its timestamp is {time}"));
        }
        let p = pose_fields(b);
        if let Some(k) = p.iter().position(|v| !v.is_finite()) {
            return Err(format!("pose value {k} is {}", p[k]));
        }
        let norm = p[3..].iter().map(|v| v * v).sum::<f64>().sqrt();
        if (norm - 1.0).abs() > 1e-3 {
            return Err(format!(
                "its rotation is no unit quaternion (norm {norm:.4})"
            ));
        }
        let xyz = b.get(FIXED..FIXED + 12 * m).unwrap_or(&[]).chunks_exact(4);
        if let Some(k) = xyz
            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .position(|v| !v.is_finite())
        {
            return Err(format!(
                "coordinate {} of point {} is not finite",
                k % 3,
                k / 3
            ));
        }
        if let Some(k) = descriptor_values(b, m, d).position(|v| !v.is_finite()) {
            return Err(format!(
                "descriptor channel {} of point {} is not finite",
                k % d.max(1),
                k / d.max(1)
            ));
        }
        Ok(())
    }

    /// Opens the buffer and checks that `backbone` wrote it.
    pub fn open_for(
        path: &Path,
        backbone_id: &str,
        backbone_hash: u64,
    ) -> Result<Buffer, BufferError> {
        let b = Buffer::open(path)?;
        if b.footer.backbone_id != backbone_id || b.footer.backbone_hash != backbone_hash {
            return Err(BufferError::BackboneMismatch {
                path: path.into(),
                found: format!("{} {:016x}", b.footer.backbone_id, b.footer.backbone_hash),
                expected: format!("{backbone_id} {backbone_hash:016x}"),
            });
        }
        Ok(b)
    }

    /// The footer.
    pub fn footer(&self) -> &Footer {
        &self.footer
    }

    /// The file.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Number of scans.
    pub fn len(&self) -> usize {
        self.footer.count as usize
    }

    /// Whether the buffer holds no scans.
    pub fn is_empty(&self) -> bool {
        self.footer.count == 0
    }

    /// Bytes of record `i` (CRC included); empty past the end.
    pub fn raw(&self, i: usize) -> &[u8] {
        self.map
            .get(i * self.record_size..(i + 1) * self.record_size)
            .unwrap_or(&[])
    }

    /// The records of each scan, in order: a run of consecutive records of one sequence
    /// with the same timestamp and pose is one scan sampled from several starts (a test
    /// buffer's [`crate::stages::buffer::settings::BufferSettings::starts`], a training
    /// buffer's extra passes where they change nothing). Every other record is a scan of
    /// its own.
    pub fn scans(&self) -> Vec<std::ops::Range<usize>> {
        // Sequence, then timestamp and pose; the voxel count between them.
        let key = |i: usize| {
            let r = self.raw(i);
            (r.get(..4), r.get(8..FIXED))
        };
        let mut out: Vec<std::ops::Range<usize>> = Vec::new();
        for i in 0..self.len() {
            match out.last_mut() {
                Some(last) if key(last.start) == key(i) => last.end = i + 1,
                _ => out.push(i..i + 1),
            }
        }
        out
    }

    fn sequence_of(&self, i: usize) -> u32 {
        match self.raw(i) {
            [a, b, c, d, ..] => u32::from_le_bytes([*a, *b, *c, *d]),
            _ => u32::MAX,
        }
    }

    /// The recorded pose of record `i`, without decoding the rest. `i` is below
    /// [`Buffer::len`]: past the end, every number of the pose reads as zero.
    pub fn pose_of(&self, i: usize) -> Isometry3<f64> {
        pose_field(self.raw(i))
    }

    /// Record `i`, decoded.
    pub fn record(&self, i: usize) -> Result<Record, BufferError> {
        let (m, d) = (self.footer.points as usize, self.footer.channels as usize);
        Record::decode(self.raw(i), m, d).ok_or(BufferError::RecordChecksum {
            path: self.path.clone(),
            index: i,
        })
    }

    /// Descriptors of record `i` as f32, standardised with the buffer's statistics
    /// (`(x - mean) / (std + 1e-6)`, as the reference does; a constant channel's std taken
    /// as 1, as the exported blob stores it: [`standardising_std`]), into `out` (M x d).
    pub fn standardized(&self, i: usize, out: &mut [f32]) {
        let (m, d) = (self.footer.points as usize, self.footer.channels as usize);
        for (k, (o, v)) in out
            .iter_mut()
            .zip(descriptor_values(self.raw(i), m, d))
            .enumerate()
        {
            let c = k % d;
            *o =
                (v.to_f32() - self.footer.mean[c]) / (standardising_std(self.footer.std[c]) + 1e-6);
        }
    }

    /// Descriptors of record `i` as f32, as stored (the model standardises them itself).
    pub fn descriptors(&self, i: usize) -> Result<Vec<f32>, BufferError> {
        let (m, d) = (self.footer.points as usize, self.footer.channels as usize);
        let r = self.raw(i);
        if r.is_empty() {
            return Err(BufferError::RecordChecksum {
                path: self.path.clone(),
                index: i,
            });
        }
        Ok(descriptor_values(r, m, d).map(f16::to_f32).collect())
    }
}

impl flashmix_train::samples::Samples for Buffer {
    fn len(&self) -> usize {
        self.footer.count as usize
    }

    fn tokens(&self, i: usize, out: &mut [f32]) {
        self.standardized(i, out);
    }

    fn pose(&self, i: usize) -> ([f64; 3], [f64; 4]) {
        let p = pose_fields(self.raw(i));
        ([p[0], p[1], p[2]], [p[3], p[4], p[5], p[6]])
    }

    fn identity(&self) -> u64 {
        self.footer_crc as u64
    }
}
