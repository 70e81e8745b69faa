//! The regressor for training, in f32 with its backward pass: the network of
//! [`flashmix_core::model`] plus what only training needs (BatchNorm before folding,
//! dropout, the projector). All trainable parameters live in one flat vector, so the
//! optimiser is one loop; where each tensor lives is derived from the core's one tensor
//! walk (`layout`).
//!
//! Batches are `B x M x d` standardised descriptors (row-major). The stages, each with
//! its forward, backward and cache: `mixer`, `aggregate`, `head` (predictor and
//! pose head) and `projector` (training only); `dense` is the one linear layer and
//! `export` folds BatchNorm into the core's layout.

mod aggregate;
mod dense;
mod export;
mod head;
mod layout;
mod mask;
mod mixer;
mod projector;

pub use export::DataStats;

use crate::layers::{layer_norm, layer_norm_backward};
use flashmix_core::model::ModelConfig;
use layout::{Layout, Norm};
use rand::rngs::SmallRng;
use rand::{Rng, SeedableRng};
use rayon::prelude::*;

/// Training-time state of the regressor.
#[derive(Clone, Debug)]
pub struct Network {
    /// Shape (shared with the core).
    pub config: ModelConfig,
    /// All trainable parameters.
    pub params: Vec<f32>,
    /// BatchNorm running mean then variance, per predictor layer (`2 x width` each).
    pub running: Vec<Vec<f32>>,
    /// Dropout probability in the predictor (the reference: 0.08).
    pub dropout: f32,
    /// BatchNorm momentum (PyTorch's 0.1).
    pub bn_momentum: f32,
    layout: Layout,
}

/// What the forward pass keeps for the backward pass, stage by stage.
#[derive(Default, Debug)]
pub struct Cache {
    batch: usize,
    mixers: Vec<mixer::MixerCache>,
    aggregate: aggregate::AggregateCache,
    /// `B x l` global descriptors.
    pooled: Vec<f32>,
    projector: Option<projector::ProjectorCache>,
    head: head::HeadCache,
    /// `B x (6 + K)` head outputs (translation, log-quaternion, region logits).
    pub out: Vec<f32>,
    /// `B x p` projector outputs (empty without a projector), for the regulariser.
    pub projection: Vec<f32>,
}

/// A LayerNorm's output, normalised values and `1 / std`, kept for its backward pass.
#[derive(Debug, Default)]
pub(crate) struct NormCache {
    hat: Vec<f32>,
    rstd: Vec<f32>,
    out: Vec<f32>,
}

impl NormCache {
    /// LayerNorm of the `d`-wide rows of `x`.
    fn new(x: &[f32], d: usize, norm: Norm, p: &[f32]) -> NormCache {
        let rows = x.len() / d;
        let mut c = NormCache {
            hat: zeros(rows * d),
            rstd: zeros(rows),
            out: zeros(rows * d),
        };
        layer_norm(
            x,
            d,
            norm.gain(p),
            norm.bias(p),
            &mut c.hat,
            &mut c.out,
            &mut c.rstd,
        );
        c
    }

    /// From the output's gradient `dy`: gain and bias gradients into `grad`, the input's
    /// gradient added to `dx`.
    fn backward(&self, dy: &[f32], norm: Norm, p: &[f32], grad: &mut [f32], dx: &mut [f32]) {
        let (dg, db) = norm.grads(grad);
        layer_norm_backward(dy, &self.hat, &self.rstd, norm.n, norm.gain(p), dg, db, dx);
    }
}

impl Network {
    /// A freshly initialised network: Mixer linears truncated-normal (std 0.02) with zero
    /// bias as the reference; other linears PyTorch's default uniform(+-1/sqrt(fan_in));
    /// norms at gain 1, bias 0.
    pub fn new(config: ModelConfig, seed: u64) -> Network {
        Network::with_projector(config, None, seed)
    }

