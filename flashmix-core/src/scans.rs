//! The scan set: scans as a board receives them (the voxel points of each scan and the
//! frozen backbone's descriptor of every point), in one checksummed byte string that is
//! read in place, like the model blob.
//!
//! ```text
//! frame "FMXS" v2 (
//!   d u16 | reserved u16 = 0 | count u32
//!   count x ( n u32 | n x [x, y, z] f32 | n x d f32 )
//! )
//! ```
//!
//! in the project's one framing ([`crate::frame`]). All numbers are little-endian and,
//! the frame's header being 16 bytes, every field is 4-byte aligned, so on a
//! little-endian target whose copy of the bytes starts 4-byte aligned the points and
//! descriptors are borrowed as `&[[f32; 3]]` and `&[f32]` without a copy.
//! [`ScanSet::new_checked`] validates the whole string once; [`encode`] writes one into a
//! caller buffer. No input makes either panic.

use crate::frame::{Format, FrameError, HEADER_LEN, OVERHEAD};

/// The scan set's format: its magic and the version this core reads and writes.
pub const FORMAT: Format = Format {
    name: "scan set",
    magic: *b"FMXS",
    version: 2,
    remake: "write it again with `flashmix board-data`",
};
/// Bytes of the scan set's own header (d, reserved, count) inside the frame.
const HEADER: usize = 8;

/// Why bytes are not a usable scan set, or a scan set cannot be written.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum ScanSetError {
    /// The frame is damaged or of another format or version.
    Frame(FrameError),
    /// Shorter than its header and its scans say.
    Truncated,
    /// Bytes follow the last scan, `d` is 0, or the reserved field is not 0.
    Malformed,
    /// The bytes do not start 4-byte aligned (or this target is big-endian), so they
    /// cannot be borrowed as `f32`s.
    Misaligned,
    /// While writing: descriptors that are not `n x d`.
    DescriptorLength {
        /// Scan index.
        scan: usize,
        /// `n x d`.
        expected: usize,
        /// Given.
        given: usize,
    },
    /// While writing: the output buffer is too small.
    BufferTooSmall {
        /// Bytes needed.
        needed: usize,
        /// Bytes given.
        given: usize,
    },
}

/// One scan of a set: its points and their descriptors (`n x d`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ScanView<'a> {
    /// Voxel points in the sensor frame.
    pub points: &'a [[f32; 3]],
    /// Descriptor of each point, row-major `n x d`.
    pub descriptors: &'a [f32],
}

/// A validated scan set borrowing its bytes.
#[derive(Clone, Copy, Debug)]
pub struct ScanSet<'a> {
    /// Descriptor channels.
    pub channels: usize,
    /// Number of scans.
    pub count: usize,
    body: &'a [u8],
}

fn u32_at(b: &[u8], at: usize) -> Option<u32> {
    let s = b.get(at..at.checked_add(4)?)?;
    Some(u32::from_le_bytes([s[0], s[1], s[2], s[3]]))
}

/// Bytes of one scan record with `n` points of `d` channels.
fn record_len(n: usize, d: usize) -> Option<usize> {
    n.checked_mul(3 + d)?.checked_mul(4)?.checked_add(4)
}

impl<'a> ScanSet<'a> {
    /// Validates magic, version, checksum, every record's length and the alignment.
    pub fn new_checked(bytes: &'a [u8]) -> Result<Self, ScanSetError> {
        let body = FORMAT.open(bytes).map_err(ScanSetError::Frame)?;
        if body.len() < HEADER {
            return Err(ScanSetError::Truncated);
        }
        let d = u16::from_le_bytes([body[0], body[1]]) as usize;
        let reserved = u16::from_le_bytes([body[2], body[3]]);
        let count = u32_at(body, 4).ok_or(ScanSetError::Truncated)? as usize;
        if d == 0 || reserved != 0 {
            return Err(ScanSetError::Malformed);
        }
        let mut at = HEADER;
        for _ in 0..count {
            let n = u32_at(body, at).ok_or(ScanSetError::Truncated)? as usize;
            let len = record_len(n, d).ok_or(ScanSetError::Truncated)?;
            at = at
                .checked_add(len)
                .filter(|&e| e <= body.len())
                .ok_or(ScanSetError::Truncated)?;
        }
        if at != body.len() {
            return Err(ScanSetError::Malformed);
        }
        if bytemuck::try_cast_slice::<u8, f32>(&body[..4]).is_err()
            || u32::from_le_bytes(FORMAT.magic) != u32::from_ne_bytes(FORMAT.magic)
        {
            return Err(ScanSetError::Misaligned);
        }
        Ok(ScanSet {
            channels: d,
            count,
            body,
        })
    }

    /// The scans in order.
    pub fn iter(&self) -> impl Iterator<Item = ScanView<'a>> + 'a {
        let (body, d) = (self.body, self.channels);
        let mut at = HEADER;
        (0..self.count).map_while(move |_| {
            let n = u32_at(body, at)? as usize;
            let p = at + 4;
            let q = p + n * 12;
            let e = q + n * d * 4;
            at = e;
            let points: &[f32] = bytemuck::try_cast_slice(body.get(p..q)?).ok()?;
            let descriptors = bytemuck::try_cast_slice(body.get(q..e)?).ok()?;
            Some(ScanView {
                points: bytemuck::try_cast_slice(points).ok()?,
                descriptors,
            })
        })
    }
}

/// Bytes [`encode`] writes for scans of these point counts and `d` channels.
pub fn encoded_len(point_counts: impl IntoIterator<Item = usize>, d: usize) -> Option<usize> {
    let mut len = OVERHEAD + HEADER;
    for n in point_counts {
        len = len.checked_add(record_len(n, d)?)?;
    }
    Some(len)
}

/// Writes `scans` (points and `n x d` descriptors each) as a scan set into `out`;
/// returns the bytes written.
pub fn encode<'s>(
    d: u16,
    scans: impl Iterator<Item = ScanView<'s>> + Clone,
    out: &mut [u8],
) -> Result<usize, ScanSetError> {
    let dd = d as usize;
    if dd == 0 {
        return Err(ScanSetError::Malformed);
    }
    for (i, s) in scans.clone().enumerate() {
        let expected = s.points.len() * dd;
        if s.descriptors.len() != expected {
            return Err(ScanSetError::DescriptorLength {
                scan: i,
                expected,
                given: s.descriptors.len(),
            });
        }
    }
    let needed =
        encoded_len(scans.clone().map(|s| s.points.len()), dd).ok_or(ScanSetError::Malformed)?;
    if out.len() < needed {
        return Err(ScanSetError::BufferTooSmall {
            needed,
            given: out.len(),
        });
    }
    let mut at = HEADER_LEN;
    let mut put = |bytes: &[u8]| {
        out[at..at + bytes.len()].copy_from_slice(bytes);
        at += bytes.len();
    };
    put(&d.to_le_bytes());
    put(&0u16.to_le_bytes());
    put(&(scans.clone().count() as u32).to_le_bytes());
    for s in scans {
        put(&(s.points.len() as u32).to_le_bytes());
        for v in s.points.iter().flatten().chain(s.descriptors) {
            put(&v.to_le_bytes());
        }
    }
    out[..HEADER_LEN].copy_from_slice(&FORMAT.header((at - HEADER_LEN) as u64));
    Format::seal(&mut out[..needed]);
    Ok(needed)
}
