//! Training the learned backbone (`flashmix backbone train`): point-level contrastive
//! learning on simulated worlds that no scene of the accuracy protocol uses.
//!
//! Each world is traversed twice (other lateral offsets, speeds, parked cars, moving
//! objects and noise). A scan of the first traversal is paired with the scan of the
//! second nearest to it; voxel points of the first whose world position lies within
//! [`TrainSettings::match_radius`] of a voxel point of the second are the same surface
//! seen twice, a positive pair. The loss is the symmetric InfoNCE of the pairs of one
//! scan pair: a point's descriptor must be nearer its own match than every other
//! anchor's, which makes descriptors repeatable across traversals and discriminative
//! between the places of a scan.
//!
//! The inputs of every anchor (neighbour offsets and geometric descriptor) are computed
//! once; training then runs the network alone. Per-pair gradients are summed in a fixed
//! order, so a seed gives the same weights on any number of threads. After each epoch
//! the state is written atomically to `<out>.ckpt`; a rerun with the same settings
//! resumes from it.

use crate::io::checksum::hash64;
use crate::io::sim::lidar::LidarModel;
use crate::io::sim::world::{World, WorldKind};
use crate::io::sim::{SimConfig, Traversal, cast};
use crate::stages::backbone::Geometric;
use crate::stages::backbone::knn::Knn;
use crate::stages::backbone::learned::net::{Cache, Net, Shape};
use crate::stages::backbone::learned::{crc_of, f32s, padded_inputs, serialize, to_bytes};
use crate::stages::preprocess::{PreprocessConfig, preprocess};
use flashmix_train::optim::{Adam, OneCycle, clip_grad_norm};
use indicatif::ProgressBar;
use nalgebra::{Isometry3, Point3};
use rand::SeedableRng;
use rand::seq::SliceRandom;
use rayon::prelude::*;
use safetensors::SafeTensors;
use std::collections::{HashMap, HashSet};
use std::ops::ControlFlow;
use std::path::{Path, PathBuf};

/// One simulated world the backbone trains or validates on.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct WorldSpec {
    /// Outdoor town or indoor room.
    pub kind: WorldKind,
    /// World seed (none of the accuracy protocol's: 1 and 7).
    pub seed: u64,
    /// Sensor preset (`vlp16`, `hdl32`, `os64`); indoor worlds use the room's own.
    pub lidar: &'static str,
}

/// Everything that changes the trained weights.
#[derive(Clone, Debug, PartialEq)]
pub struct TrainSettings {
    /// Seed of initialisation, anchors and batch order.
    pub seed: u64,
    /// Passes over the scan pairs.
    pub epochs: usize,
    /// Training worlds.
    pub worlds: Vec<WorldSpec>,
    /// Held-out worlds, for the matching rate printed after each epoch.
    pub validation: Vec<WorldSpec>,
    /// Scan pairs per world.
    pub pairs_per_world: usize,
    /// Anchors (positive pairs) per scan pair, at most.
    pub anchors: usize,
    /// Two voxel points this close in the world (m) are the same surface.
    pub match_radius: f32,
    /// InfoNCE temperature.
    pub temperature: f32,
    /// Peak learning rate (one-cycle schedule).
    pub lr: f32,
    /// Scan pairs per optimiser step.
    pub batch: usize,
    /// The network's sizes.
    pub shape: Shape,
    /// The scans' cleaning (the buffer build's).
    pub preprocess: PreprocessConfig,
}

impl TrainSettings {
    /// The shipped weights' settings, with the given preprocessing.
    pub fn standard(preprocess: PreprocessConfig) -> TrainSettings {
        let outdoor = |seed, lidar| WorldSpec {
            kind: WorldKind::Outdoor,
            seed,
            lidar,
        };
        let indoor = |seed| WorldSpec {
            kind: WorldKind::Indoor,
            seed,
            lidar: "vlp16",
        };
        TrainSettings {
            seed: 1,
            epochs: 20,
            worlds: (0..12)
                .map(|i| outdoor(101 + i, ["hdl32", "vlp16", "os64"][i as usize % 3]))
                .chain((0..4).map(|i| indoor(151 + i)))
                .collect(),
            validation: vec![outdoor(201, "hdl32"), indoor(211)],
            pairs_per_world: 150,
            anchors: 128,
            match_radius: 0.3,
            temperature: 0.1,
            lr: 3e-3,
            batch: 8,
            shape: Shape::DEFAULT,
            preprocess,
        }
    }

