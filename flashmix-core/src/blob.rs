//! The model blob: what `flashmix export` writes and a board flashes.
//!
//! ```text
//! frame "FMXB" v5 ( postcard( ModelConfig, Precision, InputSource, payload: &[u8] ) )
//! ```
//!
//! in the project's one framing ([`crate::frame`]: magic, version, length, CRC-32). The
//! payload holds the tensors in the order of [`ModelConfig::for_each_tensor`], each laid
//! out as [`crate::model::TensorSpec::stored_len`] says: vectors as little-endian f32; a
//! linear layer as its weights (f32, f16 or i8, row-major), its f32 bias, and for int8 one
//! f32 scale per row and the f32 scale of its input.
//!
//! [`Blob::new_checked`] validates everything once (the frame, postcard structure, config
//! limits, payload length, values) and then borrows the payload: nothing is copied, so on
//! a board the weights are read from flash. Every failure is a [`BlobError`]; no input
//! makes it panic.

use crate::frame::{CRC_LEN, Fault, Format, FrameError, HEADER_LEN, OVERHEAD};
use crate::model::{ConfigError, ModelConfig, Precision, TensorId, TensorSpec};
use crate::quant;
use serde::{Deserialize, Serialize};

/// The blob's format: its magic and the version this core reads and writes.
pub const FORMAT: Format = Format {
    name: "model blob",
    magic: *b"FMXB",
    version: 5,
    remake: "export the model again with `flashmix export`",
};

/// Why bytes are not a usable model blob.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum BlobError {
    /// The frame is damaged or of another format or version.
    Frame(FrameError),
    /// A tensor runs past the payload (a config the payload length should have refused).
    Truncated,
    /// The header does not decode (postcard error), or bytes follow the payload.
    Malformed,
    /// The config is outside the limits the core supports.
    InvalidConfig(ConfigError),
    /// The payload length does not match the config's dimensions.
    PayloadLength {
        /// Bytes the config needs.
        expected: usize,
        /// Bytes present.
        found: usize,
    },
    /// A stored value is NaN or infinite.
    NonFinite {
        /// The tensor holding it.
        tensor: TensorId,
        /// Index of the value within the tensor (weights, then bias, then scales).
        index: usize,
    },
    /// A standard deviation or scale that must be positive is not.
    BadStatistic {
        /// The tensor holding it.
        tensor: TensorId,
        /// Index of the value within the tensor.
        index: usize,
    },
    /// Internal capacity exceeded (a config the limits should have refused).
    Config,
}

/// Bytes of a backbone id in [`InputSource`].
pub const BACKBONE_ID_LEN: usize = 16;

/// What made the descriptors a model reads: the frozen backbone (its id and the hash of
/// its settings) and the front end before it (preprocessing and the sampling rule). A
/// host refuses to feed a model descriptors from any other source.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct InputSource {
    /// The backbone's id, UTF-8, zero-padded (`geometric`, `learned`); all zero if
    /// unknown.
    pub backbone: [u8; BACKBONE_ID_LEN],
    /// Hash of the backbone's settings and weights.
    pub backbone_hash: u64,
    /// Hash of the preprocessing settings (range, ground cut, voxel size).
    pub preprocess_hash: u64,
}

impl InputSource {
    /// A source from a backbone id (cut to [`BACKBONE_ID_LEN`] bytes) and the hashes.
    pub fn new(backbone: &str, backbone_hash: u64, preprocess_hash: u64) -> Self {
        let mut id = [0u8; BACKBONE_ID_LEN];
        let n = backbone.len().min(BACKBONE_ID_LEN);
        id[..n].copy_from_slice(&backbone.as_bytes()[..n]);
        InputSource {
            backbone: id,
            backbone_hash,
            preprocess_hash,
        }
    }

    /// The backbone id as text (empty if unknown or not UTF-8).
    pub fn backbone_id(&self) -> &str {
        let n = self
            .backbone
            .iter()
            .position(|&b| b == 0)
            .unwrap_or(BACKBONE_ID_LEN);
        core::str::from_utf8(&self.backbone[..n]).unwrap_or("")
    }
}

#[derive(Serialize, Deserialize)]
struct Header {
    config: ModelConfig,
    precision: Precision,
    source: InputSource,
}

#[derive(Serialize, Deserialize)]
struct Repr<'a> {
    header: Header,
    #[serde(borrow)]
    payload: &'a [u8],
}

/// A validated blob: its config and precision, and the payload it borrows.
#[derive(Clone, Copy, Debug)]
pub struct Blob<'a> {
    /// The network's shape.
    pub config: ModelConfig,
    /// How linear weights are stored.
    pub precision: Precision,
    /// What made the descriptors the model reads.
    pub source: InputSource,
    /// The tensors (see the module docs), borrowed from the input bytes.
    pub payload: &'a [u8],
    /// The CRC-32 the blob carries (and matches).
    pub checksum: u32,
}

