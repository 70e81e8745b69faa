//! The scan set: scans as a board receives them (the voxel points of each scan and the
//! frozen backbone's descriptor of every point), in one checksummed byte string that is
//! read in place, like the model blob.
//!
//! ```text
//! magic "FMXS" | version u16 | d u16 | count u32
//! count x ( n u32 | n x [x, y, z] f32 | n x d f32 )
//! CRC-32 (ISO-HDLC) of everything before it
//! ```
//!
//! All numbers are little-endian and every field is 4-byte aligned, so on a
//! little-endian target whose copy of the bytes starts 4-byte aligned the points and
//! descriptors are borrowed as `&[[f32; 3]]` and `&[f32]` without a copy.
//! [`ScanSet::new_checked`] validates the whole string once; [`encode`] writes one into a
//! caller buffer. No input makes either panic.

use crate::blob::crc32;

/// First four bytes of every scan set.
pub const MAGIC: [u8; 4] = *b"FMXS";
/// The format version this core reads and writes.
pub const VERSION: u16 = 1;
const HEADER: usize = 12;

/// Why bytes are not a usable scan set, or a scan set cannot be written.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum ScanSetError {
    /// Shorter than its header, its scans and its checksum say.
    Truncated,
    /// The first bytes are not `FMXS`.
    BadMagic,
    /// Written by another format version.
    UnsupportedVersion {
        /// The version in the bytes.
        found: u16,
        /// The version this core reads.
        supported: u16,
    },
    /// The stored checksum does not match the bytes.
    Checksum {
        /// Checksum stored.
        stored: u32,
        /// Checksum of the bytes.
        computed: u32,
    },
    /// Bytes follow the last scan, or `d` is 0.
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
        if bytes.len() < HEADER + 4 {
            return Err(ScanSetError::Truncated);
        }
        if bytes[..4] != MAGIC {
            return Err(ScanSetError::BadMagic);
        }
        let version = u16::from_le_bytes([bytes[4], bytes[5]]);
        if version != VERSION {
            return Err(ScanSetError::UnsupportedVersion {
                found: version,
                supported: VERSION,
            });
        }
        let (body, tail) = bytes.split_at(bytes.len() - 4);
        let stored = u32_at(tail, 0).ok_or(ScanSetError::Truncated)?;
        let computed = crc32(body);
        if stored != computed {
            return Err(ScanSetError::Checksum { stored, computed });
        }
        let d = u16::from_le_bytes([bytes[6], bytes[7]]) as usize;
        let count = u32_at(bytes, 8).ok_or(ScanSetError::Truncated)? as usize;
        if d == 0 {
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
            || u32::from_le_bytes(MAGIC) != u32::from_ne_bytes(MAGIC)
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
    let mut len = HEADER + 4;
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
    let mut at = 0;
    let mut put = |bytes: &[u8]| {
        out[at..at + bytes.len()].copy_from_slice(bytes);
        at += bytes.len();
    };
    put(&MAGIC);
    put(&VERSION.to_le_bytes());
    put(&d.to_le_bytes());
    put(&(scans.clone().count() as u32).to_le_bytes());
    for s in scans {
        put(&(s.points.len() as u32).to_le_bytes());
        for v in s.points.iter().flatten().chain(s.descriptors) {
            put(&v.to_le_bytes());
        }
    }
    let crc = crc32(&out[..at]);
    out[at..at + 4].copy_from_slice(&crc.to_le_bytes());
    Ok(at + 4)
}
