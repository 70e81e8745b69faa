//! The scan set format: round trips, and every damaged or misaligned input is a typed
//! error, never a panic.

use flashmix_core::frame::Fault;
use flashmix_core::scans::{self, ScanSet, ScanSetError, ScanView};
use proptest::prelude::*;

/// Bytes in a `u32` buffer, so that they start 4-byte aligned.
fn aligned(bytes: &[u8]) -> Vec<u32> {
    let mut v = vec![0u32; bytes.len().div_ceil(4)];
    bytemuck::cast_slice_mut::<u32, u8>(&mut v)[..bytes.len()].copy_from_slice(bytes);
    v
}

fn encode(d: u16, scans: &[(Vec<[f32; 3]>, Vec<f32>)]) -> Vec<u8> {
    let views = scans.iter().map(|(p, q)| ScanView {
        points: p,
        descriptors: q,
    });
    let len = scans::encoded_len(scans.iter().map(|s| s.0.len()), d as usize).unwrap();
    let mut out = vec![0u8; len];
    assert_eq!(scans::encode(d, views, &mut out).unwrap(), len);
    out
}

fn sample(d: usize, sizes: &[usize]) -> Vec<(Vec<[f32; 3]>, Vec<f32>)> {
    sizes
        .iter()
        .enumerate()
        .map(|(s, &n)| {
            let p = (0..n)
                .map(|i| [i as f32, -(s as f32), 0.5 * i as f32])
                .collect();
            let q = (0..n * d).map(|i| (i as f32).sin() + s as f32).collect();
            (p, q)
        })
        .collect()
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 64, ..ProptestConfig::default() })]

    #[test]
    fn round_trips(d in 1u16..40, sizes in proptest::collection::vec(0usize..50, 0..5)) {
        let scans = sample(d as usize, &sizes);
        let bytes = encode(d, &scans);
        let words = aligned(&bytes);
        let set = ScanSet::new_checked(&bytemuck::cast_slice(&words)[..bytes.len()]).unwrap();
        prop_assert_eq!(set.channels, d as usize);
        prop_assert_eq!(set.count, sizes.len());
        let back: Vec<_> = set.iter().collect();
        prop_assert_eq!(back.len(), scans.len());
        for (v, (p, q)) in back.iter().zip(&scans) {
            prop_assert_eq!(v.points, &p[..]);
            prop_assert_eq!(v.descriptors, &q[..]);
        }
    }

    #[test]
    fn byte_flips_are_errors(at in 0usize..10_000, bit in 0u8..8) {
        let bytes = encode(4, &sample(4, &[7, 3]));
        let mut bad = bytes.clone();
        let at = at % bad.len();
        bad[at] ^= 1 << bit;
        let words = aligned(&bad);
        prop_assert!(ScanSet::new_checked(&bytemuck::cast_slice(&words)[..bad.len()]).is_err());
    }
}

#[test]
fn every_truncation_is_an_error() {
    let bytes = encode(3, &sample(3, &[5, 0, 2]));
    let words = aligned(&bytes);
    let all: &[u8] = bytemuck::cast_slice(&words);
    for len in 0..bytes.len() {
        assert!(ScanSet::new_checked(&all[..len]).is_err(), "length {len}");
    }
    assert!(ScanSet::new_checked(&all[..bytes.len()]).is_ok());
}

#[test]
fn named_errors() {
    let bytes = encode(3, &sample(3, &[5]));
    let check = |b: &[u8]| {
        let w = aligned(b);
        ScanSet::new_checked(&bytemuck::cast_slice(&w)[..b.len()]).map(|s| s.count)
    };
    let fault = |b: &[u8]| match check(b) {
        Err(ScanSetError::Frame(e)) => Some(e.fault),
        _ => None,
    };
    let mut b = bytes.clone();
    b[0] = b'X';
    assert_eq!(fault(&b), Some(Fault::BadMagic));
    let mut b = bytes.clone();
    b[4] = 9;
    assert_eq!(fault(&b), Some(Fault::Version { found: 9 }));
    let mut b = bytes.clone();
    let last = b.len() - 5;
    b[last] ^= 1;
    assert!(matches!(fault(&b), Some(Fault::Checksum { .. })));
    // The scan set's own header: d = 0, and the reserved field, behind a valid frame.
    for (at, v) in [(16, 0u8), (18, 1)] {
        let mut b = bytes.clone();
        b[at] = v;
        b[at + 1] = 0;
        flashmix_core::frame::Format::seal(&mut b);
        assert_eq!(check(&b), Err(ScanSetError::Malformed), "byte {at}");
    }
    // Misaligned: the same bytes one past a 4-byte boundary.
    let mut w = vec![0u32; bytes.len() / 4 + 2];
    let all: &mut [u8] = bytemuck::cast_slice_mut(&mut w);
    all[1..1 + bytes.len()].copy_from_slice(&bytes);
    assert_eq!(
        ScanSet::new_checked(&all[1..1 + bytes.len()]).map(|s| s.count),
        Err(ScanSetError::Misaligned)
    );
    // Writing: descriptors of the wrong length, too small a buffer.
    let p = [[0.0f32; 3]; 2];
    let q = [0.0f32; 5];
    let v = [ScanView {
        points: &p,
        descriptors: &q,
    }];
    let mut out = [0u8; 256];
    assert!(matches!(
        scans::encode(3, v.iter().copied(), &mut out),
        Err(ScanSetError::DescriptorLength {
            scan: 0,
            expected: 6,
            given: 5
        })
    ));
    let q = [0.0f32; 6];
    let v = [ScanView {
        points: &p,
        descriptors: &q,
    }];
    assert!(matches!(
        scans::encode(3, v.iter().copied(), &mut out[..10]),
        Err(ScanSetError::BufferTooSmall { .. })
    ));
}
