//! Checkpoints: an interrupted and resumed run ends bit-identical to an uninterrupted one;
//! checkpoints of other runs and damaged ones are refused with a named error.

use flashmix_core::model::ModelConfig;
use flashmix_train::checkpoint::{Checkpoint, CheckpointError};
use flashmix_train::network::Network;
use flashmix_train::samples::Samples;
use flashmix_train::settings::{RegulariserKind, TrainConfig};
use flashmix_train::trainer::{TrainReport, train, train_resumable};
use std::path::Path;

const CFG: ModelConfig = ModelConfig {
    points: 8,
    channels: 4,
    mixer_layers: 1,
    token_hidden: 8,
    channel_hidden: 4,
    descriptor: 16,
    predictor_depth: 2,
    predictor_width: 16,
    regions: 0,
};

/// Scans whose descriptors encode their position along a line.
struct Line(usize);

impl Samples for Line {
    fn len(&self) -> usize {
        self.0
    }
    fn tokens(&self, i: usize, out: &mut [f32]) {
        for (k, v) in out.iter_mut().enumerate() {
            *v = ((i as f32 * 0.1 + k as f32 * 0.37).sin()) * 1.5;
        }
    }
    fn pose(&self, i: usize) -> ([f64; 3], [f64; 4]) {
        let a = i as f64 * 0.05;
        (
            [i as f64, 2.0 * (i as f64 * 0.1).sin(), 0.0],
            [(a / 2.0).cos(), 0.0, 0.0, (a / 2.0).sin()],
        )
    }
}

fn cfg() -> TrainConfig {
    TrainConfig {
        epochs: 6,
        batch: 8,
        max_lr: 3e-3,
        ..TrainConfig::reference()
    }
}

/// A fresh network of [`CFG`] trained with `settings` on `data`, checkpointed at `ck`,
/// stopping after `stop` epochs.
fn run_at(
    ck: &Path,
    data: &dyn Samples,
    settings: &TrainConfig,
    stop: Option<usize>,
) -> Result<TrainReport, CheckpointError> {
    train_resumable(
        &mut Network::new(CFG, 3),
        data,
        settings,
        Some(ck),
        stop,
        |_, _| {},
    )
}

#[test]
fn resumed_run_equals_uninterrupted_run() {
    resumes_bit_identically(&cfg());
}

#[test]
fn resumed_regularised_run_equals_uninterrupted_run() {
    // The projector, the SigLIP scalars and the clusters come back from the checkpoint.
    for regulariser in [
        RegulariserKind::Triplet,
        RegulariserKind::BarlowTwins,
        RegulariserKind::Siglip,
    ] {
        let c = TrainConfig {
            regulariser,
            margin: 0.05,
            off_diagonal: 0.005,
            reg_weight: 0.5,
            clusters: 6,
            projector_hidden: 12,
            projector_out: 10,
            ..cfg()
        };
        resumes_bit_identically(&c);
    }
    // Augmented extra passes draw their noise from the step, so they resume too.
    resumes_bit_identically(&TrainConfig { passes: 3, ..cfg() });
}

#[test]
fn augmentation_is_seeded_and_zero_strength_is_identity() {
    use flashmix_train::augment::Augment;
    let x: Vec<f32> = (0..24).map(|i| (i as f32 * 0.3).sin()).collect();
    let (mut a, mut b) = (x.clone(), x.clone());
    Augment::default().apply(&mut a, 4, 7);
    Augment::default().apply(&mut b, 4, 7);
    assert_eq!(a, b);
    assert_ne!(a, x);
    let mut c = x.clone();
    Augment {
        scale: 0.0,
        shift: 0.0,
        jitter: 0.0,
    }
    .apply(&mut c, 4, 7);
    assert_eq!(c, x);
}

#[test]
fn resumed_run_with_regions_equals_uninterrupted_run() {
    // Regions with soft labels: the anchors come back from the checkpoint, equal to the
    // uninterrupted run's.
    let model = ModelConfig { regions: 4, ..CFG };
    let c = TrainConfig {
        region_smoothing: 1.0,
        ..cfg()
    };
    let anchors = resumes_bit_identically_with(model, &c);
    assert_eq!(anchors.len(), 4);
    // Four stretches of the line, ordered along it, with their scans' mean heading.
    let mut xs: Vec<f64> = anchors.iter().map(|a| a[0]).collect();
    xs.sort_by(f64::total_cmp);
    assert!(xs.windows(2).all(|w| w[1] - w[0] > 5.0), "{xs:?}");
    for a in &anchors {
        let norm = a[3..].iter().map(|v| v * v).sum::<f64>();
        assert!((norm - 1.0).abs() < 1e-9 && a[6] > 0.0, "{a:?}");
    }
}

fn resumes_bit_identically(cfg: &TrainConfig) {
    resumes_bit_identically_with(CFG, cfg);
}

