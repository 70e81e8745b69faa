//! A regressor trained on two traversals of the simulated world localises the third far
//! better than predicting the mean pose, in f32 and int8, through the core.
//!
//! Measured (deterministic): held-out median 5.6 m / 4.8 deg in f32, 5.5 m / 5.3 deg in
//! int8, against 122 m / 90 deg for the mean pose; the test asserts a fifth of the
//! baseline, which an untrained or broken model cannot reach.

use flashmix_core::blob;
use flashmix_core::model::{ModelConfig, Precision};
use flashmix_core::pose::Quat;
use flashmix_core::{Blob, Regressor};
use flashmix_host::backbone::Geometric;
use flashmix_host::buffer::{self, Buffer, BuildConfig};
use flashmix_host::dataset::{self, Format};
use flashmix_host::sim::{self, SimConfig};
use flashmix_train::eval::evaluate;
use flashmix_train::network::Network;
use flashmix_train::trainer::{Samples, TrainConfig, train};
use indicatif::ProgressBar;

/// The MLP+GAP aggregator (no Mixer layer): with a couple of thousand training scans the
/// token-mixing weights, which mix points by their position in the FPS order, overfit
/// (held-out median 47 m with one Mixer layer against 5.6 m without, same data).
const MIXERS: u8 = 0;

const CFG: ModelConfig = ModelConfig {
    points: 128,
    channels: 32,
    mixer_layers: MIXERS,
    token_hidden: 128,
    channel_hidden: 32,
    descriptor: 256,
    predictor_depth: 3,
    predictor_width: 256,
};

fn truth(b: &Buffer) -> Vec<([f64; 3], Quat)> {
    (0..b.len())
        .map(|i| {
            let (t, q) = b.pose(i);
            (
                t,
                Quat::new(q[0] as f32, q[1] as f32, q[2] as f32, q[3] as f32),
            )
        })
        .collect()
}

fn predict(model: &Regressor<'_>, b: &Buffer) -> Vec<([f64; 3], Quat)> {
    let mut scratch = vec![0.0; CFG.forward_scratch_len()];
    (0..b.len())
        .map(|i| {
            let r = b.record(i).unwrap();
            let raw: Vec<f32> = r.descriptors.iter().map(|v| v.to_f32()).collect();
            let e = model.forward(&raw, &mut scratch, &mut ()).unwrap();
            (e.pose.translation.map(|v| v as f64), e.pose.rotation)
        })
        .collect()
}

#[test]
fn trained_regressor_beats_the_mean_pose_on_a_held_out_traversal() {
    let d = tempfile::tempdir().unwrap();
    let mut sc = SimConfig::outdoor();
    sc.spacing = 1.0;
    sim::simulate(&sc, &d.path().join("world"), &ProgressBar::hidden()).unwrap();
    let bcfg = BuildConfig {
        points: CFG.m(),
        ..BuildConfig::default()
    };
    let open =
        |name: &str| dataset::open(&d.path().join("world").join(name), &Format::Auto).unwrap();
    let mut train_inputs = open("outdoor-0");
    train_inputs.extend(open("outdoor-1"));
    let gb = Geometric::default();
    buffer::build(
        train_inputs,
        &gb,
        &bcfg,
        &d.path().join("train.fmb"),
        &ProgressBar::hidden(),
    )
    .unwrap();
    buffer::build(
        open("outdoor-2"),
        &gb,
        &bcfg,
        &d.path().join("test.fmb"),
        &ProgressBar::hidden(),
    )
    .unwrap();
    let train_buf = Buffer::open(&d.path().join("train.fmb")).unwrap();
    let test_buf = Buffer::open(&d.path().join("test.fmb")).unwrap();

    let mut net = Network::new(CFG, 1);
    let tc = TrainConfig {
        epochs: 50,
        batch: 32,
        max_lr: 0.01,
        rot_weight: 20.0,
        ..TrainConfig::default()
    };
    let t0 = std::time::Instant::now();
    let report = train(&mut net, &train_buf, &tc, |_, _| {});
    let secs = t0.elapsed().as_secs_f64();
    let f = train_buf.footer();
    let m = report.translation_mean;
    let params = net.export_params(
        &f.mean,
        &f.std,
        [m[0] as f32, m[1] as f32, m[2] as f32],
        1.0,
    );

    let truth = truth(&test_buf);
    let mean_pose: Vec<_> = truth.iter().map(|_| (m, Quat::IDENTITY)).collect();
    let baseline = evaluate(&mean_pose, &truth, 5.0, 5.0);
    let mut results = Vec::new();
    for p in [Precision::F32, Precision::Int8] {
        let mut bytes = vec![0u8; blob::encoded_len(&CFG, p).unwrap()];
        blob::encode(&CFG, p, &params, &vec![0.0; CFG.linear_count()], &mut bytes).unwrap();
        let model = Regressor::new(&Blob::new_checked(&bytes).unwrap()).unwrap();
        let metrics = evaluate(&predict(&model, &test_buf), &truth, 5.0, 5.0);
        eprintln!("{p:?}: {metrics:?}");
        results.push(metrics);
    }
    eprintln!(
        "baseline {baseline:?}; train {secs:.1} s, losses {:?}",
        report.epoch_loss
    );

    let (f32m, int8m) = (&results[0], &results[1]);
    assert!(
        report.epoch_loss.last().unwrap() < &report.epoch_loss[0],
        "training lowers the loss"
    );
    assert!(
        f32m.t_median_m < 0.2 * baseline.t_median_m,
        "median {} m vs mean-pose {} m",
        f32m.t_median_m,
        baseline.t_median_m
    );
    assert!(
        f32m.r_median_deg < 0.2 * baseline.r_median_deg,
        "median {} deg vs mean-pose {} deg",
        f32m.r_median_deg,
        baseline.r_median_deg
    );
    assert!(
        int8m.t_median_m < f32m.t_median_m * 1.2 + 1.0,
        "int8 {} m vs f32 {} m",
        int8m.t_median_m,
        f32m.t_median_m
    );
    assert!(
        int8m.r_median_deg < f32m.r_median_deg * 1.2 + 1.0,
        "int8 {} deg vs f32 {} deg",
        int8m.r_median_deg,
        f32m.r_median_deg
    );
}
