//! The one framing of every file the project writes (model blob, scan set, refine file,
//! checkpoint, and the footer of a buffer):
//!
//! ```text
//! magic [u8; 4] | version u16 | reserved u16 = 0 | payload length u64 | payload | CRC-32
//! ```
//!
//! All little-endian. The CRC-32 (ISO-HDLC, the zip/Ethernet CRC) covers every byte
//! before it, header included. The header is 16 bytes, so a payload whose copy starts
//! 8-byte aligned keeps that alignment. A format is its name, its magic and its version
//! ([`Format`]); [`Format::open`] checks a frame and borrows its payload, and
//! [`Format::encode_into`] (or [`Format::header`] and [`Format::seal`]) writes one
//! without an allocator. Every failure is a [`FrameError`] that names the format; no
//! input makes either panic.

/// Bytes before the payload.
pub const HEADER_LEN: usize = 16;
/// Bytes of the trailing checksum.
pub const CRC_LEN: usize = 4;
/// Bytes a frame adds to its payload.
pub const OVERHEAD: usize = HEADER_LEN + CRC_LEN;

/// Slice-by-16 tables: buffers and checkpoints are megabytes, read and written whole.
const CRC: crc::Crc<u32, crc::Table<16>> =
    crc::Crc::<u32, crc::Table<16>>::new(&crc::CRC_32_ISO_HDLC);

/// CRC-32 (ISO-HDLC) of `bytes`.
pub fn crc32(bytes: &[u8]) -> u32 {
    CRC.checksum(bytes)
}

/// A file format: what its frame says it is.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Format {
    /// What the file is, for messages (`model blob`).
    pub name: &'static str,
    /// Its first four bytes.
    pub magic: [u8; 4],
    /// The version this build reads and writes.
    pub version: u16,
    /// How to make a file of this version, for the message that refuses another
    /// version (`export the model again with ...`).
    pub remake: &'static str,
}

/// What is wrong with a frame.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum Fault {
    /// Shorter than a frame's header and checksum.
    Truncated {
        /// Bytes present.
        len: usize,
    },
    /// The first four bytes are not the format's magic.
    BadMagic,
    /// Written by another version of the format.
    Version {
        /// The version in the header.
        found: u16,
    },
    /// The reserved header field is not zero.
    Reserved {
        /// Its value.
        found: u16,
    },
    /// The header's payload length is not what the bytes hold (cut short, or bytes
    /// appended).
    Length {
        /// Payload bytes the header states.
        stated: u64,
        /// Payload bytes present.
        found: u64,
    },
    /// The stored checksum does not match the bytes.
    Checksum {
        /// Checksum stored.
        stored: u32,
        /// Checksum of the bytes.
        computed: u32,
    },
}

/// Why bytes are not a frame of a format.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct FrameError {
    /// The format the bytes were read as.
    pub format: Format,
    /// What is wrong.
    pub fault: Fault,
}

impl Format {
    /// The 16 header bytes of a frame around `payload_len` bytes.
    pub fn header(&self, payload_len: u64) -> [u8; HEADER_LEN] {
        let mut h = [0u8; HEADER_LEN];
        h[..4].copy_from_slice(&self.magic);
        h[4..6].copy_from_slice(&self.version.to_le_bytes());
        h[8..].copy_from_slice(&payload_len.to_le_bytes());
        h
    }

    /// Whether `bytes` start with this format's magic (however damaged the rest).
    pub fn is_magic(&self, bytes: &[u8]) -> bool {
        bytes.get(..4) == Some(&self.magic[..])
    }

    /// Checks the frame that `bytes` are (magic, version, reserved field, length,
    /// checksum) and borrows its payload.
    pub fn open<'a>(&self, bytes: &'a [u8]) -> Result<&'a [u8], FrameError> {
        let fail = |fault| FrameError {
            format: *self,
            fault,
        };
        let len = bytes.len();
        if len >= 4 && !self.is_magic(bytes) {
            return Err(fail(Fault::BadMagic));
        }
        if len < OVERHEAD {
            return Err(fail(Fault::Truncated { len }));
        }
        let u16_at = |at: usize| u16::from_le_bytes([bytes[at], bytes[at + 1]]);
        let version = u16_at(4);
        if version != self.version {
            return Err(fail(Fault::Version { found: version }));
        }
        let reserved = u16_at(6);
        if reserved != 0 {
            return Err(fail(Fault::Reserved { found: reserved }));
        }
        let mut stated = [0u8; 8];
        stated.copy_from_slice(&bytes[8..HEADER_LEN]);
        let stated = u64::from_le_bytes(stated);
        let found = (len - OVERHEAD) as u64;
        if stated != found {
            return Err(fail(Fault::Length { stated, found }));
        }
        let (body, tail) = bytes.split_at(len - CRC_LEN);
        let stored = u32::from_le_bytes([tail[0], tail[1], tail[2], tail[3]]);
        let computed = crc32(body);
        if stored != computed {
            return Err(fail(Fault::Checksum { stored, computed }));
        }
        Ok(&body[HEADER_LEN..])
    }

    /// Writes the frame of `payload` into `out`; returns the bytes written (`None` if
    /// `out` is shorter than `payload.len() + OVERHEAD`).
    pub fn encode_into(&self, payload: &[u8], out: &mut [u8]) -> Option<usize> {
        let n = payload.len().checked_add(OVERHEAD)?;
        let out = out.get_mut(..n)?;
        out[..HEADER_LEN].copy_from_slice(&self.header(payload.len() as u64));
        out[HEADER_LEN..n - CRC_LEN].copy_from_slice(payload);
        Format::seal(out);
        Some(n)
    }

    /// Seals a frame whose header and payload fill `out` but for its last [`CRC_LEN`]
    /// bytes, writing the checksum there.
    pub fn seal(out: &mut [u8]) {
        let Some(at) = out.len().checked_sub(CRC_LEN) else {
            return;
        };
        let crc = crc32(&out[..at]);
        out[at..].copy_from_slice(&crc.to_le_bytes());
    }
}

