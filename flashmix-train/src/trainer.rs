//! The training loop: epochs over a random permutation of the samples, batches (the last
//! partial one dropped), pose L1 loss plus an optional regulariser on the projector's
//! output with positives from KMeans clusters of the training positions, and for a model
//! with regions a cross-entropy on the region logits (regions: KMeans of the training
//! positions; the translation target is then the offset from the softmax-weighted region
//! centre, the rotation target the rotation relative to the scan's region orientation).
//! Adam on a one-cycle schedule with optional gradient clipping. Seeded: the same inputs
//! and config give the same model.

use crate::checkpoint::{Checkpoint, CheckpointError};
use crate::cluster::position_clusters;
use crate::loss::{pose_l1, region_cross_entropy};
use crate::network::Network;
use crate::optim::{Adam, OneCycle, clip_grad_norm};
use crate::region::{NO_ANCHOR, SoftLabels, regions};
use crate::regularise::Regulariser;
use crate::samples::Samples;
use crate::settings::{Schedule, TrainConfig};
use flashmix_core::model::HEAD_OUT;
use flashmix_core::pose::Quat;
use flashmix_core::region;
use rand::SeedableRng;
use rand::rngs::SmallRng;
use rand::seq::SliceRandom;
use rayon::prelude::*;
use std::path::Path;

/// What a run produced besides the weights.
#[derive(Clone, Debug, PartialEq)]
pub struct TrainReport {
    /// Mean training translation, subtracted from the targets (the model adds it back).
    pub translation_mean: [f64; 3],
    /// [`TrainConfig::translation_factor`] of the run (the model divides by it).
    pub translation_factor: f32,
    /// Region anchor poses: centre relative to the translation mean, then orientation
    /// (w, x, y, z); empty without regions.
    pub region_poses: Vec<[f64; 7]>,
    /// Mean loss of each epoch.
    pub epoch_loss: Vec<f32>,
}

/// Translation target, centred on the mean and multiplied by `factor` (for a model with
/// regions [`soft_anchor`] then takes the anchor off), and log-quaternion target, of the
/// rotation relative to the orientation `r` of the scan's region anchor (`conj(r) q`).
fn target(t: [f64; 3], q: [f64; 4], mean: [f64; 3], factor: f32, a: [f64; 7], out: &mut [f32]) {
    for k in 0..3 {
        out[k] = (t[k] - mean[k]) as f32 * factor;
    }
    let quat = |v: &[f64]| Quat::new(v[0] as f32, v[1] as f32, v[2] as f32, v[3] as f32);
    let rel = quat(&a[3..]).conjugate().mul(&quat(&q));
    out[3..6].copy_from_slice(&rel.log());
}

/// Takes from each row's translation target the anchor position the exported model adds
/// back: the region centres weighted by the softmax of the row's own region logits (the
/// network's current output, held constant), as the core's [`region::soft_centre`]
/// computes it, in the targets' units (metres times `factor`).
fn soft_anchor(out: &[f32], stride: usize, anchors: &[[f64; 7]], factor: f32, tgt: &mut [f32]) {
    if anchors.is_empty() {
        return;
    }
    for (row, t) in out.chunks_exact(stride).zip(tgt.chunks_exact_mut(6)) {
        let c = region::soft_centre(&row[HEAD_OUT..], |k| {
            let a = &anchors[k];
            [a[0] as f32, a[1] as f32, a[2] as f32].map(|v| v * factor)
        });
        (0..3).for_each(|i| t[i] -= c[i]);
    }
}

