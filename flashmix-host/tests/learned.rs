//! The learned backbone: its file format, the shipped weights, and training (seeded,
//! resumable, and better than the geometric descriptor at matching a surface across
//! traversals of a world it never saw).
#![cfg(feature = "learned")]

use flashmix_host::config::Config;
use flashmix_host::io::sim::world::WorldKind;
use flashmix_host::runs::backbone_training::{
    self, TrainError, TrainSettings, WorldSpec, checkpoint_path, matching_rates,
};
use flashmix_host::stages::backbone::learned::net::{Net, Shape};
use flashmix_host::stages::backbone::learned::{self as learned, SHIPPED};
use flashmix_host::stages::backbone::{Backbone, Choice, Geometric, Learned, LearnedError};
use flashmix_host::stages::preprocess::PreprocessConfig;
use indicatif::ProgressBar;
use sha2::{Digest, Sha256};
use std::ops::ControlFlow;
use std::path::Path;

/// The built-in default's cleaning, which the shipped weights were trained with.
fn default_preprocess() -> PreprocessConfig {
    Config::resolve(None).unwrap().preprocess
}

fn scan() -> Vec<[f32; 3]> {
    (0..600)
        .map(|i| {
            let a = i as f32 * 0.37;
            [
                a.sin() * 15.0,
                (i as f32 * 0.11).cos() * 15.0,
                (i % 9) as f32 * 0.3,
            ]
        })
        .collect()
}

#[test]
fn the_shipped_weights_are_the_recorded_file_and_load() {
    let readme =
        std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("weights/README.md"))
            .unwrap();
    let digest: String = Sha256::digest(SHIPPED)
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect();
    assert!(
        readme.contains(&digest),
        "weights/README.md does not record the SHA-256 {digest} of learned.safetensors"
    );
    let bb = Choice::Learned(None).load().unwrap();
    assert_eq!((bb.id(), bb.channels()), ("learned", 64));
    assert_eq!(bb.config_hash(), Learned::shipped().config_hash());
    assert_ne!(bb.config_hash(), Geometric::default().config_hash());
}

#[test]
fn descriptors_are_a_unit_learned_part_then_the_geometric_descriptor() {
    let pts = scan();
    let every: Vec<u32> = (0..pts.len() as u32).collect();
    let bb = Learned::shipped();
    let mut all = vec![0.0; pts.len() * 64];
    bb.describe(&pts, &every, &mut all);
    let mut geo = vec![0.0; pts.len() * 32];
    Geometric::default().describe(&pts, &every, &mut geo);
    for (row, g) in all.chunks_exact(64).zip(geo.chunks_exact(32)) {
        let ms = row[..32].iter().map(|v| v * v).sum::<f32>() / 32.0;
        assert!((ms - 1.0).abs() < 1e-4, "mean square {ms}");
        assert_eq!(&row[32..], g);
    }
    // A point's descriptor depends on its neighbourhood, not on the other queries.
    let mut one = vec![0.0; 64];
    bb.describe(&pts, &[123], &mut one);
    assert_eq!(&all[123 * 64..124 * 64], &one[..]);
}

#[test]
fn the_shipped_weights_match_surfaces_across_traversals_of_an_unseen_world() {
    let mut s = TrainSettings::standard(default_preprocess());
    s.pairs_per_world = 8;
    let unseen = [WorldSpec {
        kind: WorldKind::Outdoor,
        seed: 301,
        lidar: "vlp16",
    }];
    let (learned, geometric) = matching_rates(Learned::shipped().net(), &unseen, &s);
    assert!(
        learned > 0.6 && learned > geometric + 0.2,
        "learned {learned:.3}, geometric {geometric:.3}"
    );
}

fn tiny() -> TrainSettings {
    let mut s = TrainSettings::standard(default_preprocess());
    s.worlds = vec![WorldSpec {
        kind: WorldKind::Indoor,
        seed: 150,
        lidar: "vlp16",
    }];
    s.validation = vec![WorldSpec {
        kind: WorldKind::Indoor,
        seed: 151,
        lidar: "vlp16",
    }];
    s.pairs_per_world = 4;
    s.anchors = 24;
    s.epochs = 3;
    s.batch = 2;
    s
}

fn run(
    s: &TrainSettings,
    out: &Path,
    stop_at: Option<usize>,
) -> Result<backbone_training::TrainReport, TrainError> {
    backbone_training::train(s, out, "test", &ProgressBar::hidden(), |epoch, _, _| {
        if Some(epoch) == stop_at {
            ControlFlow::Break(())
        } else {
            ControlFlow::Continue(())
        }
    })
}