    /// The settings' hash, recorded in the checkpoint and the weights.
    pub fn hash(&self) -> u64 {
        hash64(format!("backbone-train v1 {self:?}").as_bytes())
    }

    fn check(&self) -> Result<(), TrainError> {
        let bad = |what: &str| Err(TrainError::Settings(what.to_string()));
        if self.epochs == 0 || self.batch == 0 || self.pairs_per_world == 0 {
            return bad("epochs, batch and pairs per world must be at least 1");
        }
        if self.anchors < 2 {
            return bad("a scan pair needs at least 2 anchors");
        }
        if self.worlds.is_empty() {
            return bad("there is no training world");
        }
        if !(self.temperature > 0.0 && self.lr > 0.0 && self.match_radius > 0.0) {
            return bad("the temperature, learning rate and match radius must be positive");
        }
        if self.shape.d == 0 || self.shape.d > 1024 {
            return bad("the learned channels d must be from 1 to 1024");
        }
        if self.shape.k == 0 || self.shape.k > Geometric::default().largest_scale() {
            return bad("k must be from 1 to the geometric backbone's largest scale");
        }
        Ok(())
    }
}

/// Why training stopped.
#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    /// The settings cannot train.
    #[error("backbone training settings: {0}")]
    Settings(String),
    /// The worlds gave no scan pair with enough matched points.
    #[error("the training worlds gave no scan pair with matched points")]
    NoPairs,
    /// A file could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The operating system's error.
        #[source]
        source: std::io::Error,
    },
    /// Training was stopped after an epoch; its checkpoint is written.
    #[error("training stopped after epoch {epoch}; {path} holds it, and a rerun resumes")]
    Stopped {
        /// The checkpoint.
        path: PathBuf,
        /// The last epoch done.
        epoch: usize,
    },
    /// The checkpoint is not one of these settings, or damaged.
    #[error("{path}: {reason}")]
    Checkpoint {
        /// The checkpoint.
        path: PathBuf,
        /// What is wrong.
        reason: String,
    },
}

/// The matched anchors of one scan pair: `n` inputs of the first scan and of the second,
/// row `i` of each the same surface.
#[derive(Clone, Debug)]
pub struct Pair {
    n: usize,
    a: Vec<f32>,
    b: Vec<f32>,
}

/// What training measured.
#[derive(Clone, Debug, PartialEq)]
pub struct TrainReport {
    /// Scan pairs trained on.
    pub pairs: usize,
    /// Positive pairs in all.
    pub anchors: usize,
    /// Mean loss of each epoch (of this run; resumed epochs are not repeated).
    pub epoch_loss: Vec<f32>,
    /// Share of held-out anchors whose nearest descriptor among their scan pair's is their
    /// match, learned descriptor.
    pub validation_top1: f64,
    /// The same with the standardised geometric descriptor.
    pub geometric_top1: f64,
    /// Seconds spent making the scan pairs.
    pub data_seconds: f64,
    /// Seconds spent training.
    pub train_seconds: f64,
    /// The epoch training resumed from (0 for a fresh start).
    pub resumed_from: usize,
}

fn sim_config(w: &WorldSpec) -> SimConfig {
    let mut cfg = match w.kind {
        WorldKind::Outdoor => SimConfig::outdoor(),
        WorldKind::Indoor => SimConfig::indoor(),
    };
    cfg.seed = w.seed;
    cfg.traversals = 2;
    if w.kind == WorldKind::Outdoor {
        cfg.lidar = LidarModel::preset(w.lidar).unwrap_or_else(LidarModel::hdl32);
    }
    cfg
}

