//! The model blob: round trips, and every kind of damage decodes to an error.

use flashmix_core::blob::{self, BlobError, EncodeError, FORMAT, InputSource};
use flashmix_core::frame::{self, Fault, FrameError};
use flashmix_core::model::{ModelConfig, Precision, TensorId};
use flashmix_core::{Blob, Regressor};
use proptest::prelude::*;

const TINY: ModelConfig = ModelConfig {
    points: 6,
    channels: 4,
    mixer_layers: 1,
    token_hidden: 5,
    channel_hidden: 3,
    descriptor: 8,
    predictor_depth: 2,
    predictor_width: 7,
    regions: 0,
};

/// Deterministic parameters; standard deviations and the translation scale positive.
fn params(cfg: &ModelConfig) -> Vec<f32> {
    let mut out = Vec::new();
    cfg.for_each_tensor::<()>(|id, spec| {
        let positive = matches!(id, TensorId::InputStd | TensorId::TranslationScale);
        for _ in 0..spec.param_len() {
            let i = out.len();
            let v = ((i * 7919 % 1000) as f32 / 500.0 - 1.0) * 0.3;
            out.push(if positive { v.abs() + 0.1 } else { v });
        }
        Ok(())
    })
    .unwrap();
    out
}

fn source() -> InputSource {
    InputSource::new("geometric", 0x1234_5678_9abc_def0, 42)
}

fn encode(cfg: &ModelConfig, p: Precision, params: &[f32]) -> Vec<u8> {
    let scales = vec![0.02; cfg.linear_count()];
    let mut out = vec![0u8; blob::encoded_len(cfg, p, &source()).unwrap()];
    blob::encode(cfg, p, &source(), params, &scales, &mut out).unwrap();
    out
}

fn blob_of(cfg: &ModelConfig, p: Precision) -> Vec<u8> {
    encode(cfg, p, &params(cfg))
}

/// Offset of `id`'s first value in the flat parameter vector.
fn offset_of(cfg: &ModelConfig, want: TensorId) -> usize {
    let mut at = 0;
    let mut found = None;
    cfg.for_each_tensor::<()>(|id, spec| {
        if id == want {
            found = Some(at);
        }
        at += spec.param_len();
        Ok(())
    })
    .unwrap();
    found.unwrap()
}

#[test]
fn the_input_source_round_trips() {
    let bytes = blob_of(&TINY, Precision::Int8);
    let b = Blob::new_checked(&bytes).unwrap();
    assert_eq!(b.source, source());
    assert_eq!(b.source.backbone_id(), "geometric");
    assert_eq!(InputSource::default().backbone_id(), "");
    // Ids longer than the field are cut, never rejected.
    assert_eq!(
        InputSource::new("a-very-long-backbone-name", 0, 0).backbone_id(),
        "a-very-long-back"
    );
}