#[test]
fn training_is_seeded_and_an_interrupted_run_resumes_to_the_same_weights() {
    let d = tempfile::tempdir().unwrap();
    let (clean, resumed) = (
        d.path().join("clean.safetensors"),
        d.path().join("r.safetensors"),
    );
    let s = tiny();
    let report = run(&s, &clean, None).unwrap();
    assert_eq!(report.epoch_loss.len(), 3);
    assert!(
        report.epoch_loss[2] < report.epoch_loss[0],
        "{:?}",
        report.epoch_loss
    );
    assert!(
        !checkpoint_path(&clean).exists(),
        "the checkpoint is removed at the end"
    );
    let e = run(&s, &resumed, Some(1)).unwrap_err();
    assert!(matches!(e, TrainError::Stopped { epoch: 1, .. }), "{e}");
    assert!(checkpoint_path(&resumed).is_file());
    // Other settings do not resume from it ...
    let mut other = s.clone();
    other.seed = 2;
    let e = run(&other, &resumed, None).unwrap_err();
    assert!(e.to_string().contains("other settings"), "{e}");
    // ... the same ones do, to the same bytes.
    let report = run(&s, &resumed, None).unwrap();
    assert_eq!(report.resumed_from, 1);
    assert!(std::fs::read(&clean).unwrap() == std::fs::read(&resumed).unwrap());
    let bb = Learned::load(&clean).unwrap();
    assert_eq!(bb.channels(), 64);
}

#[test]
fn a_damaged_checkpoint_is_refused() {
    let d = tempfile::tempdir().unwrap();
    let out = d.path().join("w.safetensors");
    let mut s = tiny();
    s.epochs = 2;
    assert!(run(&s, &out, Some(1)).is_err());
    let ckpt = checkpoint_path(&out);
    let mut bytes = std::fs::read(&ckpt).unwrap();
    let last = bytes.len() - 5;
    bytes[last] ^= 0x40;
    std::fs::write(&ckpt, bytes).unwrap();
    let e = run(&s, &out, None).unwrap_err();
    assert!(e.to_string().contains("damaged"), "{e}");
}

fn small_net() -> Net {
    let shape = Shape {
        k: 8,
        ..Shape::DEFAULT
    };
    Net::init(shape, 1, vec![0.0; 32], vec![1.0; 32])
}

#[test]
fn bad_weight_files_are_refused_with_the_reason() {
    let d = tempfile::tempdir().unwrap();
    let path = d.path().join("w.safetensors");
    let good = learned::to_bytes(&small_net(), false, &[]);
    std::fs::write(&path, &good).unwrap();
    let bb = Learned::load(&path).unwrap();
    assert_eq!(bb.channels(), 32, "output = learned: no geometric part");

    let mut damaged = good.clone();
    let at = damaged.len() - 9;
    damaged[at] ^= 0x01;
    std::fs::write(&path, &damaged).unwrap();
    let e = Learned::load(&path).unwrap_err();
    assert!(
        matches!(e, LearnedError::Format { .. }) && e.to_string().contains("damaged"),
        "{e}"
    );

    std::fs::write(&path, b"not a weights file").unwrap();
    let e = Learned::load(&path).unwrap_err();
    assert!(
        e.to_string().starts_with(&path.display().to_string()),
        "{e}"
    );

    // A file of another network (no format entry) and one with a tensor of another shape.
    use safetensors::{Dtype, tensor::TensorView};
    let one = [0u8; 4 * 6];
    let t = TensorView::new(Dtype::F32, vec![2, 3], &one).unwrap();
    let bytes = safetensors::serialize(vec![("sa.0.weight", t)], None).unwrap();
    std::fs::write(&path, bytes).unwrap();
    let e = Learned::load(&path).unwrap_err();
    assert!(e.to_string().contains("no format entry"), "{e}");

    let st = safetensors::SafeTensors::deserialize(&good).unwrap();
    let mut tensors: Vec<(String, TensorView<'_>)> = st
        .tensors()
        .into_iter()
        .filter(|(n, _)| n != "head.1.bias")
        .collect();
    let short = [0u8; 4 * 3];
    tensors.push((
        "head.1.bias".into(),
        TensorView::new(Dtype::F32, vec![3], &short).unwrap(),
    ));
    let meta = std::collections::HashMap::from([
        ("format".to_string(), learned::FORMAT.to_string()),
        ("k".to_string(), "8".to_string()),
        ("output".to_string(), "learned".to_string()),
    ]);
    std::fs::write(&path, safetensors::serialize(tensors, Some(meta)).unwrap()).unwrap();
    let e = Learned::load(&path).unwrap_err();
    assert!(
        matches!(&e, LearnedError::Tensor { name, .. } if name == "head.1.bias"),
        "{e}"
    );
}
