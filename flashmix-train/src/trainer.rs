//! The training loop: epochs over a random permutation of the samples, batches (the last
//! partial one dropped), pose L1 loss, Adam on a one-cycle schedule with optional
//! gradient clipping. Seeded: the same inputs and config give the same model.

use crate::checkpoint::{Checkpoint, CheckpointError};
use crate::loss::pose_l1;
use crate::network::Network;
use crate::optim::{Adam, OneCycle, clip_grad_norm};
use flashmix_core::pose::Quat;
use rand::SeedableRng;
use rand::rngs::SmallRng;
use rand::seq::SliceRandom;
use std::path::Path;

/// Training samples: standardised `M x d` descriptors and a pose per scan.
pub trait Samples: Sync {
    /// Number of scans.
    fn len(&self) -> usize;
    /// Whether there are none.
    fn is_empty(&self) -> bool {
        self.len() == 0
    }
    /// Standardised descriptors of scan `i` into `out` (`M x d`).
    fn tokens(&self, i: usize, out: &mut [f32]);
    /// Translation (metres) and rotation (w, x, y, z) of scan `i`.
    fn pose(&self, i: usize) -> ([f64; 3], [f64; 4]);
}

/// Settings of a training run (the reference's values in brackets).
#[derive(Clone, Debug, PartialEq)]
pub struct TrainConfig {
    /// Passes over the data [300-400 outdoor].
    pub epochs: usize,
    /// Scans per batch [1024].
    pub batch: usize,
    /// Peak learning rate [0.01].
    pub max_lr: f32,
    /// Warm-up fraction [0.1].
    pub warmup: f32,
    /// Final learning rate [1e-6 Oxford, 1e-5 others].
    pub final_lr: f32,
    /// Weight of the rotation term [100 Oxford, 50 DCC, 20 vReLoc].
    pub rot_weight: f32,
    /// Gradient-norm clip [1.0 DCC, vReLoc; none Oxford].
    pub clip: Option<f32>,
    /// Predictor dropout [0.08].
    pub dropout: f32,
    /// Seed of initialisation, batching and dropout.
    pub seed: u64,
}

impl Default for TrainConfig {
    fn default() -> Self {
        TrainConfig {
            epochs: 300,
            batch: 1024,
            max_lr: 0.01,
            warmup: 0.1,
            final_lr: 1e-5,
            rot_weight: 50.0,
            clip: Some(1.0),
            dropout: 0.08,
            seed: 0,
        }
    }
}

/// What a run produced besides the weights.
#[derive(Clone, Debug, PartialEq)]
pub struct TrainReport {
    /// Mean training translation, subtracted from the targets (the model adds it back).
    pub translation_mean: [f64; 3],
    /// Mean loss of each epoch.
    pub epoch_loss: Vec<f32>,
}

/// Translation target (centred) and log-quaternion target of a pose.
fn target(t: [f64; 3], q: [f64; 4], mean: [f64; 3], out: &mut [f32]) {
    for k in 0..3 {
        out[k] = (t[k] - mean[k]) as f32;
    }
    let lq = Quat::new(q[0] as f32, q[1] as f32, q[2] as f32, q[3] as f32).log();
    out[3..6].copy_from_slice(&lq);
}

/// Trains `net` on `data`; `on_epoch(epoch, mean_loss)` is called after each epoch.
pub fn train(
    net: &mut Network,
    data: &dyn Samples,
    cfg: &TrainConfig,
    on_epoch: impl FnMut(usize, f32),
) -> TrainReport {
    match train_resumable(net, data, cfg, None, None, on_epoch) {
        Ok(r) => r,
        Err(e) => unreachable!("no checkpoint file is touched: {e}"),
    }
}

/// Hash of what makes two runs the same: the settings and the data size.
fn run_hash(cfg: &TrainConfig, n: usize) -> u64 {
    let key = format!(
        "{} {} {} {} {} {} {:?} {} {} {n}",
        cfg.epochs,
        cfg.batch,
        cfg.max_lr,
        cfg.warmup,
        cfg.final_lr,
        cfg.rot_weight,
        cfg.clip,
        cfg.dropout,
        cfg.seed
    );
    crc::Crc::<u64>::new(&crc::CRC_64_ECMA_182).checksum(key.as_bytes())
}