#[test]
fn values_are_checked_not_only_bytes() {
    // NaN in a LayerNorm gain, a negative standard deviation, a negative translation
    // scale: each has a valid checksum and is refused, naming the tensor.
    let cases = [
        (
            TensorId::AggregateNorm(flashmix_core::model::NormPart::Gain),
            f32::NAN,
        ),
        (TensorId::InputStd, -1.0),
        (TensorId::TranslationScale, -1.0),
        (TensorId::Head, f32::INFINITY),
    ];
    for (id, v) in cases {
        for p in [Precision::F32, Precision::F16, Precision::Int8] {
            let mut w = params(&TINY);
            w[offset_of(&TINY, id)] = v;
            // encode refuses non-finite parameters itself; write them through a finite
            // blob patched afterwards.
            if !v.is_finite() {
                assert!(matches!(
                    blob::encode(
                        &TINY,
                        p,
                        &source(),
                        &w,
                        &vec![0.02; TINY.linear_count()],
                        &mut [0u8; 1 << 16]
                    ),
                    Err(EncodeError::NonFinite { .. })
                ));
                continue;
            }
            let bytes = encode(&TINY, p, &w);
            let e = Blob::new_checked(&bytes).unwrap_err();
            assert_eq!(
                e,
                BlobError::BadStatistic {
                    tensor: id,
                    index: 0
                },
                "{id} {p:?}"
            );
            assert!(e.to_string().contains(&id.to_string()), "{e}");
        }
    }
    // A spread of 0 (or below MIN_INPUT_STD) would divide a varying input by 1e-6: the
    // blob is refused, naming the tensor; a channel constant in training is exported
    // with a spread of 1, a valid model whose pose stays finite.
    for p in [Precision::F32, Precision::F16, Precision::Int8] {
        for tiny in [0.0, flashmix_core::infer::MIN_INPUT_STD / 2.0] {
            let mut w = params(&TINY);
            w[offset_of(&TINY, TensorId::InputStd)] = tiny;
            let e = Blob::new_checked(&encode(&TINY, p, &w)).unwrap_err();
            assert_eq!(
                e,
                BlobError::BadStatistic {
                    tensor: TensorId::InputStd,
                    index: 0
                }
            );
            assert!(e.to_string().contains("spread of 1"), "{e}");
        }
        let mut w = params(&TINY);
        w[offset_of(&TINY, TensorId::InputStd)] = 1.0;
        let bytes = encode(&TINY, p, &w);
        let b = Blob::new_checked(&bytes).unwrap();
        let r = flashmix_core::Regressor::new(&b).unwrap();
        let tokens = vec![0.5f32; TINY.m() * TINY.d()];
        let mut scratch = vec![0.0f32; TINY.forward_scratch_len()];
        let e = r.forward(&tokens, &mut scratch, &mut ()).unwrap();
        assert!(e.pose.translation.iter().all(|v| v.is_finite()), "{p:?}");
    }
    // A NaN patched into the stored bytes of an f32 blob (checksum recomputed).
    let mut bytes = blob_of(&TINY, Precision::F32);
    let b = Blob::new_checked(&bytes).unwrap();
    let start = b.payload.as_ptr() as usize - bytes.as_ptr() as usize;
    let at = start + 4 * offset_of(&TINY, TensorId::TokenIn(0));
    bytes[at..at + 4].copy_from_slice(&f32::NAN.to_le_bytes());
    let n = bytes.len();
    let crc = frame::crc32(&bytes[..n - 4]);
    bytes[n - 4..].copy_from_slice(&crc.to_le_bytes());
    assert_eq!(
        Blob::new_checked(&bytes).unwrap_err(),
        BlobError::NonFinite {
            tensor: TensorId::TokenIn(0),
            index: 0
        }
    );
}

#[test]
fn errors_read_as_sentences() {
    let frame = |fault| {
        BlobError::Frame(FrameError {
            format: FORMAT,
            fault,
        })
    };
    let e = frame(Fault::Checksum {
        stored: 1,
        computed: 2,
    });
    assert_eq!(
        e.to_string(),
        "the model blob is damaged: its CRC-32 is 00000001, its bytes give 00000002"
    );
    let e = frame(Fault::Version { found: 1 });
    assert!(e.to_string().contains("flashmix export"), "{e}");
    assert_eq!(
        frame(Fault::BadMagic).to_string(),
        "not a FlashMix model blob (no FMXB magic)"
    );
}

#[test]
fn round_trip_every_precision() {
    for p in [Precision::F32, Precision::F16, Precision::Int8] {
        let bytes = blob_of(&TINY, p);
        let b = Blob::new_checked(&bytes).unwrap();
        assert_eq!(b.config, TINY);
        assert_eq!(b.precision, p);
        assert_eq!(b.payload.len(), TINY.payload_len(p));
        assert_eq!(b.checksum, frame::crc32(&bytes[..bytes.len() - 4]));
        // The payload is borrowed in place, not copied.
        let start = b.payload.as_ptr() as usize - bytes.as_ptr() as usize;
        assert!(start < 80 && start + b.payload.len() == bytes.len() - 4);
        Regressor::new(&b).unwrap();
    }
}

#[test]
fn f32_payload_holds_the_parameters_in_layout_order() {
    let bytes = blob_of(&TINY, Precision::F32);
    let b = Blob::new_checked(&bytes).unwrap();
    let stored: Vec<f32> = b
        .payload
        .chunks_exact(4)
        .map(|c| f32::from_le_bytes(c.try_into().unwrap()))
        .collect();
    assert_eq!(stored, params(&TINY));
}

#[test]
fn known_header_bytes() {
    let bytes = blob_of(&TINY, Precision::Int8);
    // The frame: magic, version 5, reserved 0, the payload's length.
    assert_eq!(&bytes[..4], b"FMXB");
    assert_eq!(&bytes[4..8], &[5, 0, 0, 0]);
    let len = u64::from_le_bytes(bytes[8..16].try_into().unwrap());
    assert_eq!(len as usize, bytes.len() - frame::OVERHEAD);
    // config as varints: 6, 4, 1, 5, 3, 8, 2, 7, regions 0; precision Int8 = variant 2
    assert_eq!(&bytes[16..26], &[6, 4, 1, 5, 3, 8, 2, 7, 0, 2]);
}