/// The scan pairs of world `w`.
pub fn world_pairs(w: &WorldSpec, s: &TrainSettings) -> Vec<Pair> {
    let cfg = sim_config(w);
    let world = World::new(cfg.kind, cfg.seed);
    let (t0, t1) = (
        Traversal::nth(&cfg, &world, 0),
        Traversal::nth(&cfg, &world, 1),
    );
    let (n0, n1) = (t0.scans(&world, None), t1.scans(&world, None));
    let second: Vec<[f64; 2]> = (0..n1)
        .map(|j| {
            let v = t1.pose(&world, j).1.translation.vector;
            [v.x, v.y]
        })
        .collect();
    let pairs = s.pairs_per_world.min(n0);
    (0..pairs)
        .into_par_iter()
        .filter_map(|p| {
            let i = p * n0 / pairs;
            let pos = t0.pose(&world, i).1.translation.vector;
            let j = (0..n1).min_by(|&a, &b| {
                let d = |k: usize| (second[k][0] - pos.x).powi(2) + (second[k][1] - pos.y).powi(2);
                d(a).total_cmp(&d(b))
            })?;
            let seed = s.seed ^ w.seed.wrapping_mul(0x9E37_79B9) ^ (i as u64) << 20;
            scan_pair(s, (&cfg, &world), (&t0, i), (&t1, j), seed)
        })
        .collect()
}

fn scan_pair(
    s: &TrainSettings,
    (cfg, world): (&SimConfig, &World),
    (ta, i): (&Traversal, usize),
    (tb, j): (&Traversal, usize),
    seed: u64,
) -> Option<Pair> {
    let clean = |t: &Traversal, k: usize| preprocess(&cast(cfg, world, t, k), &s.preprocess).0;
    let (a, b) = (clean(ta, i), clean(tb, j));
    if a.len() < s.shape.k || b.len() < s.shape.k {
        return None;
    }
    let to_world = |pose: &Isometry3<f64>, pts: &[[f32; 3]]| -> Vec<[f32; 3]> {
        pts.iter()
            .map(|p| {
                let w = pose * Point3::new(p[0] as f64, p[1] as f64, p[2] as f64);
                [w.x as f32, w.y as f32, w.z as f32]
            })
            .collect()
    };
    let (pa, pb) = (ta.pose(world, i).1, tb.pose(world, j).1);
    let (wa, wb) = (to_world(&pa, &a), to_world(&pb, &b));
    let tree_b = Knn::new(&wb);
    let mut order: Vec<u32> = (0..a.len() as u32).collect();
    order.shuffle(&mut rand::rngs::StdRng::seed_from_u64(seed));
    let (mut qa, mut qb, mut used) = (Vec::new(), Vec::new(), HashSet::new());
    let mut found = Vec::new();
    let r2 = s.match_radius * s.match_radius;
    for &ia in &order {
        tree_b.nearest(&wa[ia as usize], 1, &mut found);
        if let Some(&(ib, d2)) = found.first() {
            if d2 < r2 && used.insert(ib) {
                qa.push(ia);
                qb.push(ib);
                if qa.len() == s.anchors {
                    break;
                }
            }
        }
    }
    if qa.len() < 2 {
        return None;
    }
    Some(Pair {
        n: qa.len(),
        a: padded_inputs(&a, &qa, s.shape.k),
        b: padded_inputs(&b, &qb, s.shape.k),
    })
}

/// Mean and 1 / standard deviation of each geometric channel over every anchor.
fn standardisation(pairs: &[Pair], shape: &Shape) -> (Vec<f32>, Vec<f32>) {
    let (len, g) = (shape.input_len(), shape.g);
    let (mut sum, mut sq, mut n) = (vec![0f64; g], vec![0f64; g], 0f64);
    for row in pairs
        .iter()
        .flat_map(|p| p.a.chunks_exact(len).chain(p.b.chunks_exact(len)))
    {
        for (c, &v) in row[len - g..].iter().enumerate() {
            sum[c] += v as f64;
            sq[c] += (v as f64) * (v as f64);
        }
        n += 1.0;
    }
    let mean: Vec<f64> = sum.iter().map(|s| s / n.max(1.0)).collect();
    let scale = sq
        .iter()
        .zip(&mean)
        .map(|(q, m)| {
            let sd = (q / n.max(1.0) - m * m).max(0.0).sqrt();
            if sd > 1e-6 { (1.0 / sd) as f32 } else { 1.0 }
        })
        .collect();
    (mean.iter().map(|&m| m as f32).collect(), scale)
}