/// Returns the run's region anchors.
fn resumes_bit_identically_with(model: ModelConfig, cfg: &TrainConfig) -> Vec<[f64; 7]> {
    let cfg = || cfg.clone();
    let data = Line(40);
    let mut whole = Network::new(model, 3);
    let full = train(&mut whole, &data, &cfg(), |_, _| {});
    assert!(full.epoch_loss[5] < full.epoch_loss[0]);

    let d = tempfile::tempdir().unwrap();
    let ck = d.path().join("run.fmc");
    let mut part = Network::new(model, 3);
    let r = train_resumable(&mut part, &data, &cfg(), Some(&ck), Some(2), |_, _| {}).unwrap();
    assert_eq!(r.epoch_loss.len(), 2);
    // A fresh process: a new network, the state comes from the checkpoint.
    let mut resumed = Network::new(model, 99);
    let r = train_resumable(&mut resumed, &data, &cfg(), Some(&ck), Some(1), |_, _| {}).unwrap();
    assert_eq!(r.epoch_loss.len(), 3);
    let r = train_resumable(&mut resumed, &data, &cfg(), Some(&ck), None, |_, _| {}).unwrap();
    assert_eq!(r.epoch_loss, full.epoch_loss);
    assert_eq!(resumed.params, whole.params, "bit-identical weights");
    assert_eq!(resumed.running, whole.running);
    let saved = flashmix_train::checkpoint::Checkpoint::load(&ck).unwrap();
    assert_eq!(saved.region_poses, full.region_poses);
    full.region_poses
}

#[test]
fn other_runs_and_damage_are_refused() {
    let data = Line(40);
    let d = tempfile::tempdir().unwrap();
    let ck = d.path().join("run.fmc");
    run_at(&ck, &data, &cfg(), Some(1)).unwrap();
    let other = TrainConfig {
        max_lr: 1e-2,
        ..cfg()
    };
    let e = run_at(&ck, &data, &other, None).unwrap_err();
    assert!(matches!(e, CheckpointError::OtherRun { .. }), "{e}");
    assert!(e.to_string().contains("run.fmc"));
    let e = run_at(&ck, &Line(48), &cfg(), None).unwrap_err();
    assert!(matches!(e, CheckpointError::OtherRun { .. }), "{e}");
    let mut bytes = std::fs::read(&ck).unwrap();
    bytes[20] ^= 1;
    std::fs::write(&ck, &bytes).unwrap();
    let e = run_at(&ck, &data, &cfg(), None).unwrap_err();
    assert!(
        matches!(e, CheckpointError::Frame { .. }) && e.to_string().contains("CRC-32"),
        "{e}"
    );
    // A checkpoint of another format version names it and says what to do.
    bytes[4] = 5;
    std::fs::write(&ck, &bytes).unwrap();
    let e = run_at(&ck, &data, &cfg(), None).unwrap_err().to_string();
    assert!(e.contains("version 5") && e.contains("train again"), "{e}");
    // A checkpoint from before the framing: no magic, its version (5) first.
    let mut old = vec![5u8, 6, 4, 1];
    old.resize(64, 0);
    std::fs::write(&ck, &old).unwrap();
    let e = run_at(&ck, &data, &cfg(), None).unwrap_err().to_string();
    assert!(
        e.contains("checkpoint format version 5") && e.contains("train again"),
        "{e}"
    );
}

#[test]
fn checkpoint_values_are_checked_not_only_its_checksum() {
    use flashmix_train::checkpoint::FORMAT;
    let d = tempfile::tempdir().unwrap();
    let ck = d.path().join("run.fmc");
    run_at(&ck, &Line(40), &cfg(), Some(1)).unwrap();
    let good = Checkpoint::load(&ck).unwrap();
    // Writes `c` with a valid CRC (and `tail` after the record), and loads it.
    let load = |c: &Checkpoint, tail: &[u8]| {
        let mut bytes = postcard::to_stdvec(c).unwrap();
        bytes.extend_from_slice(tail);
        flashmix_train::frame::write(&ck, &FORMAT, &bytes).unwrap();
        Checkpoint::load(&ck).map(|_| ()).map_err(|e| e.to_string())
    };
    assert_eq!(load(&good, &[]), Ok(()));
    let with = |f: &dyn Fn(&mut Checkpoint)| {
        let mut c = good.clone();
        f(&mut c);
        c
    };
    let cases: Vec<(Checkpoint, &[u8], &str)> = vec![
        (good.clone(), &[0u8; 16], "16 bytes trail"),
        (
            with(&|c| c.epochs_done = u32::MAX),
            &[],
            "4294967295 epochs done but 1 epoch losses",
        ),
        (
            with(&|c| c.params[7] = f32::NAN),
            &[],
            "parameter value 7 is not finite",
        ),
        (with(&|c| c.adam_v.truncate(3)), &[], "Adam's moments"),
        (
            with(&|c| c.translation_mean[1] = f64::INFINITY),
            &[],
            "translation mean value 1",
        ),
        (
            with(&|c| c.config.predictor_width = 65535),
            &[],
            "model shape is invalid",
        ),
        (
            with(&|c| c.config.descriptor += 1),
            &[],
            "parameters for a model shape of",
        ),
        (
            with(&|c| c.projector = Some((1 << 30, 8))),
            &[],
            "projector",
        ),
        (
            with(&|c| c.running[0][0] = f32::NAN),
            &[],
            "BatchNorm statistic value 0",
        ),
    ];
    for (c, tail, want) in cases {
        let e = load(&c, tail).unwrap_err();
        assert!(e.contains("run.fmc") && e.contains(want), "{want}: {e}");
    }
}