#[test]
fn wrong_magic_version_and_config_are_named() {
    let fault = |bytes: &[u8]| match Blob::new_checked(bytes) {
        Err(BlobError::Frame(e)) => Some(e.fault),
        _ => None,
    };
    let mut bytes = blob_of(&TINY, Precision::F32);
    bytes[0] = b'X';
    assert_eq!(fault(&bytes), Some(Fault::BadMagic));

    let mut bytes = blob_of(&TINY, Precision::F32);
    bytes[4] = 1;
    assert_eq!(fault(&bytes), Some(Fault::Version { found: 1 }));
    // A blob from before the framing: version 4 as one byte, the config after it.
    let mut old = b"FMXB".to_vec();
    old.extend_from_slice(&[4, 0x80, 0x01, 0x20]);
    old.resize(64, 0);
    assert_eq!(fault(&old), Some(Fault::Version { found: 4 }));
    let e = Blob::new_checked(&old).unwrap_err().to_string();
    assert!(
        e.contains("version 4") && e.contains("flashmix export"),
        "{e}"
    );

    // A config the core refuses, with a valid checksum.
    let mut bytes = blob_of(&TINY, Precision::F32);
    bytes[22] = 0; // predictor_depth = 0
    let n = bytes.len();
    let crc = frame::crc32(&bytes[..n - 4]);
    bytes[n - 4..].copy_from_slice(&crc.to_le_bytes());
    assert!(matches!(
        Blob::new_checked(&bytes).unwrap_err(),
        BlobError::InvalidConfig(_)
    ));

    // Dimensions that disagree with the payload, with a valid checksum.
    let mut bytes = blob_of(&TINY, Precision::F32);
    bytes[23] = 8; // predictor_width 7 -> 8
    let crc = frame::crc32(&bytes[..n - 4]);
    bytes[n - 4..].copy_from_slice(&crc.to_le_bytes());
    assert!(matches!(
        Blob::new_checked(&bytes).unwrap_err(),
        BlobError::PayloadLength { .. }
    ));
}

#[test]
fn every_truncation_is_an_error() {
    for p in [Precision::F32, Precision::Int8] {
        let bytes = blob_of(&TINY, p);
        for len in 0..bytes.len() {
            assert!(
                Blob::new_checked(&bytes[..len]).is_err(),
                "length {len} decoded"
            );
        }
    }
}

#[test]
fn encode_rejects_bad_input() {
    let cfg = TINY;
    let src = source();
    let mut out = vec![0u8; blob::encoded_len(&cfg, Precision::Int8, &src).unwrap()];
    let mut p = params(&cfg);
    let scales = vec![0.02; cfg.linear_count()];
    assert!(matches!(
        blob::encode(&cfg, Precision::F32, &src, &p[1..], &[], &mut out),
        Err(EncodeError::ParamLength { .. })
    ));
    assert!(matches!(
        blob::encode(&cfg, Precision::Int8, &src, &p, &scales[1..], &mut out),
        Err(EncodeError::ScaleCount { .. })
    ));
    assert!(matches!(
        blob::encode(&cfg, Precision::Int8, &src, &p, &scales, &mut out[1..]),
        Err(EncodeError::OutputTooSmall { .. })
    ));
    p[3] = f32::NAN;
    assert_eq!(
        blob::encode(&cfg, Precision::F32, &src, &p, &[], &mut out),
        Err(EncodeError::NonFinite { index: 3 })
    );
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(2000))]

    #[test]
    fn byte_flips_never_panic(flips in prop::collection::vec((any::<usize>(), 1u8..=255), 1..4),
                              int8 in any::<bool>()) {
        let p = if int8 { Precision::Int8 } else { Precision::F32 };
        let mut bytes = blob_of(&TINY, p);
        let n = bytes.len();
        for (pos, x) in flips {
            bytes[pos % n] ^= x;
        }
        // Either an error, or (checksum collision) a model that still runs.
        if let Ok(b) = Blob::new_checked(&bytes) {
            let r = Regressor::new(&b).unwrap();
            let mut scratch = vec![0.0; b.config.forward_scratch_len()];
            let tokens = vec![0.5; b.config.m() * b.config.d()];
            r.forward(&tokens, &mut scratch, &mut ()).unwrap();
        }
    }

    #[test]
    fn arbitrary_bytes_never_panic(bytes in prop::collection::vec(any::<u8>(), 0..200)) {
        let _ = Blob::new_checked(&bytes);
        let mut with_magic = FORMAT.magic.to_vec();
        with_magic.extend_from_slice(&bytes);
        let _ = Blob::new_checked(&with_magic);
    }
}