/// Symmetric InfoNCE of the unit descriptors `a` and `b` (`n x d`, row `i` of each a
/// positive pair) at temperature `tau`: the loss, the share of rows whose nearest `b` is
/// their own, and the gradients with respect to `a` and `b`.
pub fn info_nce(a: &[f32], b: &[f32], n: usize, tau: f32) -> (f32, f64, Vec<f32>, Vec<f32>) {
    let d = a.len() / n.max(1);
    let mut s = vec![0f32; n * n];
    for i in 0..n {
        for j in 0..n {
            let dot: f32 = a[i * d..(i + 1) * d]
                .iter()
                .zip(&b[j * d..(j + 1) * d])
                .map(|(x, y)| x * y)
                .sum();
            s[i * n + j] = dot / tau;
        }
    }
    // ds = (softmax over rows - I + softmax over columns - I) / 2n
    let mut ds = vec![0f32; n * n];
    let (mut loss, mut top1) = (0f32, 0usize);
    let scale = 1.0 / (2.0 * n as f32);
    for i in 0..n {
        let row = &s[i * n..(i + 1) * n];
        let max = row.iter().copied().fold(f32::NEG_INFINITY, f32::max);
        let sum: f32 = row.iter().map(|v| (v - max).exp()).sum();
        loss += max + sum.ln() - row[i];
        if row.iter().enumerate().all(|(j, &v)| j == i || v < row[i]) {
            top1 += 1;
        }
        for j in 0..n {
            ds[i * n + j] += ((row[j] - max).exp() / sum - f32::from(i == j)) * scale;
        }
    }
    for j in 0..n {
        let max = (0..n)
            .map(|i| s[i * n + j])
            .fold(f32::NEG_INFINITY, f32::max);
        let sum: f32 = (0..n).map(|i| (s[i * n + j] - max).exp()).sum();
        loss += max + sum.ln() - s[j * n + j];
        for i in 0..n {
            ds[i * n + j] += ((s[i * n + j] - max).exp() / sum - f32::from(i == j)) * scale;
        }
    }
    let (mut da, mut db) = (vec![0f32; n * d], vec![0f32; n * d]);
    for i in 0..n {
        for j in 0..n {
            let g = ds[i * n + j] / tau;
            for c in 0..d {
                da[i * d + c] += g * b[j * d + c];
                db[j * d + c] += g * a[i * d + c];
            }
        }
    }
    (loss * scale, top1 as f64 / n.max(1) as f64, da, db)
}

/// The loss and matching rate of one scan pair; with `grad`, adds its gradient.
pub fn pair_loss(net: &Net, pair: &Pair, tau: f32, grad: Option<&mut [f32]>) -> (f32, f64) {
    let (len, d) = (net.shape.input_len(), net.shape.d);
    let run = |x: &[f32]| -> (Vec<Cache>, Vec<f32>) {
        let mut caches = vec![Cache::default(); pair.n];
        let mut units = Vec::with_capacity(pair.n * d);
        for (row, c) in x.chunks_exact(len).zip(caches.iter_mut()) {
            net.forward(row, c);
            units.extend_from_slice(c.unit());
        }
        (caches, units)
    };
    let ((ca, ua), (cb, ub)) = (run(&pair.a), run(&pair.b));
    let (loss, top1, da, db) = info_nce(&ua, &ub, pair.n, tau);
    if let Some(grad) = grad {
        for (c, g) in ca
            .iter()
            .zip(da.chunks_exact(d))
            .chain(cb.iter().zip(db.chunks_exact(d)))
        {
            net.backward(c, g, grad);
        }
    }
    (loss, top1)
}

/// The matching rate of the standardised geometric descriptor on `pairs`.
fn geometric_top1(pairs: &[Pair], shape: &Shape, mean: &[f32], scale: &[f32]) -> f64 {
    let (len, g) = (shape.input_len(), shape.g);
    let units = |x: &[f32]| -> Vec<f32> {
        x.chunks_exact(len)
            .flat_map(|row| {
                let v: Vec<f32> = row[len - g..]
                    .iter()
                    .zip(mean.iter().zip(scale))
                    .map(|(v, (m, s))| (v - m) * s)
                    .collect();
                let norm = v.iter().map(|x| x * x).sum::<f32>().sqrt().max(1e-6);
                v.into_iter().map(move |x| x / norm)
            })
            .collect()
    };
    let rates: Vec<f64> = pairs
        .iter()
        .map(|p| info_nce(&units(&p.a), &units(&p.b), p.n, 1.0).1)
        .collect();
    rates.iter().sum::<f64>() / rates.len().max(1) as f64
}