/// Trains `net` on `data`; `on_epoch(epoch, mean_loss)` is called after each epoch.
/// A regularised run adds the projector to `net` if it has none.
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
fn run_hash(cfg: &TrainConfig, n: usize, data: u64) -> u64 {
    let key = format!(
        "{} {} {} {} {} {} {} {:?} {} {} {:?} {} {} {:?} {} {:?} {} {} {} {n} {data}",
        cfg.epochs,
        cfg.min_steps,
        cfg.batch,
        cfg.max_lr,
        cfg.warmup,
        cfg.final_lr,
        cfg.rot_weight,
        cfg.clip(),
        cfg.dropout,
        cfg.seed,
        cfg.regulariser(),
        cfg.reg_weight,
        cfg.clusters,
        cfg.projector(),
        cfg.passes,
        cfg.augment(),
        cfg.region_weight,
        cfg.region_smoothing,
        cfg.translation_factor
    );
    crate::checksum::hash64(key.as_bytes())
}

/// [`train`] with a checkpoint written (atomically) to `checkpoint` after the last epoch
/// of this call and after any epoch that ends [`TrainConfig::checkpoint_secs`] or more
/// after the previous checkpoint, resuming from it when it exists, and stopping after
/// `stop_after` epochs in this call if given. A resumed run ends with the same weights, bit for bit, as an uninterrupted
/// one: batches are drawn from a per-epoch seed, dropout from a per-step seed.
pub fn train_resumable(
    net: &mut Network,
    data: &dyn Samples,
    cfg: &TrainConfig,
    checkpoint: Option<&Path>,
    stop_after: Option<usize>,
    mut on_epoch: impl FnMut(usize, f32),
) -> Result<TrainReport, CheckpointError> {
    let run = Run::prepare(net, data, cfg);
    let mut adam = Adam::new(net.param_count());
    let mut report = TrainReport {
        translation_mean: run.mean,
        translation_factor: cfg.translation_factor,
        region_poses: run.anchors.clone(),
        epoch_loss: Vec::new(),
    };
    let first = match checkpoint {
        Some(path) => run.resume(path, net, &mut adam, &mut report)?,
        None => 0,
    };
    let mut batch = Batch::new(&run, net);
    let last = stop_after.map_or(run.plan.epochs, |s| (first + s).min(run.plan.epochs));
    let mut saved = std::time::Instant::now();
    for epoch in first..last {
        let order = run.order(epoch);
        let mut total = 0.0;
        for b in 0..run.plan.steps_per_epoch {
            run.fill(&mut batch, epoch, b, &order);
            total += run.step(net, &mut adam, &mut batch);
        }
        let mean_loss = total / run.plan.steps_per_epoch.max(1) as f32;
        report.epoch_loss.push(mean_loss);
        let due = epoch + 1 == last || saved.elapsed() >= cfg.checkpoint_every();
        if let Some(path) = checkpoint.filter(|_| due) {
            saved = std::time::Instant::now();
            run.save(path, net, &adam, &report, epoch + 1)?;
        }
        on_epoch(epoch, mean_loss);
    }
    Ok(report)
}

/// What a training run works from, settled before its first step: the data's mean
/// position, the regulariser's position clusters, the regions and their anchor poses,
/// the schedule and the run's identity for its checkpoints.
struct Run<'a> {
    data: &'a dyn Samples,
    cfg: &'a TrainConfig,
    /// Scans.
    n: usize,
    /// Tokens (M), channels (d) and regions (K) of the network.
    m: usize,
    d: usize,
    k: usize,
    mean: [f64; 3],
    regularised: bool,
    /// Each scan's position cluster (empty without a regulariser).
    labels: Vec<u32>,
    region_of: Vec<u32>,
    anchors: Vec<[f64; 7]>,
    soft: SoftLabels,
    plan: Schedule,
    sched: OneCycle,
    hash: u64,
}

/// The buffers of one batch: its tokens, pose targets, cluster labels, soft region
/// targets, and the gradient.
struct Batch {
    x: Vec<f32>,
    tgt: Vec<f32>,
    labels: Vec<u32>,
    region_target: Vec<f32>,
    grad: Vec<f32>,
}