    /// [`Network::new`] with the training-only projector on the global descriptor:
    /// `Linear(l -> hidden) -> ReLU -> Linear(hidden -> out)` (the reference: 2048, 2048),
    /// initialised like the other linears, and the SigLIP scalars at log-temperature
    /// ln 10 and bias -10. The exported model never contains it.
    pub fn with_projector(
        config: ModelConfig,
        projector: Option<(usize, usize)>,
        seed: u64,
    ) -> Network {
        let layout = Layout::new(&config, projector);
        let mut params = vec![0f32; layout.total];
        let mut rng = SmallRng::seed_from_u64(seed);
        let trunc_normal = |rng: &mut SmallRng| loop {
            // Box-Muller, truncated at two standard deviations.
            let (u1, u2): (f32, f32) = (rng.random::<f32>().max(1e-12), rng.random());
            let z = (-2.0 * u1.ln()).sqrt() * (std::f32::consts::TAU * u2).cos();
            if z.abs() <= 2.0 {
                return z * 0.02;
            }
        };
        let ones = |p: &mut Vec<f32>, n: &Norm| p[n.g..n.g + n.n].iter_mut().for_each(|v| *v = 1.0);
        for mx in &layout.mixers {
            ones(&mut params, &mx.token_norm);
            ones(&mut params, &mx.channel_norm);
            for l in [mx.token_in, mx.token_out, mx.channel_in, mx.channel_out] {
                for v in &mut params[l.ranges()[0].clone()] {
                    *v = trunc_normal(&mut rng);
                }
            }
        }
        ones(&mut params, &layout.aggregate.norm);
        let uniform = |p: &mut Vec<f32>, l: &dense::Dense, rng: &mut SmallRng| {
            let a = 1.0 / (l.cols as f32).sqrt();
            for v in &mut p[l.w..l.b + l.rows] {
                *v = rng.random_range(-a..a);
            }
        };
        uniform(&mut params, &layout.aggregate.linear, &mut rng);
        let mut running = Vec::new();
        for (l, n) in &layout.head.predictor {
            uniform(&mut params, l, &mut rng);
            ones(&mut params, n);
            let mut r = vec![0.0; 2 * n.n];
            r[n.n..].iter_mut().for_each(|v| *v = 1.0);
            running.push(r);
        }
        uniform(&mut params, &layout.head.head, &mut rng);
        if let Some(pr) = &layout.projector {
            uniform(&mut params, &pr.hidden, &mut rng);
            uniform(&mut params, &pr.out, &mut rng);
            params[pr.siglip] = 10f32.ln();
            params[pr.siglip + 1] = -10.0;
        }
        Network {
            config,
            params,
            running,
            dropout: 0.08,
            bn_momentum: 0.1,
            layout,
        }
    }

    /// Number of trainable parameters.
    pub fn param_count(&self) -> usize {
        self.layout.total
    }

    /// [`Network::param_count`] and the lengths of [`Network::running`] of a network of
    /// this shape, without building it.
    pub fn sizes_of(
        config: &ModelConfig,
        projector: Option<(usize, usize)>,
    ) -> (usize, Vec<usize>) {
        let layout = Layout::new(config, projector);
        let running = layout.head.predictor.iter().map(|(_, n)| 2 * n.n).collect();
        (layout.total, running)
    }

    /// This network with a projector added (its other weights and statistics kept); the
    /// projector is initialised as [`Network::with_projector`] would from `seed`.
    pub fn add_projector(&mut self, hidden: usize, out: usize, seed: u64) {
        let mut next = Network::with_projector(self.config, Some((hidden, out)), seed);
        let n = self
            .layout
            .projector
            .map_or(self.layout.total, |pr| pr.hidden.w);
        next.params[..n].copy_from_slice(&self.params[..n]);
        next.running.clone_from(&self.running);
        next.dropout = self.dropout;
        next.bn_momentum = self.bn_momentum;
        *self = next;
    }

    /// The projector's `(hidden, out)` widths, if it has one.
    pub fn projector(&self) -> Option<(usize, usize)> {
        self.layout
            .projector
            .map(|pr| (pr.hidden.rows, pr.out.rows))
    }

    /// Offset in [`Network::params`] of the SigLIP log-temperature (the bias follows).
    pub fn siglip_scalars(&self) -> Option<usize> {
        self.layout.projector.map(|pr| pr.siglip)
    }

    /// Every trainable tensor by name (`mixer0.token1.weight`, `pred2.bn.bias`, ...) with
    /// its range in [`Network::params`], in parameter order.
    pub fn tensors(&self) -> Vec<(String, std::ops::Range<usize>)> {
        self.layout.named.clone()
    }

    /// Forward pass on `input` (`B x M x d`, standardised). `train` selects batch
    /// statistics and dropout (with masks drawn from `seed`) over running statistics and
    /// no dropout.
    pub fn forward(&mut self, input: &[f32], batch: usize, train: bool, seed: u64) -> Cache {
        let (m, d) = (self.config.m(), self.config.d());
        assert_eq!(
            input.len(),
            batch * m * d,
            "batch of {batch} needs {} values",
            batch * m * d
        );
        let (lay, p) = (&self.layout, &self.params);
        let mut x = Vec::with_capacity(input.len());
        x.par_extend(input.par_iter().copied());
        let mixers = lay
            .mixers
            .iter()
            .map(|mx| mixer::forward(mx, p, &mut x, batch, m, d))
            .collect();
        let (pooled, aggregate) = aggregate::forward(&lay.aggregate, p, &x, batch, m, d);
        let mode = head::Mode {
            train,
            seed,
            dropout: self.dropout,
            bn_momentum: self.bn_momentum,
        };
        // The projector and the head read the same descriptors: each runs on a thread of
        // its own, its products on that thread (the same sums as split), which took 2 %
        // less of the step at M = 512 than one after the other with each product split.
        let running = &mut self.running;
        let ((projection, projector), (out, head)) = rayon::join(
            || match &lay.projector {
                Some(pr) => {
                    let (z, c) = projector::forward(pr, p, &pooled, batch);
                    (z, Some(c))
                }
                None => (Vec::new(), None),
            },
            || head::forward(&lay.head, p, running, pooled.clone(), batch, mode),
        );
        Cache {
            batch,
            mixers,
            aggregate,
            pooled,
            projector,
            head,
            out,
            projection,
        }
    }