/// The matching rates of `net` and of the standardised geometric descriptor on the
/// scan pairs of `worlds` (`pairs_per_world` each): the share of anchors whose nearest
/// descriptor among their scan pair's is their match.
pub fn matching_rates(net: &Net, worlds: &[WorldSpec], s: &TrainSettings) -> (f64, f64) {
    let pairs: Vec<Pair> = worlds.iter().flat_map(|w| world_pairs(w, s)).collect();
    (
        validation_top1(net, &pairs, s.temperature),
        geometric_top1(&pairs, &net.shape, &net.geo_mean, &net.geo_scale),
    )
}

fn validation_top1(net: &Net, pairs: &[Pair], tau: f32) -> f64 {
    let rates: Vec<f64> = pairs
        .par_iter()
        .map(|p| pair_loss(net, p, tau, None).1)
        .collect();
    rates.iter().sum::<f64>() / rates.len().max(1) as f64
}

/// The checkpoint beside `out`.
pub fn checkpoint_path(out: &Path) -> PathBuf {
    let mut name = out.as_os_str().to_owned();
    name.push(".ckpt");
    PathBuf::from(name)
}

struct State {
    net: Net,
    adam: Adam,
    epoch: usize,
}

fn save_checkpoint(path: &Path, st: &State, settings: u64) -> Result<(), TrainError> {
    let (m, v, t) = st.adam.state();
    let p = st.net.params.len();
    let g = st.net.shape.g;
    let tensors = vec![
        ("params".to_string(), vec![p], &st.net.params[..]),
        ("adam.m".to_string(), vec![p], m),
        ("adam.v".to_string(), vec![p], v),
        ("geo.mean".to_string(), vec![g], &st.net.geo_mean[..]),
        ("geo.scale".to_string(), vec![g], &st.net.geo_scale[..]),
    ];
    let sum = crc_of(tensors.iter().map(|t| t.2));
    let meta = HashMap::from([
        (
            "format".to_string(),
            "flashmix-learned-checkpoint/1".to_string(),
        ),
        ("settings".to_string(), format!("{settings:016x}")),
        ("epoch".to_string(), st.epoch.to_string()),
        ("adam_steps".to_string(), t.to_string()),
        ("checksum".to_string(), format!("{sum:016x}")),
    ]);
    crate::io::atomic::write(path, &serialize(&tensors, meta)).map_err(|source| TrainError::Io {
        path: path.into(),
        source,
    })
}

fn load_checkpoint(path: &Path, shape: Shape, settings: u64) -> Result<State, TrainError> {
    let bad = |reason: String| TrainError::Checkpoint {
        path: path.into(),
        reason,
    };
    let bytes = std::fs::read(path).map_err(|source| TrainError::Io {
        path: path.into(),
        source,
    })?;
    let st = SafeTensors::deserialize(&bytes)
        .map_err(|e| bad(format!("not a backbone training checkpoint: {e}")))?;
    let (_, meta) = SafeTensors::read_metadata(&bytes).map_err(|e| bad(e.to_string()))?;
    let meta = meta.metadata().clone().unwrap_or_default();
    let get = |k: &str| meta.get(k).cloned().unwrap_or_default();
    if get("format") != "flashmix-learned-checkpoint/1" {
        return Err(bad("not a backbone training checkpoint".into()));
    }
    if get("settings") != format!("{settings:016x}") {
        return Err(bad(
            "it was written by training with other settings; delete it to start over, or train with the settings that wrote it"
                .into(),
        ));
    }
    let read = |name: &str, len: usize| -> Result<Vec<f32>, TrainError> {
        let t = st
            .tensor(name)
            .map_err(|_| bad(format!("tensor '{name}' is missing")))?;
        let v = f32s(t.data());
        if v.len() != len {
            return Err(bad(format!(
                "tensor '{name}' holds {} values, expected {len}",
                v.len()
            )));
        }
        Ok(v)
    };
    let p = shape.params();
    let tensors = [
        read("params", p)?,
        read("adam.m", p)?,
        read("adam.v", p)?,
        read("geo.mean", shape.g)?,
        read("geo.scale", shape.g)?,
    ];
    let sum = crc_of(tensors.iter().map(Vec::as_slice));
    if get("checksum") != format!("{sum:016x}") {
        return Err(bad("its checksum does not match its contents: the file is damaged; delete it to start over".into()));
    }
    let (epoch, t) = (
        get("epoch").parse::<usize>(),
        get("adam_steps").parse::<u64>(),
    );
    let (Ok(epoch), Ok(t)) = (epoch, t) else {
        return Err(bad("its epoch or step count is not a number".into()));
    };
    let [params, m, v, geo_mean, geo_scale] = tensors;
    let mut adam = Adam::new(p);
    adam.restore(m, v, t)
        .ok_or_else(|| bad("its optimiser state has another length".into()))?;
    Ok(State {
        net: Net {
            shape,
            params,
            geo_mean,
            geo_scale,
        },
        adam,
        epoch,
    })
}