impl Batch {
    fn new(run: &Run<'_>, net: &Network) -> Batch {
        let (batch, m, d, k) = (run.plan.batch, run.m, run.d, run.k);
        Batch {
            x: vec![0f32; batch * m * d],
            tgt: vec![0f32; batch * 6],
            labels: vec![0u32; batch],
            region_target: vec![0f32; batch * k],
            grad: vec![0f32; net.param_count()],
        }
    }
}

impl<'a> Run<'a> {
    /// Sets `net` up for `cfg` (dropout, the projector a regularised run needs) and
    /// settles everything the steps read.
    fn prepare(net: &mut Network, data: &'a dyn Samples, cfg: &'a TrainConfig) -> Run<'a> {
        let n = data.len();
        let mut mean = [0.0f64; 3];
        for i in 0..n {
            let (t, _) = data.pose(i);
            (0..3).for_each(|k| mean[k] += t[k] / n as f64);
        }
        net.dropout = cfg.dropout;
        let regularised = cfg.regulariser() != Regulariser::None;
        let labels = if regularised {
            if net.projector() != Some(cfg.projector()) {
                net.add_projector(cfg.projector_hidden, cfg.projector_out, cfg.seed);
            }
            let xy: Vec<[f64; 2]> = (0..n)
                .map(|i| {
                    let (t, _) = data.pose(i);
                    [t[0], t[1]]
                })
                .collect();
            position_clusters(&xy, cfg.clusters, cfg.seed)
        } else {
            Vec::new()
        };
        let (region_of, anchors) = regions(data, net.config.k(), cfg.seed, mean);
        let plan = cfg.schedule(n);
        let sched = OneCycle {
            max_lr: cfg.max_lr,
            total_steps: plan.steps().max(1) as u64,
            warmup: cfg.warmup,
            div: 25.0,
            final_lr: cfg.final_lr,
        };
        let soft = SoftLabels::new(&anchors, &region_of, cfg.region_smoothing);
        Run {
            data,
            cfg,
            n,
            m: net.config.m(),
            d: net.config.d(),
            k: net.config.k(),
            mean,
            regularised,
            labels,
            region_of,
            anchors,
            soft,
            plan,
            sched,
            hash: run_hash(cfg, n, data.identity()),
        }
    }

    /// Loads the checkpoint at `path` into `net`, `adam` and `report` when anything is
    /// there (a dangling link or a loop of links included: it is loaded, and named if it
    /// cannot be, never taken for "no checkpoint yet"), refusing one of another run; the
    /// epochs it holds (0 without one).
    fn resume(
        &self,
        path: &Path,
        net: &mut Network,
        adam: &mut Adam,
        report: &mut TrainReport,
    ) -> Result<usize, CheckpointError> {
        if std::fs::symlink_metadata(path).is_err() {
            return Ok(0);
        }
        let ck = Checkpoint::load(path)?;
        let other = |what: &str| CheckpointError::OtherRun {
            path: path.into(),
            what: what.into(),
        };
        if ck.config != net.config {
            return Err(other("model shape"));
        }
        if ck.run_hash != self.hash {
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
        Ok(ck.epochs_done as usize)
    }

    /// The order of epoch `epoch`'s records (every scan once per pass), from the epoch's
    /// own seed, so that a resumed run draws the batches an uninterrupted one would.
    fn order(&self, epoch: usize) -> Vec<usize> {
        let mut order: Vec<usize> = (0..self.n * self.cfg.passes.max(1)).collect();
        order.shuffle(&mut SmallRng::seed_from_u64(
            self.cfg.seed ^ (epoch as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15),
        ));
        order
    }

    /// Batch `b` of `epoch`: its tokens (augmented past the first pass), pose targets
    /// relative to each scan's region anchor, soft region targets and cluster labels.
    fn fill(&self, batch: &mut Batch, epoch: usize, b: usize, order: &[usize]) {
        let (cfg, n, size) = (self.cfg, self.n, self.plan.batch);
        let (md, d, k) = (self.m * self.d, self.d, self.k);
        for (j, &v) in order[b * size..(b + 1) * size].iter().enumerate() {
            let (pass, i) = (v / n, v % n);
            let xs = &mut batch.x[j * md..(j + 1) * md];
            self.data.tokens(i, xs);
            if pass > 0 {
                let key = (epoch * self.plan.steps_per_epoch + b) as u64 * size as u64 + j as u64;
                cfg.augment()
                    .apply(xs, d, cfg.seed ^ key.wrapping_mul(0xD1B5_4A32_D192_ED03));
            }
            let (t, q) = self.data.pose(i);
            let mean = self.mean;
            let anchor = self.region_of.get(i).map_or(NO_ANCHOR, |&r| {
                let q = &mut batch.region_target[j * k..(j + 1) * k];
                self.soft.fill(r, [t[0] - mean[0], t[1] - mean[1]], q);
                self.anchors[r as usize]
            });
            target(
                t,
                q,
                mean,
                cfg.translation_factor,
                anchor,
                &mut batch.tgt[j * 6..(j + 1) * 6],
            );
            if self.regularised {
                batch.labels[j] = self.labels[i];
            }
        }
    }

    /// One optimiser step on a filled batch: forward, the pose, region and regulariser
    /// losses, backward, clipping, Adam. The batch's loss.
    fn step(&self, net: &mut Network, adam: &mut Adam, batch: &mut Batch) -> f32 {
        let cfg = self.cfg;
        let stride = net.config.head_out();
        let step = adam.steps();
        let cache = net.forward(
            &batch.x,
            self.plan.batch,
            true,
            cfg.seed ^ step.wrapping_mul(0x9E37_79B9),
        );
        soft_anchor(
            &cache.out,
            stride,
            &self.anchors,
            cfg.translation_factor,
            &mut batch.tgt,
        );
        let (mut loss, mut d_out) = pose_l1(&cache.out, &batch.tgt, stride, cfg.rot_weight);
        if !self.anchors.is_empty() {
            loss += region_cross_entropy(
                &cache.out,
                &batch.region_target,
                stride,
                cfg.region_weight,
                &mut d_out,
            );
        }
        let grad = &mut batch.grad;
        grad.par_iter_mut().for_each(|g| *g = 0.0);
        if let (true, Some(sc)) = (self.regularised, net.siglip_scalars()) {
            let s = cfg.reg_weight;
            let scalars = [net.params[sc], net.params[sc + 1]];
            let r = cfg.regulariser().loss(
                &cache.projection,
                cfg.projector_out,
                &batch.labels,
                scalars,
            );
            loss += s * r.loss;
            let d_proj: Vec<f32> = r.d_embed.iter().map(|g| g * s).collect();
            net.backward_with(&cache, &d_out, Some(&d_proj), grad);
            grad[sc] += s * r.d_scalars[0];
            grad[sc + 1] += s * r.d_scalars[1];
        } else {
            net.backward(&cache, &d_out, grad);
        }
        if let Some(c) = cfg.clip() {
            clip_grad_norm(grad, c);
        }
        adam.step(&mut net.params, grad, self.sched.lr(step));
        loss
    }

    /// Writes the checkpoint of the run after `epochs_done` epochs (atomically).
    fn save(
        &self,
        path: &Path,
        net: &Network,
        adam: &Adam,
        report: &TrainReport,
        epochs_done: usize,
    ) -> Result<(), CheckpointError> {
        let (am, av, at) = adam.state();
        Checkpoint {
            config: net.config,
            projector: net.projector().map(|(h, o)| (h as u32, o as u32)),
            run_hash: self.hash,
            epochs_done: epochs_done as u32,
            params: net.params.clone(),
            running: net.running.clone(),
            adam_m: am.to_vec(),
            adam_v: av.to_vec(),
            adam_t: at,
            epoch_loss: report.epoch_loss.clone(),
            translation_mean: self.mean,
            translation_factor: self.cfg.translation_factor,
            region_poses: self.anchors.clone(),
        }
        .save(path)
    }
}
