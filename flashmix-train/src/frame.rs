//! The project's one file framing ([`flashmix_core::frame`]) for files built in memory:
//! a payload framed into a `Vec`, and written atomically.

use flashmix_core::frame::{Format, OVERHEAD};
use std::path::Path;

/// The frame of `payload` as `format`.
pub fn encode(format: &Format, payload: &[u8]) -> Vec<u8> {
    let mut out = vec![0; payload.len() + OVERHEAD];
    let n = format.encode_into(payload, &mut out);
    debug_assert_eq!(n, Some(out.len()));
    out
}

/// Writes the frame of `payload` as `format` to `path` atomically.
pub fn write(path: &Path, format: &Format, payload: &[u8]) -> std::io::Result<()> {
    crate::atomic::write(path, &encode(format, payload))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_encoded_frame_opens_to_its_payload() {
        let f = Format {
            name: "test file",
            magic: *b"FMXT",
            version: 1,
            remake: "write it again",
        };
        let bytes = encode(&f, b"payload");
        assert_eq!(f.open(&bytes), Ok(&b"payload"[..]));
        let d = tempfile::tempdir().unwrap();
        let p = d.path().join("t.bin");
        write(&p, &f, b"payload").unwrap();
        assert_eq!(std::fs::read(&p).unwrap(), bytes);
    }
}