/// Trains the backbone with `s` and writes its weights to `out` (atomically), with
/// `command` recorded in their metadata; resumes from `<out>.ckpt` when it is there.
/// `progress` counts optimiser steps; `on_epoch` gets each epoch's number, mean loss
/// and validation matching rate after its checkpoint is written, and may stop training
/// there ([`TrainError::Stopped`]; a rerun resumes).
pub fn train(
    s: &TrainSettings,
    out: &Path,
    command: &str,
    progress: &ProgressBar,
    mut on_epoch: impl FnMut(usize, f32, f64) -> ControlFlow<()>,
) -> Result<TrainReport, TrainError> {
    s.check()?;
    let clock = std::time::Instant::now();
    let collect = |worlds: &[WorldSpec]| -> Vec<Pair> {
        worlds.iter().flat_map(|w| world_pairs(w, s)).collect()
    };
    let (pairs, held_out) = (collect(&s.worlds), collect(&s.validation));
    if pairs.is_empty() {
        return Err(TrainError::NoPairs);
    }
    let data_seconds = clock.elapsed().as_secs_f64();
    let settings = s.hash();
    let ckpt = checkpoint_path(out);
    let mut state = if ckpt.is_file() {
        load_checkpoint(&ckpt, s.shape, settings)?
    } else {
        let (mean, scale) = standardisation(&pairs, &s.shape);
        State {
            net: Net::init(s.shape, s.seed, mean, scale),
            adam: Adam::new(s.shape.params()),
            epoch: 0,
        }
    };
    let resumed_from = state.epoch;
    let steps_per_epoch = pairs.len().div_ceil(s.batch);
    let schedule = OneCycle {
        max_lr: s.lr,
        total_steps: (steps_per_epoch * s.epochs) as u64,
        warmup: 0.1,
        div: 25.0,
        final_lr: s.lr / 1e3,
    };
    progress.set_length((steps_per_epoch * s.epochs) as u64);
    progress.set_position((steps_per_epoch * state.epoch) as u64);
    let geometric = geometric_top1(
        &held_out,
        &s.shape,
        &state.net.geo_mean,
        &state.net.geo_scale,
    );
    let train_clock = std::time::Instant::now();
    let mut epoch_loss = Vec::new();
    // Measured after each epoch; before the first only when none is left to run (a
    // rerun of a finished checkpoint).
    let mut validation = None;
    while state.epoch < s.epochs {
        let mut order: Vec<usize> = (0..pairs.len()).collect();
        order.shuffle(&mut rand::rngs::StdRng::seed_from_u64(
            s.seed ^ (state.epoch as u64 + 1).wrapping_mul(0x2545_F491_4F6C_DD1D),
        ));
        let mut total = 0f64;
        for batch in order.chunks(s.batch) {
            let net = &state.net;
            let parts: Vec<(f32, Vec<f32>)> = batch
                .par_iter()
                .map(|&i| {
                    let mut g = vec![0f32; net.params.len()];
                    let (loss, _) = pair_loss(net, &pairs[i], s.temperature, Some(&mut g));
                    (loss, g)
                })
                .collect();
            let mut grad = vec![0f32; state.net.params.len()];
            for (loss, g) in &parts {
                total += *loss as f64;
                for (a, b) in grad.iter_mut().zip(g) {
                    *a += b / batch.len() as f32;
                }
            }
            clip_grad_norm(&mut grad, 1.0);
            let lr = schedule.lr(state.adam.steps());
            state.adam.step(&mut state.net.params, &grad, lr);
            progress.inc(1);
        }
        state.epoch += 1;
        let mean = (total / pairs.len() as f64) as f32;
        epoch_loss.push(mean);
        let top1 = validation_top1(&state.net, &held_out, s.temperature);
        validation = Some(top1);
        save_checkpoint(&ckpt, &state, settings)?;
        if on_epoch(state.epoch, mean, top1).is_break() && state.epoch < s.epochs {
            return Err(TrainError::Stopped {
                path: ckpt,
                epoch: state.epoch,
            });
        }
    }
    let validation =
        validation.unwrap_or_else(|| validation_top1(&state.net, &held_out, s.temperature));
    let meta = [
        ("command", command.to_string()),
        ("seed", s.seed.to_string()),
        ("settings", format!("{settings:016x}")),
        ("validation_top1", format!("{validation:.4}")),
        ("geometric_top1", format!("{geometric:.4}")),
    ];
    let bytes = to_bytes(&state.net, true, &meta);
    crate::io::atomic::write(out, &bytes).map_err(|source| TrainError::Io {
        path: out.into(),
        source,
    })?;
    std::fs::remove_file(&ckpt).map_err(|source| TrainError::Io { path: ckpt, source })?;
    progress.finish_and_clear();
    Ok(TrainReport {
        pairs: pairs.len(),
        anchors: pairs.iter().map(|p| p.n).sum(),
        epoch_loss,
        validation_top1: validation,
        geometric_top1: geometric,
        data_seconds,
        train_seconds: train_clock.elapsed().as_secs_f64(),
        resumed_from,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_gradient_matches_finite_differences() {
        let shape = Shape {
            k: 4,
            g: 5,
            h1: 6,
            h2: 7,
            h3: 8,
            d: 4,
        };
        let mut rng = rand::rngs::StdRng::seed_from_u64(3);
        use rand::Rng;
        let n = 6;
        let mut draw = || -> Vec<f32> {
            (0..n * shape.input_len())
                .map(|_| rng.random_range(-1.0f32..1.0))
                .collect()
        };
        let pair = Pair {
            n,
            a: draw(),
            b: draw(),
        };
        let mut net = Net::init(shape, 5, vec![0.1; 5], vec![2.0; 5]);
        // Non-zero biases, so that no ReLU sits at its kink.
        for (i, p) in net.params.iter_mut().enumerate() {
            *p += 0.05 * ((i * 7919 % 13) as f32 / 13.0 - 0.5);
        }
        let tau = 0.5;
        let mut grad = vec![0f32; net.params.len()];
        pair_loss(&net, &pair, tau, Some(&mut grad));
        let (mut num2, mut diff2) = (0f64, 0f64);
        for (i, &analytic) in grad.iter().enumerate() {
            let eps = 1e-2;
            let mut up = net.clone();
            up.params[i] += eps;
            let mut down = net.clone();
            down.params[i] -= eps;
            let numeric = (pair_loss(&up, &pair, tau, None).0
                - pair_loss(&down, &pair, tau, None).0) as f64
                / (2.0 * eps as f64);
            num2 += numeric * numeric;
            diff2 += (numeric - analytic as f64).powi(2);
        }
        let rel = (diff2 / num2).sqrt();
        assert!(num2 > 1e-6, "the loss depends on the parameters");
        assert!(rel < 2e-2, "relative gradient error {rel}");
    }

    #[test]
    fn info_nce_is_low_for_matched_and_high_for_shuffled_descriptors() {
        let (n, d) = (8, 8);
        let a: Vec<f32> = (0..n * d).map(|i| f32::from(i % d == i / d)).collect();
        let (low, top1, _, _) = info_nce(&a, &a, n, 0.1);
        let mut b = a[d..].to_vec();
        b.extend_from_slice(&a[..d]);
        let (high, wrong, _, _) = info_nce(&a, &b, n, 0.1);
        assert!(low < 0.01 && top1 == 1.0, "{low} {top1}");
        assert!(high > 5.0 && wrong == 0.0, "{high} {wrong}");
    }
}