    /// Backward pass from `d_out` (`B x (6 + K)`, the loss gradient of the head outputs) into
    /// `grad` (same layout as `params`, accumulated). Needs the cache of a training-mode
    /// forward.
    pub fn backward(&self, cache: &Cache, d_out: &[f32], grad: &mut [f32]) {
        self.backward_with(cache, d_out, None, grad);
    }

    /// [`Network::backward`] with the gradient `d_proj` (`B x p`) of a regulariser on the
    /// projector's output as well.
    pub fn backward_with(
        &self,
        cache: &Cache,
        d_out: &[f32],
        d_proj: Option<&[f32]>,
        grad: &mut [f32],
    ) {
        let (m, d) = (self.config.m(), self.config.d());
        let batch = cache.batch;
        let (lay, p) = (&self.layout, &self.params);
        let mut dg = head::backward(&lay.head, p, &cache.head, d_out, batch, grad);
        if let (Some(pr), Some(pc), Some(dz)) = (&lay.projector, &cache.projector, d_proj) {
            projector::backward(pr, p, pc, &cache.pooled, dz, batch, grad, &mut dg);
        }
        let mut dx =
            aggregate::backward(&lay.aggregate, p, &cache.aggregate, &dg, batch, m, d, grad);
        for (k, (mx, mc)) in lay.mixers.iter().zip(&cache.mixers).enumerate().rev() {
            let input = match k {
                0 => mixer::InputGrad::Unread,
                _ => mixer::InputGrad::Wanted,
            };
            mixer::backward(mx, p, mc, [batch, m, d], input, &mut dx, grad);
        }
    }
}

/// Buffers of at least this many values are zeroed by [`zeros`] on all threads.
const PARALLEL_ZEROS: usize = 1 << 18;

/// `n` zeros, written on all of the pool's threads for a large buffer. A step's buffers
/// come back from the allocator as memory already used (freed memory is kept), which a
/// zeroed allocation clears on one thread: 32 MB for each of a batch's `B x M x d`
/// intermediates at M = 1024.
pub(crate) fn zeros<T: Copy + Default + Send + Sync>(n: usize) -> Vec<T> {
    if n < PARALLEL_ZEROS {
        return vec![T::default(); n];
    }
    let mut v = Vec::with_capacity(n);
    v.par_extend(rayon::iter::repeat_n(T::default(), n));
    v
}

/// Fixed number of contiguous batch chunks that the backward loops summing weight
/// gradients over samples run on in parallel. Each chunk sums its samples in order and
/// the chunks are added in order, so gradients do not depend on the thread count.
const CHUNKS: usize = 4;

/// Runs `f(samples, out_chunk, partial_gradients)` on the [`CHUNKS`] chunks of a batch
/// in parallel; `out` holds `per` values per sample (each chunk writes its own; with
/// `per` zero, each chunk gets an empty one), the partial gradients are zeroed buffers
/// for `ranges` of `grad`, added into it in chunk order afterwards. Each chunk starts at
/// a multiple of `unit` samples (the groups of a stage that lays out its cache a group
/// at a time).
#[allow(clippy::too_many_arguments)]
fn chunked_grad(
    batch: usize,
    unit: usize,
    out: &mut [f32],
    per: usize,
    grad: &mut [f32],
    ranges: &[std::ops::Range<usize>],
    f: impl Fn(std::ops::Range<usize>, &mut [f32], &mut [Vec<f32>]) + Sync,
) {
    let unit = unit.max(1);
    let size = batch.div_ceil(CHUNKS).div_ceil(unit).max(1) * unit;
    // A stage whose input gradient nothing reads passes no output (`per` zero).
    let outs: Vec<&mut [f32]> = match per {
        0 => (0..batch.div_ceil(size))
            .map(|_| Default::default())
            .collect(),
        _ => out.chunks_mut(size * per).collect(),
    };
    let parts: Vec<Vec<Vec<f32>>> = outs
        .into_par_iter()
        .enumerate()
        .map(|(c, o)| {
            let mut p: Vec<Vec<f32>> = ranges.iter().map(|r| vec![0.0; r.len()]).collect();
            let first = c * size;
            f(first..(first + size).min(batch), o, &mut p);
            p
        })
        .collect();
    // Each element adds the chunks' parts in chunk order; pieces of elements run in
    // parallel.
    for (k, r) in ranges.iter().enumerate() {
        let pieces = grad[r.clone()].par_chunks_mut(SUM_PIECE).enumerate();
        pieces.for_each(|(i, g)| {
            for part in &parts {
                let v = &part[k][i * SUM_PIECE..][..g.len()];
                g.iter_mut().zip(v).for_each(|(g, x)| *g += x);
            }
        });
    }
}

/// Gradient values per piece of [`chunked_grad`]'s parallel sum of the chunks.
const SUM_PIECE: usize = 1 << 15;
