//! The learned backbone's safetensors loader, on weights this test writes.
#![cfg(feature = "learned")]

use flashmix_host::backbone::{Backbone, Learned, LearnedError};
use safetensors::{Dtype, tensor::TensorView};
use std::collections::HashMap;
use std::path::Path;

fn bytes(v: &[f32]) -> Vec<u8> {
    v.iter().flat_map(|x| x.to_le_bytes()).collect()
}

/// h1 = 2, h2 = 2, d = 3, with weights simple enough to compute by hand.
fn weights(k: &str, head_cols: usize) -> Vec<u8> {
    let sa0_w = bytes(&[1.0, 0.0, 0.0, 0.0, 1.0, 0.0]); // h1 = (dx, dy) after ReLU
    let sa0_b = bytes(&[0.0, 0.0]);
    let sa1_w = bytes(&[1.0, 0.0, 0.0, 1.0]); // identity
    let sa1_b = bytes(&[0.0, 0.0]);
    let head_w: Vec<f32> = (0..3 * head_cols)
        .map(|i| if i % (head_cols + 1) == 0 { 1.0 } else { 0.0 })
        .collect();
    let head_w = bytes(&head_w);
    let head_b = bytes(&[0.0, 0.0, 0.5]);
    let t =
        |shape: Vec<usize>, data: &'static [u8]| TensorView::new(Dtype::F32, shape, data).unwrap();
    let leak = |v: Vec<u8>| -> &'static [u8] { Box::leak(v.into_boxed_slice()) };
    let tensors = vec![
        ("sa.0.weight", t(vec![2, 3], leak(sa0_w))),
        ("sa.0.bias", t(vec![2], leak(sa0_b))),
        ("sa.1.weight", t(vec![2, 2], leak(sa1_w))),
        ("sa.1.bias", t(vec![2], leak(sa1_b))),
        ("head.weight", t(vec![3, head_cols], leak(head_w))),
        ("head.bias", t(vec![3], leak(head_b))),
    ];
    let meta = HashMap::from([("k".to_string(), k.to_string())]);
    safetensors::serialize(tensors, Some(meta)).unwrap()
}

#[test]
fn loads_and_computes_the_documented_network() {
    let d = tempfile::tempdir().unwrap();
    let path = d.path().join("backbone.safetensors");
    std::fs::write(&path, weights("3", 5)).unwrap();
    let bb = Learned::load(&path).unwrap();
    assert_eq!((bb.id(), bb.channels()), ("learned", 3));
    let pts = [
        [0.0, 0.0, 0.0],
        [1.0, 0.0, 0.0],
        [0.0, 2.0, 0.0],
        [9.0, 9.0, 9.0],
    ];
    let mut out = vec![0.0; 3];
    bb.describe(&pts, &[0], &mut out);
    // k = 3 neighbours of the origin: itself, (1,0,0), (0,2,0): g = (max dx, max dy) = (1, 2);
    // head = identity on [g, p] rows 0, 1, 2 -> (g0, g1, p_x + 0.5).
    assert_eq!(out, vec![1.0, 2.0, 0.5]);
    let other = Learned::from_bytes(&weights("4", 5), Path::new("x")).unwrap();
    assert_ne!(bb.config_hash(), other.config_hash());
}

#[test]
fn bad_weight_files_are_named_errors() {
    let d = tempfile::tempdir().unwrap();
    let path = d.path().join("bad.safetensors");
    std::fs::write(&path, weights("3", 4)).unwrap(); // head needs h2 + 3 = 5 columns
    let e = Learned::load(&path).unwrap_err();
    assert!(matches!(e, LearnedError::Tensor { .. }), "{e}");
    assert!(
        e.to_string().contains("bad.safetensors") && e.to_string().contains("head.weight"),
        "{e}"
    );
    std::fs::write(&path, b"garbage").unwrap();
    assert!(matches!(
        Learned::load(&path).unwrap_err(),
        LearnedError::Format { .. }
    ));
    std::fs::write(&path, weights("zero", 5)).unwrap();
    assert!(
        Learned::load(&path)
            .unwrap_err()
            .to_string()
            .contains("metadata k")
    );
}