/// [`train`] with a checkpoint written (atomically) after every epoch to `checkpoint`,
/// resuming from it when it exists, and stopping after `stop_after` epochs in this call
/// if given. A resumed run ends with the same weights, bit for bit, as an uninterrupted
/// one: batches are drawn from a per-epoch seed, dropout from a per-step seed.
pub fn train_resumable(
    net: &mut Network,
    data: &dyn Samples,
    cfg: &TrainConfig,
    checkpoint: Option<&Path>,
    stop_after: Option<usize>,
    mut on_epoch: impl FnMut(usize, f32),
) -> Result<TrainReport, CheckpointError> {
    let n = data.len();
    let mut mean = [0.0f64; 3];
    for i in 0..n {
        let (t, _) = data.pose(i);
        (0..3).for_each(|k| mean[k] += t[k] / n as f64);
    }
    net.dropout = cfg.dropout;
    let (m, d) = (net.config.m(), net.config.d());
    let batch = cfg.batch.min(n).max(1);
    let per_epoch = n / batch;
    let sched = OneCycle {
        max_lr: cfg.max_lr,
        total_steps: (per_epoch * cfg.epochs).max(1) as u64,
        warmup: cfg.warmup,
        div: 25.0,
        final_lr: cfg.final_lr,
    };
    let mut adam = Adam::new(net.param_count());
    let mut report = TrainReport {
        translation_mean: mean,
        epoch_loss: Vec::new(),
    };
    let hash = run_hash(cfg, n);
    let mut first = 0;
    if let Some(path) = checkpoint.filter(|p| p.exists()) {
        let ck = Checkpoint::load(path)?;
        let other = |what: &str| CheckpointError::OtherRun {
            path: path.into(),
            what: what.into(),
        };
        if ck.config != net.config {
            return Err(other("model shape"));
        }
        if ck.run_hash != hash {
            return Err(other("training settings or data size"));
        }
        if ck.params.len() != net.params.len() || ck.running.len() != net.running.len() {
            return Err(other("parameter count"));
        }
        net.params = ck.params;
        net.running = ck.running;
        adam.restore(ck.adam_m, ck.adam_v, ck.adam_t)
            .ok_or_else(|| other("optimiser state"))?;
        report.epoch_loss = ck.epoch_loss;
        first = ck.epochs_done as usize;
    }
    let mut x = vec![0f32; batch * m * d];
    let mut tgt = vec![0f32; batch * 6];
    let mut grad = vec![0f32; net.param_count()];
    let last = stop_after.map_or(cfg.epochs, |s| (first + s).min(cfg.epochs));
    for epoch in first..last {
        let mut order: Vec<usize> = (0..n).collect();
        order.shuffle(&mut SmallRng::seed_from_u64(
            cfg.seed ^ (epoch as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15),
        ));
        let mut total = 0.0;
        for b in 0..per_epoch {
            for (j, &i) in order[b * batch..(b + 1) * batch].iter().enumerate() {
                data.tokens(i, &mut x[j * m * d..(j + 1) * m * d]);
                let (t, q) = data.pose(i);
                target(t, q, mean, &mut tgt[j * 6..(j + 1) * 6]);
            }
            let step = adam.steps();
            let cache = net.forward(&x, batch, true, cfg.seed ^ step.wrapping_mul(0x9E37_79B9));
            let (loss, d_out) = pose_l1(&cache.out, &tgt, cfg.rot_weight);
            grad.iter_mut().for_each(|g| *g = 0.0);
            net.backward(&cache, &d_out, &mut grad);
            if let Some(c) = cfg.clip {
                clip_grad_norm(&mut grad, c);
            }
            adam.step(&mut net.params, &grad, sched.lr(step));
            total += loss;
        }
        let mean_loss = total / per_epoch.max(1) as f32;
        report.epoch_loss.push(mean_loss);
        if let Some(path) = checkpoint {
            let (am, av, at) = adam.state();
            Checkpoint {
                version: crate::checkpoint::VERSION,
                config: net.config,
                run_hash: hash,
                epochs_done: epoch as u32 + 1,
                params: net.params.clone(),
                running: net.running.clone(),
                adam_m: am.to_vec(),
                adam_v: av.to_vec(),
                adam_t: at,
                epoch_loss: report.epoch_loss.clone(),
                translation_mean: mean,
            }
            .save(path)?;
        }
        on_epoch(epoch, mean_loss);
    }
    Ok(report)
}