impl core::fmt::Display for FrameError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        let Format {
            name,
            magic,
            version,
            remake,
        } = self.format;
        let magic = core::str::from_utf8(&magic).unwrap_or("?");
        match self.fault {
            Fault::Truncated { len } => write!(
                f,
                "the {name} is cut short: {len} bytes, fewer than the {OVERHEAD} of an empty frame"
            ),
            Fault::BadMagic => write!(f, "not a FlashMix {name} (no {magic} magic)"),
            Fault::Version { found } => write!(
                f,
                "{name} format version {found}, this build reads version {version} ({remake})"
            ),
            Fault::Reserved { found } => write!(
                f,
                "the {name}'s header is damaged: its reserved field is {found}, not 0"
            ),
            Fault::Length { stated, found } => write!(
                f,
                "the {name} holds {found} payload bytes, its header says {stated} (cut short or appended to)"
            ),
            Fault::Checksum { stored, computed } => write!(
                f,
                "the {name} is damaged: its CRC-32 is {stored:08x}, its bytes give {computed:08x}"
            ),
        }
    }
}

impl core::error::Error for FrameError {}

#[cfg(test)]
mod tests {
    use super::*;

    const TEST: Format = Format {
        name: "test file",
        magic: *b"FMXT",
        version: 3,
        remake: "write it again",
    };

    fn framed(payload: &[u8]) -> ([u8; 64], usize) {
        let mut out = [0u8; 64];
        let n = TEST.encode_into(payload, &mut out).unwrap();
        (out, n)
    }

    #[test]
    fn a_frame_round_trips_and_its_layout_is_the_documented_one() {
        let (out, n) = framed(b"hello");
        assert_eq!(n, 5 + OVERHEAD);
        assert_eq!(&out[..4], b"FMXT");
        assert_eq!(&out[4..8], &[3, 0, 0, 0]);
        assert_eq!(&out[8..16], &5u64.to_le_bytes());
        assert_eq!(TEST.open(&out[..n]), Ok(&b"hello"[..]));
        let crc = crc32(&out[..n - 4]);
        assert_eq!(&out[n - 4..n], &crc.to_le_bytes());
        let (empty, m) = framed(b"");
        assert_eq!(TEST.open(&empty[..m]), Ok(&b""[..]));
    }

    #[test]
    fn every_damage_is_named() {
        let (out, n) = framed(b"hello");
        let fault = |b: &[u8]| TEST.open(b).unwrap_err().fault;
        assert_eq!(fault(&out[..3]), Fault::Truncated { len: 3 });
        assert_eq!(fault(&out[..10]), Fault::Truncated { len: 10 });
        assert_eq!(fault(b"FMXS"), Fault::BadMagic);
        let mut v = out;
        v[4] = 4;
        assert_eq!(fault(&v[..n]), Fault::Version { found: 4 });
        let mut r = out;
        r[6] = 1;
        assert_eq!(fault(&r[..n]), Fault::Reserved { found: 1 });
        assert_eq!(
            fault(&out[..n - 1]),
            Fault::Length {
                stated: 5,
                found: 4
            }
        );
        let mut c = out;
        c[17] ^= 1;
        assert!(matches!(fault(&c[..n]), Fault::Checksum { .. }));
        // Every single-bit flip is caught, and none panics.
        for i in 0..n * 8 {
            let mut b = out;
            b[i / 8] ^= 1 << (i % 8);
            assert!(TEST.open(&b[..n]).is_err(), "bit {i}");
        }
    }

    #[test]
    fn a_short_output_is_refused_and_seal_matches_encode() {
        let mut small = [0u8; 10];
        assert_eq!(TEST.encode_into(b"hello", &mut small), None);
        let (out, n) = framed(b"hello");
        let mut again = [0u8; 25];
        again[..HEADER_LEN].copy_from_slice(&TEST.header(5));
        again[HEADER_LEN..21].copy_from_slice(b"hello");
        Format::seal(&mut again);
        assert_eq!(&again[..], &out[..n]);
    }
}