impl<'a> Blob<'a> {
    /// Checks `bytes` and borrows its payload.
    pub fn new_checked(bytes: &'a [u8]) -> Result<Self, BlobError> {
        let body = FORMAT
            .open(bytes)
            .map_err(|e| BlobError::Frame(legacy_version(e, bytes)))?;
        let tail = &bytes[bytes.len() - CRC_LEN..];
        let stored = u32::from_le_bytes([tail[0], tail[1], tail[2], tail[3]]);
        let (repr, rest) =
            postcard::take_from_bytes::<Repr<'a>>(body).map_err(|_| BlobError::Malformed)?;
        if !rest.is_empty() {
            return Err(BlobError::Malformed);
        }
        let Header {
            config,
            precision,
            source,
            ..
        } = repr.header;
        config.validate().map_err(BlobError::InvalidConfig)?;
        let expected = config.payload_len(precision);
        if repr.payload.len() != expected {
            return Err(BlobError::PayloadLength {
                expected,
                found: repr.payload.len(),
            });
        }
        check_values(&config, precision, repr.payload)?;
        Ok(Blob {
            config,
            precision,
            source,
            payload: repr.payload,
            checksum: stored,
        })
    }
}

/// Blobs from before the framing (versions 1 to 4) held their version as one byte at byte
/// 4, the config after it: such a blob is named by that version, not by the two bytes a
/// frame's version is.
fn legacy_version(mut e: FrameError, bytes: &[u8]) -> FrameError {
    if let (Fault::Version { .. }, Some(&v)) = (e.fault, bytes.get(4)) {
        if (1..FORMAT.version).contains(&u16::from(v)) {
            e.fault = Fault::Version {
                found: u16::from(v),
            };
        }
    }
    e
}

/// The little-endian f32s of `bytes`.
fn f32s(bytes: &[u8]) -> impl Iterator<Item = f32> + '_ {
    bytes
        .chunks_exact(4)
        .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
}

/// Every stored value finite; standard deviations at least
/// [`crate::infer::MIN_INPUT_STD`] (a channel constant in training is stored with 1: a
/// smaller spread would amplify the channel's every change at run time), the translation
/// scale and the int8 scales positive (an int8 input scale may be 0: dynamic). The
/// payload length was checked before.
fn check_values(config: &ModelConfig, p: Precision, payload: &[u8]) -> Result<(), BlobError> {
    let mut at = 0;
    config.for_each_tensor(|id, spec| {
        let bytes = &payload[at..at + spec.stored_len(p)];
        at += bytes.len();
        let nonfinite = |index| BlobError::NonFinite { tensor: id, index };
        let bad = |index| BlobError::BadStatistic { tensor: id, index };
        match spec {
            TensorSpec::Vector { .. } => {
                for (i, v) in f32s(bytes).enumerate() {
                    if !v.is_finite() {
                        return Err(nonfinite(i));
                    }
                    let out_of_range = match id {
                        TensorId::InputStd => v < crate::infer::MIN_INPUT_STD,
                        TensorId::TranslationScale => v <= 0.0,
                        _ => false,
                    };
                    if out_of_range {
                        return Err(bad(i));
                    }
                }
            }
            TensorSpec::Linear { rows, cols } => {
                let (w, rest) = bytes.split_at(rows * cols * p.weight_bytes());
                let weights = match p {
                    Precision::F32 => f32s(w).position(|v| !v.is_finite()),
                    Precision::F16 => w
                        .chunks_exact(2)
                        .position(|c| !half::f16::from_le_bytes([c[0], c[1]]).is_finite()),
                    Precision::Int8 => None,
                };
                if let Some(i) = weights {
                    return Err(nonfinite(i));
                }
                let n = rows * cols;
                for (i, v) in f32s(rest).enumerate() {
                    if !v.is_finite() {
                        return Err(nonfinite(n + i));
                    }
                    // Int8: bias, row scales (> 0 unless the row is all zero), input scale.
                    if v < 0.0 && i >= rows {
                        return Err(bad(n + i));
                    }
                }
            }
        }
        Ok(())
    })
}

/// Why a model could not be encoded.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum EncodeError {
    /// The config is outside the supported limits.
    InvalidConfig(ConfigError),
    /// The flat parameter vector has the wrong length.
    ParamLength {
        /// `config.param_count()`.
        expected: usize,
        /// Length given.
        given: usize,
    },
    /// An int8 model needs one input scale per linear layer.
    ScaleCount {
        /// `config.linear_count()`.
        expected: usize,
        /// Scales given.
        given: usize,
    },
    /// A parameter or scale is NaN or infinite.
    NonFinite {
        /// Index into the parameter vector (or, past it, into the scales).
        index: usize,
    },
    /// The output buffer is too small.
    OutputTooSmall {
        /// Bytes needed ([`encoded_len`]).
        needed: usize,
        /// Bytes given.
        given: usize,
    },
    /// postcard could not write the header.
    Header,
}

fn header(config: ModelConfig, precision: Precision, source: InputSource) -> Header {
    Header {
        config,
        precision,
        source,
    }
}