#[test]
fn a_broken_checkpoint_link_is_an_error_not_a_fresh_start() {
    let d = tempfile::tempdir().unwrap();
    let ck = d.path().join("run.fmc");
    std::os::unix::fs::symlink(d.path().join("gone.fmc"), &ck).unwrap();
    let e = run_at(&ck, &Line(40), &cfg(), Some(1)).unwrap_err();
    assert!(e.to_string().contains("run.fmc"), "{e}");
}

/// [`Line`] data that says it is other data of the same count.
struct Relabelled(Line);

impl Samples for Relabelled {
    fn len(&self) -> usize {
        self.0.len()
    }
    fn tokens(&self, i: usize, out: &mut [f32]) {
        self.0.tokens(i, out)
    }
    fn pose(&self, i: usize) -> ([f64; 3], [f64; 4]) {
        self.0.pose(i)
    }
    fn identity(&self) -> u64 {
        7
    }
}

#[test]
fn a_checkpoint_resumes_only_on_the_data_it_started_on() {
    let d = tempfile::tempdir().unwrap();
    let ck = d.path().join("run.fmc");
    run_at(&ck, &Line(40), &cfg(), Some(1)).unwrap();
    let e = run_at(&ck, &Relabelled(Line(40)), &cfg(), None).unwrap_err();
    assert!(matches!(e, CheckpointError::OtherRun { .. }), "{e}");
    run_at(&ck, &Line(40), &cfg(), None).unwrap();
}

#[test]
fn checkpoints_wait_for_their_interval_but_the_last_epoch_always_writes_one() {
    let d = tempfile::tempdir().unwrap();
    for (every, written_after_first) in [(3600.0, false), (0.0, true)] {
        let ck = d.path().join(format!("every-{every}.fmc"));
        let c = TrainConfig {
            checkpoint_secs: every,
            ..cfg()
        };
        let mut seen = Vec::new();
        let r = train_resumable(
            &mut Network::new(CFG, 3),
            &Line(40),
            &c,
            Some(&ck),
            None,
            |e, _| seen.push((e, ck.exists())),
        )
        .unwrap();
        let last = r.epoch_loss.len() - 1;
        for &(e, exists) in &seen {
            let want = e == last || written_after_first;
            assert_eq!(exists, want, "every {every:?}, epoch {e}");
        }
        assert_eq!(
            Checkpoint::load(&ck).unwrap().epochs_done as usize,
            last + 1
        );
    }
}

/// [`Line`] shrunk `by` times: the same scans, positions divided by `by`.
struct Shrunk(Line, f64);

impl Samples for Shrunk {
    fn len(&self) -> usize {
        self.0.len()
    }
    fn tokens(&self, i: usize, out: &mut [f32]) {
        self.0.tokens(i, out)
    }
    fn pose(&self, i: usize) -> ([f64; 3], [f64; 4]) {
        let (t, q) = self.0.pose(i);
        (t.map(|v| v / self.1), q)
    }
}

#[test]
fn translation_factor_scales_the_targets_and_is_recorded() {
    // Factor 5 on a recording five times smaller sees the targets of factor 1 on the
    // original (regions included: their anchors are scaled alike), so it trains the same
    // network but for rounding; the checkpoint records the factor for the export.
    let model = ModelConfig { regions: 4, ..CFG };
    let base = TrainConfig {
        region_smoothing: 1.0,
        ..cfg()
    };
    let five = TrainConfig {
        translation_factor: 5.0,
        ..base.clone()
    };
    let (mut a, mut b) = (Network::new(model, 3), Network::new(model, 3));
    let ra = train(&mut a, &Line(40), &base, |_, _| {});
    let d = tempfile::tempdir().unwrap();
    let ck = d.path().join("run.fmc");
    let rb = train_resumable(
        &mut b,
        &Shrunk(Line(40), 5.0),
        &five,
        Some(&ck),
        None,
        |_, _| {},
    )
    .unwrap();
    let worst = a
        .params
        .iter()
        .zip(&b.params)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0f32, f32::max);
    assert!(worst < 1e-3, "weights differ by {worst}");
    assert!((ra.epoch_loss[5] - rb.epoch_loss[5]).abs() < 1e-3 * ra.epoch_loss[5]);
    assert_eq!(rb.translation_factor, 5.0);
    assert_eq!(Checkpoint::load(&ck).unwrap().translation_factor, 5.0);
    // Another factor is another run: resuming with it is refused.
    let mut c = Network::new(model, 3);
    let e = train_resumable(
        &mut c,
        &Shrunk(Line(40), 5.0),
        &base,
        Some(&ck),
        None,
        |_, _| {},
    )
    .unwrap_err();
    assert!(e.to_string().contains("training settings"), "{e}");
}