/// Bytes of postcard's varint for `v`.
fn varint_len(mut v: usize) -> usize {
    let mut n = 1;
    while v >= 0x80 {
        v >>= 7;
        n += 1;
    }
    n
}

/// Exact size of the blob of `config` at `precision`.
pub fn encoded_len(
    config: &ModelConfig,
    precision: Precision,
    source: &InputSource,
) -> Result<usize, EncodeError> {
    config.validate().map_err(EncodeError::InvalidConfig)?;
    let h = postcard::experimental::serialized_size(&header(*config, precision, *source))
        .map_err(|_| EncodeError::Header)?;
    let p = config.payload_len(precision);
    Ok(OVERHEAD + h + varint_len(p) + p)
}

/// Writes the blob of a model given as its flat f32 parameter vector (the order of
/// [`ModelConfig::for_each_tensor`], each linear's weights row-major then its bias).
///
/// `input_scales` (int8 only; ignored otherwise) holds one calibrated input scale per
/// linear layer, in order. Returns the number of bytes written.
pub fn encode(
    config: &ModelConfig,
    precision: Precision,
    source: &InputSource,
    params: &[f32],
    input_scales: &[f32],
    out: &mut [u8],
) -> Result<usize, EncodeError> {
    let needed = encoded_len(config, precision, source)?;
    if params.len() != config.param_count() {
        return Err(EncodeError::ParamLength {
            expected: config.param_count(),
            given: params.len(),
        });
    }
    if precision == Precision::Int8 && input_scales.len() != config.linear_count() {
        return Err(EncodeError::ScaleCount {
            expected: config.linear_count(),
            given: input_scales.len(),
        });
    }
    if let Some(i) = params.iter().position(|v| !v.is_finite()) {
        return Err(EncodeError::NonFinite { index: i });
    }
    if precision == Precision::Int8 {
        if let Some(i) = input_scales.iter().position(|v| !v.is_finite() || *v < 0.0) {
            return Err(EncodeError::NonFinite {
                index: params.len() + i,
            });
        }
    }
    if out.len() < needed {
        return Err(EncodeError::OutputTooSmall {
            needed,
            given: out.len(),
        });
    }
    let out = &mut out[..needed];
    let inner = &mut out[HEADER_LEN..needed - CRC_LEN];
    let h = postcard::to_slice(&header(*config, precision, *source), inner)
        .map_err(|_| EncodeError::Header)?
        .len();
    let payload_len = config.payload_len(precision);
    let v = postcard::to_slice(&payload_len, &mut inner[h..])
        .map_err(|_| EncodeError::Header)?
        .len();
    write_payload(config, precision, params, input_scales, &mut inner[h + v..]);
    let inner_len = inner.len() as u64;
    out[..HEADER_LEN].copy_from_slice(&FORMAT.header(inner_len));
    Format::seal(out);
    Ok(needed)
}

fn put_f32s(values: &[f32], out: &mut [u8]) {
    for (c, v) in out.chunks_exact_mut(4).zip(values) {
        c.copy_from_slice(&v.to_le_bytes());
    }
}

/// The payload, tensor by tensor; lengths were checked by the caller.
fn write_payload(
    config: &ModelConfig,
    precision: Precision,
    params: &[f32],
    input_scales: &[f32],
    out: &mut [u8],
) {
    let (mut p, mut o, mut k) = (0usize, 0usize, 0usize);
    let _ = config.for_each_tensor::<()>(|_, t| {
        let dst = &mut out[o..o + t.stored_len(precision)];
        let src = &params[p..p + t.param_len()];
        match t {
            TensorSpec::Vector { .. } => put_f32s(src, dst),
            TensorSpec::Linear { rows, cols } => {
                let (w, b) = src.split_at(rows * cols);
                let wb = rows * cols * precision.weight_bytes();
                let (dw, rest) = dst.split_at_mut(wb);
                let (db, rest) = rest.split_at_mut(4 * rows);
                put_f32s(b, db);
                match precision {
                    Precision::F32 => put_f32s(w, dw),
                    Precision::F16 => {
                        for (c, &v) in dw.chunks_exact_mut(2).zip(w) {
                            c.copy_from_slice(&half::f16::from_f32(v).to_bits().to_le_bytes());
                        }
                    }
                    Precision::Int8 => {
                        let (ds, di) = rest.split_at_mut(4 * rows);
                        for (r, (qrow, wrow)) in dw
                            .chunks_exact_mut(cols)
                            .zip(w.chunks_exact(cols))
                            .enumerate()
                        {
                            let s = quant::quantize_row(wrow, qrow);
                            ds[4 * r..4 * r + 4].copy_from_slice(&s.to_le_bytes());
                        }
                        di.copy_from_slice(&input_scales[k].to_le_bytes());
                    }
                }
                k += 1;
            }
        }
        p += t.param_len();
        o += t.stored_len(precision);
        Ok(())
    });
}
