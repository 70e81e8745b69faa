//! The regressor for training, in f32 with its backward pass: the network of
//! [`flashmix_core::model`] plus what only training needs (BatchNorm before folding,
//! dropout). All trainable parameters live in one flat vector, so the optimiser is one
//! loop.
//!
//! Batches are `B x M x d` standardised descriptors (row-major). Token mixing runs per
//! sample as `W1 (th x M) * LN(X_b) (M x d)`; channel mixing and the aggregation linear run
//! on all `B * M` rows at once, except that the aggregation's `M x l` activations are
//! recomputed per sample in the backward pass rather than stored (they would be
//! `B * M * l` floats).

#![allow(clippy::needless_range_loop)] // index arithmetic over rows and columns

use crate::gemm::gemm;
use crate::layers::*;
use flashmix_core::model::{HEAD_OUT, ModelConfig};
use rand::rngs::SmallRng;
use rand::{Rng, SeedableRng};
use rayon::prelude::*;

/// Offsets of a linear layer's weights and bias in the flat parameter vector.
#[derive(Clone, Copy, Debug)]
struct Lin {
    w: usize,
    b: usize,
    rows: usize,
    cols: usize,
}

/// Offsets of a LayerNorm's or BatchNorm's gain and bias.
#[derive(Clone, Copy, Debug)]
struct Norm {
    g: usize,
    b: usize,
    n: usize,
}

#[derive(Clone, Debug)]
struct Mixer {
    tok_ln: Norm,
    tok1: Lin,
    tok2: Lin,
    ch_ln: Norm,
    ch1: Lin,
    ch2: Lin,
}

#[derive(Clone, Debug)]
struct Layout {
    mixers: Vec<Mixer>,
    agg_ln: Norm,
    agg: Lin,
    pred: Vec<(Lin, Norm)>,
    head: Lin,
    /// Training only: the projector's two linears and the two learnable scalars of the
    /// SigLIP regulariser (log-temperature, bias), after everything the core exports.
    proj: Option<(Lin, Lin, usize)>,
    total: usize,
}

impl Layout {
    fn new(c: &ModelConfig, projector: Option<(usize, usize)>) -> Layout {
        let mut at = 0usize;
        let mut take = |n: usize| {
            let o = at;
            at += n;
            o
        };
        let lin = |rows: usize, cols: usize, take: &mut dyn FnMut(usize) -> usize| Lin {
            w: take(rows * cols),
            b: take(rows),
            rows,
            cols,
        };
        let norm = |n: usize, take: &mut dyn FnMut(usize) -> usize| Norm {
            g: take(n),
            b: take(n),
            n,
        };
        let (m, d, l) = (c.m(), c.d(), c.l());
        let (th, ch, w) = (
            c.token_hidden as usize,
            c.channel_hidden as usize,
            c.predictor_width as usize,
        );
        let mut mixers = Vec::new();
        for _ in 0..c.mixer_layers {
            mixers.push(Mixer {
                tok_ln: norm(d, &mut take),
                tok1: lin(th, m, &mut take),
                tok2: lin(m, th, &mut take),
                ch_ln: norm(d, &mut take),
                ch1: lin(ch, d, &mut take),
                ch2: lin(d, ch, &mut take),
            });
        }
        let agg_ln = norm(d, &mut take);
        let agg = lin(l, d, &mut take);
        let mut pred = Vec::new();
        let mut width = l;
        for _ in 0..c.predictor_depth {
            pred.push((lin(w, width, &mut take), norm(w, &mut take)));
            width = w;
        }
        let head = lin(HEAD_OUT, width, &mut take);
        let proj = projector.map(|(hidden, out)| {
            let a = lin(hidden, l, &mut take);
            let b = lin(out, hidden, &mut take);
            (a, b, take(2))
        });
        Layout {
            mixers,
            agg_ln,
            agg,
            pred,
            head,
            proj,
            total: at,
        }
    }
}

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

/// What the forward pass keeps for the backward pass.
#[derive(Default, Debug)]
pub struct Cache {
    batch: usize,
    /// Residual stream before each mixer sub-block (token, channel), then the final.
    xs: Vec<Vec<f32>>,
    ln_hat: Vec<Vec<f32>>,
    ln_rstd: Vec<Vec<f32>>,
    ln_out: Vec<Vec<f32>>,
    /// Pre-GELU hidden activations of each MLP.
    hidden: Vec<Vec<f32>>,
    pooled: Vec<f32>,
    /// Per predictor layer: input, pre-BN, BN xhat, BN rstd, post-ReLU mask x dropout scale.
    pred_in: Vec<Vec<f32>>,
    bn_hat: Vec<Vec<f32>>,
    bn_rstd: Vec<Vec<f32>>,
    keep: Vec<Vec<f32>>,
    head_in: Vec<f32>,
    /// `B x 6` head outputs (translation then log-quaternion).
    pub out: Vec<f32>,
    /// Projector pre-ReLU hidden activations.
    proj_hidden: Vec<f32>,
    /// `B x p` projector outputs (empty without a projector), for the regulariser.
    pub projection: Vec<f32>,
}

impl Cache {
    /// LayerNorm of the rows of `x` (`d` wide), its normalised values, `1 / std` and
    /// output kept for the backward pass; returns their index.
    fn norm(&mut self, x: &[f32], d: usize, g: &[f32], b: &[f32]) -> usize {
        let rows = x.len() / d;
        let (mut hat, mut y, mut rstd) =
            (vec![0.0; rows * d], vec![0.0; rows * d], vec![0.0; rows]);
        layer_norm(x, d, g, b, &mut hat, &mut y, &mut rstd);
        self.ln_hat.push(hat);
        self.ln_rstd.push(rstd);
        self.ln_out.push(y);
        self.ln_out.len() - 1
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
            ones(&mut params, &mx.tok_ln);
            ones(&mut params, &mx.ch_ln);
            for l in [mx.tok1, mx.tok2, mx.ch1, mx.ch2] {
                for v in &mut params[l.w..l.w + l.rows * l.cols] {
                    *v = trunc_normal(&mut rng);
                }
            }
        }
        ones(&mut params, &layout.agg_ln);
        let uniform = |p: &mut Vec<f32>, l: &Lin, rng: &mut SmallRng| {
            let a = 1.0 / (l.cols as f32).sqrt();
            for v in &mut p[l.w..l.b + l.rows] {
                *v = rng.random_range(-a..a);
            }
        };
        uniform(&mut params, &layout.agg, &mut rng);
        let mut running = Vec::new();
        for (l, n) in &layout.pred {
            uniform(&mut params, l, &mut rng);
            ones(&mut params, n);
            let mut r = vec![0.0; 2 * n.n];
            r[n.n..].iter_mut().for_each(|v| *v = 1.0);
            running.push(r);
        }
        uniform(&mut params, &layout.head, &mut rng);
        if let Some((a, b, sc)) = &layout.proj {
            uniform(&mut params, a, &mut rng);
            uniform(&mut params, b, &mut rng);
            params[*sc] = 10f32.ln();
            params[sc + 1] = -10.0;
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

    /// This network with a projector added (its other weights and statistics kept); the
    /// projector is initialised as [`Network::with_projector`] would from `seed`.
    pub fn add_projector(&mut self, hidden: usize, out: usize, seed: u64) {
        let mut next = Network::with_projector(self.config, Some((hidden, out)), seed);
        let n = self.layout.proj.map_or(self.layout.total, |(a, _, _)| a.w);
        next.params[..n].copy_from_slice(&self.params[..n]);
        next.running.clone_from(&self.running);
        next.dropout = self.dropout;
        next.bn_momentum = self.bn_momentum;
        *self = next;
    }

    /// The projector's `(hidden, out)` widths, if it has one.
    pub fn projector(&self) -> Option<(usize, usize)> {
        self.layout.proj.map(|(a, b, _)| (a.rows, b.rows))
    }

    /// Offset in [`Network::params`] of the SigLIP log-temperature (the bias follows).
    pub fn siglip_scalars(&self) -> Option<usize> {
        self.layout.proj.map(|(_, _, s)| s)
    }

    /// Every trainable tensor by name (`mixer0.token1.weight`, `pred2.bn.bias`, ...) with
    /// its range in [`Network::params`].
    pub fn tensors(&self) -> Vec<(String, std::ops::Range<usize>)> {
        let mut v = Vec::new();
        let lin = |v: &mut Vec<(String, std::ops::Range<usize>)>, name: String, l: &Lin| {
            v.push((format!("{name}.weight"), l.w..l.w + l.rows * l.cols));
            v.push((format!("{name}.bias"), l.b..l.b + l.rows));
        };
        let norm = |v: &mut Vec<(String, std::ops::Range<usize>)>, name: String, n: &Norm| {
            v.push((format!("{name}.gain"), n.g..n.g + n.n));
            v.push((format!("{name}.bias"), n.b..n.b + n.n));
        };
        let lay = &self.layout;
        for (k, mx) in lay.mixers.iter().enumerate() {
            norm(&mut v, format!("mixer{k}.token_norm"), &mx.tok_ln);
            lin(&mut v, format!("mixer{k}.token1"), &mx.tok1);
            lin(&mut v, format!("mixer{k}.token2"), &mx.tok2);
            norm(&mut v, format!("mixer{k}.channel_norm"), &mx.ch_ln);
            lin(&mut v, format!("mixer{k}.channel1"), &mx.ch1);
            lin(&mut v, format!("mixer{k}.channel2"), &mx.ch2);
        }
        norm(&mut v, "aggregate.norm".into(), &lay.agg_ln);
        lin(&mut v, "aggregate.linear".into(), &lay.agg);
        for (k, (l, n)) in lay.pred.iter().enumerate() {
            lin(&mut v, format!("pred{k}.linear"), l);
            norm(&mut v, format!("pred{k}.bn"), n);
        }
        lin(&mut v, "head".into(), &lay.head);
        if let Some((a, b, sc)) = &lay.proj {
            lin(&mut v, "projector1".into(), a);
            lin(&mut v, "projector2".into(), b);
            v.push(("projector.siglip".into(), *sc..sc + 2));
        }
        v
    }

    fn p(&self, o: usize, n: usize) -> &[f32] {
        &self.params[o..o + n]
    }

    /// Forward pass on `x` (`B x M x d`, standardised). `train` selects batch statistics
    /// and dropout (with masks drawn from `seed`) over running statistics and no dropout.
    pub fn forward(&mut self, x: &[f32], batch: usize, train: bool, seed: u64) -> Cache {
        let c = self.config;
        let (m, d, l) = (c.m(), c.d(), c.l());
        let rows = batch * m;
        assert_eq!(
            x.len(),
            rows * d,
            "batch of {batch} needs {} values",
            rows * d
        );
        let mut cache = Cache {
            batch,
            ..Default::default()
        };
        let mut cur = x.to_vec();
        let layout = self.layout.clone();
        for mx in &layout.mixers {
            // Token mixing.
            let k = cache.norm(&cur, d, self.p(mx.tok_ln.g, d), self.p(mx.tok_ln.b, d));
            let a = &cache.ln_out[k];
            let th = mx.tok1.rows;
            let mut h = vec![0.0; batch * th * d];
            let mut next = cur.clone();
            let this = &*self;
            let samples = h.par_chunks_mut(th * d).zip(next.par_chunks_mut(m * d));
            samples.enumerate().for_each(|(b, (hb, yb))| {
                for r in 0..th {
                    hb[r * d..(r + 1) * d]
                        .iter_mut()
                        .for_each(|v| *v = this.params[mx.tok1.b + r]);
                }
                gemm(
                    th,
                    m,
                    d,
                    1.0,
                    this.p(mx.tok1.w, th * m),
                    false,
                    &a[b * m * d..(b + 1) * m * d],
                    false,
                    1.0,
                    hb,
                );
                let g: Vec<f32> = hb.iter().map(|&v| gelu(v)).collect();
                for r in 0..m {
                    yb[r * d..(r + 1) * d]
                        .iter_mut()
                        .for_each(|v| *v += this.params[mx.tok2.b + r]);
                }
                gemm(
                    m,
                    th,
                    d,
                    1.0,
                    this.p(mx.tok2.w, m * th),
                    false,
                    &g,
                    false,
                    1.0,
                    yb,
                );
            });
            cache.xs.push(std::mem::replace(&mut cur, next));
            cache.hidden.push(h);
            // Channel mixing.
            let k = cache.norm(&cur, d, self.p(mx.ch_ln.g, d), self.p(mx.ch_ln.b, d));
            let a = &cache.ln_out[k];
            let ch = mx.ch1.rows;
            let mut h = bias_rows(rows, self.p(mx.ch1.b, ch));
            gemm(
                rows,
                d,
                ch,
                1.0,
                a,
                false,
                self.p(mx.ch1.w, ch * d),
                true,
                1.0,
                &mut h,
            );
            let g: Vec<f32> = h.iter().map(|&v| gelu(v)).collect();
            let mut next = cur.clone();
            add_bias_rows(&mut next, self.p(mx.ch2.b, d));
            gemm(
                rows,
                ch,
                d,
                1.0,
                &g,
                false,
                self.p(mx.ch2.w, d * ch),
                true,
                1.0,
                &mut next,
            );
            cache.xs.push(std::mem::replace(&mut cur, next));
            cache.hidden.push(h);
        }
        // Aggregation: LN -> Linear(d -> l) -> ReLU -> mean over points.
        let k = cache.norm(
            &cur,
            d,
            self.p(layout.agg_ln.g, d),
            self.p(layout.agg_ln.b, d),
        );
        let a = &cache.ln_out[k];
        let mut pooled = vec![0.0; batch * l];
        let this = &*self;
        pooled.par_chunks_mut(l).enumerate().for_each_init(
            || vec![0.0; m * l],
            |z, (b, pb)| {
                this.agg_pre(&a[b * m * d..(b + 1) * m * d], z);
                for zr in z.chunks_exact(l) {
                    for (p, &v) in pb.iter_mut().zip(zr) {
                        *p += v.max(0.0);
                    }
                }
                pb.iter_mut().for_each(|v| *v /= m as f32);
            },
        );
        cache.xs.push(cur);
        if let Some((p1, p2, _)) = layout.proj {
            let mut h = bias_rows(batch, self.p(p1.b, p1.rows));
            gemm(
                batch,
                l,
                p1.rows,
                1.0,
                &pooled,
                false,
                self.p(p1.w, p1.rows * l),
                true,
                1.0,
                &mut h,
            );
            let r: Vec<f32> = h.iter().map(|v| v.max(0.0)).collect();
            let mut z = bias_rows(batch, self.p(p2.b, p2.rows));
            gemm(
                batch,
                p1.rows,
                p2.rows,
                1.0,
                &r,
                false,
                self.p(p2.w, p2.rows * p1.rows),
                true,
                1.0,
                &mut z,
            );
            cache.proj_hidden = h;
            cache.projection = z;
        }
        cache.pooled = pooled.clone();
        // Predictor: Linear -> BatchNorm -> ReLU -> Dropout.
        let mut rng = SmallRng::seed_from_u64(seed);
        let mut v = pooled;
        for (k, (lin, bn)) in layout.pred.iter().enumerate() {
            let w = lin.rows;
            let mut zp = bias_rows(batch, self.p(lin.b, w));
            gemm(
                batch,
                lin.cols,
                w,
                1.0,
                &v,
                false,
                self.p(lin.w, w * lin.cols),
                true,
                1.0,
                &mut zp,
            );
            let mut y = vec![0.0; batch * w];
            let (mut xh, mut rsd) = (vec![0.0; batch * w], vec![0.0; w]);
            if train {
                let (g, bb) = (
                    self.params[bn.g..bn.g + w].to_vec(),
                    self.params[bn.b..bn.b + w].to_vec(),
                );
                batch_norm_train(
                    &zp,
                    batch,
                    w,
                    &g,
                    &bb,
                    &mut xh,
                    &mut y,
                    &mut rsd,
                    &mut self.running[k],
                    self.bn_momentum,
                );
            } else {
                batch_norm_eval(
                    &zp,
                    w,
                    self.p(bn.g, w),
                    self.p(bn.b, w),
                    &self.running[k],
                    &mut y,
                );
            }
            let scale = 1.0 / (1.0 - self.dropout);
            let keep: Vec<f32> = y
                .iter()
                .map(|&yv| {
                    let alive =
                        !train || self.dropout == 0.0 || rng.random::<f32>() >= self.dropout;
                    if yv > 0.0 && alive {
                        if train { scale } else { 1.0 }
                    } else {
                        0.0
                    }
                })
                .collect();
            cache.pred_in.push(std::mem::replace(
                &mut v,
                y.iter().zip(&keep).map(|(a, k)| a * k).collect(),
            ));
            cache.bn_hat.push(xh);
            cache.bn_rstd.push(rsd);
            cache.keep.push(keep);
        }
        let h = layout.head;
        let mut out = bias_rows(batch, self.p(h.b, HEAD_OUT));
        gemm(
            batch,
            h.cols,
            HEAD_OUT,
            1.0,
            &v,
            false,
            self.p(h.w, HEAD_OUT * h.cols),
            true,
            1.0,
            &mut out,
        );
        cache.head_in = v;
        cache.out = out;
        cache
    }

    /// `z = LN-output (M x d) * W_agg^T + b` for one sample.
    fn agg_pre(&self, a: &[f32], z: &mut [f32]) {
        let lin = self.layout.agg;
        let m = a.len() / lin.cols;
        z.chunks_exact_mut(lin.rows)
            .for_each(|r| r.copy_from_slice(self.p(lin.b, lin.rows)));
        gemm(
            m,
            lin.cols,
            lin.rows,
            1.0,
            a,
            false,
            self.p(lin.w, lin.rows * lin.cols),
            true,
            1.0,
            z,
        );
    }

    /// Backward pass from `d_out` (`B x 6`, the loss gradient of the head outputs) into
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
        let c = self.config;
        let (m, d, l) = (c.m(), c.d(), c.l());
        let batch = cache.batch;
        let rows = batch * m;
        let lay = &self.layout;
        // Head.
        let h = lay.head;
        gemm(
            HEAD_OUT,
            batch,
            h.cols,
            1.0,
            d_out,
            true,
            &cache.head_in,
            false,
            1.0,
            &mut grad[h.w..h.w + HEAD_OUT * h.cols],
        );
        col_sum(d_out, HEAD_OUT, &mut grad[h.b..h.b + HEAD_OUT]);
        let mut dv = vec![0.0; batch * h.cols];
        gemm(
            batch,
            HEAD_OUT,
            h.cols,
            1.0,
            d_out,
            false,
            self.p(h.w, HEAD_OUT * h.cols),
            false,
            0.0,
            &mut dv,
        );
        // Predictor, last layer first.
        for (k, (lin, bn)) in lay.pred.iter().enumerate().rev() {
            let w = lin.rows;
            let dy: Vec<f32> = dv.iter().zip(&cache.keep[k]).map(|(a, b)| a * b).collect();
            let mut dz = vec![0.0; batch * w];
            let (dg, db) = two_mut(grad, bn.g, bn.b, w);
            batch_norm_backward(
                &dy,
                &cache.bn_hat[k],
                &cache.bn_rstd[k],
                batch,
                w,
                self.p(bn.g, w),
                dg,
                db,
                &mut dz,
            );
            gemm(
                w,
                batch,
                lin.cols,
                1.0,
                &dz,
                true,
                &cache.pred_in[k],
                false,
                1.0,
                &mut grad[lin.w..lin.w + w * lin.cols],
            );
            col_sum(&dz, w, &mut grad[lin.b..lin.b + w]);
            let mut dp = vec![0.0; batch * lin.cols];
            gemm(
                batch,
                w,
                lin.cols,
                1.0,
                &dz,
                false,
                self.p(lin.w, w * lin.cols),
                false,
                0.0,
                &mut dp,
            );
            dv = dp;
        }
        // Projector, into the same global-descriptor gradient.
        if let (Some((p1, p2, _)), Some(dz)) = (lay.proj, d_proj) {
            let (hid, out) = (p1.rows, p2.rows);
            let r: Vec<f32> = cache.proj_hidden.iter().map(|v| v.max(0.0)).collect();
            gemm(
                out,
                batch,
                hid,
                1.0,
                dz,
                true,
                &r,
                false,
                1.0,
                &mut grad[p2.w..p2.w + out * hid],
            );
            col_sum(dz, out, &mut grad[p2.b..p2.b + out]);
            let mut dh = vec![0.0; batch * hid];
            gemm(
                batch,
                out,
                hid,
                1.0,
                dz,
                false,
                self.p(p2.w, out * hid),
                false,
                0.0,
                &mut dh,
            );
            dh.iter_mut()
                .zip(&cache.proj_hidden)
                .for_each(|(g, &h)| *g = if h > 0.0 { *g } else { 0.0 });
            gemm(
                hid,
                batch,
                l,
                1.0,
                &dh,
                true,
                &cache.pooled,
                false,
                1.0,
                &mut grad[p1.w..p1.w + hid * l],
            );
            col_sum(&dh, hid, &mut grad[p1.b..p1.b + hid]);
            gemm(
                batch,
                hid,
                l,
                1.0,
                &dh,
                false,
                self.p(p1.w, hid * l),
                false,
                1.0,
                &mut dv,
            );
        }
        // Aggregation, recomputing each sample's pre-activations.
        let li = cache.ln_out.len() - 1;
        let a = &cache.ln_out[li];
        let agg = lay.agg;
        let mut da = vec![0.0; rows * d];
        let ranges = [agg.w..agg.w + l * d, agg.b..agg.b + l];
        chunked_grad(
            batch,
            &mut da,
            m * d,
            grad,
            &ranges,
            |samples, da_c, parts| {
                let mut z = vec![0.0; m * l];
                let [gw, gb] = parts else { return };
                for (j, b) in samples.enumerate() {
                    let ab = &a[b * m * d..(b + 1) * m * d];
                    self.agg_pre(ab, &mut z);
                    // d(mean of ReLU) / dz: the pooled gradient over M where z > 0. Scaled once
                    // per sample so that the loop is a branch-free select the compiler vectorises.
                    let dp: Vec<f32> = dv[b * l..(b + 1) * l]
                        .iter()
                        .map(|g| g / m as f32)
                        .collect();
                    for zr in z.chunks_exact_mut(l) {
                        for (zv, &g) in zr.iter_mut().zip(&dp) {
                            *zv = if *zv > 0.0 { g } else { 0.0 };
                        }
                    }
                    gemm(l, m, d, 1.0, &z, true, ab, false, 1.0, gw);
                    col_sum(&z, l, gb);
                    gemm(
                        m,
                        l,
                        d,
                        1.0,
                        &z,
                        false,
                        self.p(agg.w, l * d),
                        false,
                        0.0,
                        &mut da_c[j * m * d..(j + 1) * m * d],
                    );
                }
            },
        );
        let mut dx = vec![0.0; rows * d];
        let (dg, db) = two_mut(grad, lay.agg_ln.g, lay.agg_ln.b, d);
        layer_norm_backward(
            &da,
            &cache.ln_hat[li],
            &cache.ln_rstd[li],
            d,
            self.p(lay.agg_ln.g, d),
            dg,
            db,
            &mut dx,
        );
        // Mixer layers, last first; each sub-block is x + f(LN(x)).
        for (k, mx) in lay.mixers.iter().enumerate().rev() {
            // Channel mixing (cache index 2k + 1).
            let ci = 2 * k + 1;
            let ch = mx.ch1.rows;
            let hpre = &cache.hidden[ci];
            let g: Vec<f32> = hpre.iter().map(|&v| gelu(v)).collect();
            gemm(
                d,
                rows,
                ch,
                1.0,
                &dx,
                true,
                &g,
                false,
                1.0,
                &mut grad[mx.ch2.w..mx.ch2.w + d * ch],
            );
            col_sum(&dx, d, &mut grad[mx.ch2.b..mx.ch2.b + d]);
            let mut dh = vec![0.0; rows * ch];
            gemm(
                rows,
                d,
                ch,
                1.0,
                &dx,
                false,
                self.p(mx.ch2.w, d * ch),
                false,
                0.0,
                &mut dh,
            );
            dh.iter_mut()
                .zip(hpre)
                .for_each(|(v, &x)| *v *= gelu_grad(x));
            gemm(
                ch,
                rows,
                d,
                1.0,
                &dh,
                true,
                &cache.ln_out[ci],
                false,
                1.0,
                &mut grad[mx.ch1.w..mx.ch1.w + ch * d],
            );
            col_sum(&dh, ch, &mut grad[mx.ch1.b..mx.ch1.b + ch]);
            let mut da = vec![0.0; rows * d];
            gemm(
                rows,
                ch,
                d,
                1.0,
                &dh,
                false,
                self.p(mx.ch1.w, ch * d),
                false,
                0.0,
                &mut da,
            );
            let (dg, db) = two_mut(grad, mx.ch_ln.g, mx.ch_ln.b, d);
            layer_norm_backward(
                &da,
                &cache.ln_hat[ci],
                &cache.ln_rstd[ci],
                d,
                self.p(mx.ch_ln.g, d),
                dg,
                db,
                &mut dx,
            );
            // Token mixing (cache index 2k).
            let ti = 2 * k;
            let th = mx.tok1.rows;
            let mut da = vec![0.0; rows * d];
            let ranges = [
                mx.tok2.w..mx.tok2.w + m * th,
                mx.tok2.b..mx.tok2.b + m,
                mx.tok1.w..mx.tok1.w + th * m,
                mx.tok1.b..mx.tok1.b + th,
            ];
            let dx_in = &dx;
            chunked_grad(
                batch,
                &mut da,
                m * d,
                grad,
                &ranges,
                |samples, da_c, parts| {
                    let [g2w, g2b, g1w, g1b] = parts else { return };
                    for (j, b) in samples.enumerate() {
                        let dyb = &dx_in[b * m * d..(b + 1) * m * d];
                        let hb = &cache.hidden[ti][b * th * d..(b + 1) * th * d];
                        let g: Vec<f32> = hb.iter().map(|&v| gelu(v)).collect();
                        gemm(m, d, th, 1.0, dyb, false, &g, true, 1.0, g2w);
                        row_sum(dyb, d, g2b);
                        let mut dh = vec![0.0; th * d];
                        gemm(
                            th,
                            m,
                            d,
                            1.0,
                            self.p(mx.tok2.w, m * th),
                            true,
                            dyb,
                            false,
                            0.0,
                            &mut dh,
                        );
                        dh.iter_mut().zip(hb).for_each(|(v, &x)| *v *= gelu_grad(x));
                        let ab = &cache.ln_out[ti][b * m * d..(b + 1) * m * d];
                        gemm(th, d, m, 1.0, &dh, false, ab, true, 1.0, g1w);
                        row_sum(&dh, d, g1b);
                        gemm(
                            m,
                            th,
                            d,
                            1.0,
                            self.p(mx.tok1.w, th * m),
                            true,
                            &dh,
                            false,
                            0.0,
                            &mut da_c[j * m * d..(j + 1) * m * d],
                        );
                    }
                },
            );
            let (dg, db) = two_mut(grad, mx.tok_ln.g, mx.tok_ln.b, d);
            layer_norm_backward(
                &da,
                &cache.ln_hat[ti],
                &cache.ln_rstd[ti],
                d,
                self.p(mx.tok_ln.g, d),
                dg,
                db,
                &mut dx,
            );
        }
    }

    /// The flat parameter vector of the core's inference layout
    /// ([`ModelConfig::for_each_tensor`]): BatchNorm folded into the predictor linears
    /// with the running statistics, and the standardisation and translation statistics
    /// added.
    pub fn export_params(
        &self,
        input_mean: &[f32],
        input_std: &[f32],
        translation_mean: [f32; 3],
        translation_scale: f32,
    ) -> Vec<f32> {
        let lay = &self.layout;
        let mut out = Vec::with_capacity(self.config.param_count());
        out.extend_from_slice(input_mean);
        out.extend_from_slice(input_std);
        let put =
            |out: &mut Vec<f32>, o: usize, n: usize| out.extend_from_slice(&self.params[o..o + n]);
        for mx in &lay.mixers {
            put(&mut out, mx.tok_ln.g, mx.tok_ln.n);
            put(&mut out, mx.tok_ln.b, mx.tok_ln.n);
            for l in [mx.tok1, mx.tok2] {
                put(&mut out, l.w, l.rows * l.cols + l.rows);
            }
            put(&mut out, mx.ch_ln.g, mx.ch_ln.n);
            put(&mut out, mx.ch_ln.b, mx.ch_ln.n);
            for l in [mx.ch1, mx.ch2] {
                put(&mut out, l.w, l.rows * l.cols + l.rows);
            }
        }
        put(&mut out, lay.agg_ln.g, lay.agg_ln.n);
        put(&mut out, lay.agg_ln.b, lay.agg_ln.n);
        put(
            &mut out,
            lay.agg.w,
            lay.agg.rows * lay.agg.cols + lay.agg.rows,
        );
        for (k, (lin, bn)) in lay.pred.iter().enumerate() {
            let (w, cols) = (lin.rows, lin.cols);
            let run = &self.running[k];
            let s: Vec<f32> = (0..w)
                .map(|r| self.params[bn.g + r] / (run[w + r] + BN_EPS).sqrt())
                .collect();
            for r in 0..w {
                out.extend(
                    self.params[lin.w + r * cols..lin.w + (r + 1) * cols]
                        .iter()
                        .map(|v| v * s[r]),
                );
            }
            for r in 0..w {
                out.push((self.params[lin.b + r] - run[r]) * s[r] + self.params[bn.b + r]);
            }
        }
        put(
            &mut out,
            lay.head.w,
            lay.head.rows * lay.head.cols + lay.head.rows,
        );
        out.extend_from_slice(&translation_mean);
        out.push(translation_scale);
        out
    }
}

/// Fixed number of contiguous batch chunks that the backward loops summing weight
/// gradients over samples run on in parallel. Each chunk sums its samples in order and
/// the chunks are added in order, so gradients do not depend on the thread count.
const CHUNKS: usize = 4;

/// Runs `f(samples, out_chunk, partial_gradients)` on the [`CHUNKS`] chunks of a batch
/// in parallel; `out` holds `per` values per sample (each chunk writes its own), the
/// partial gradients are zeroed buffers for `ranges` of `grad`, added into it in chunk
/// order afterwards.
fn chunked_grad(
    batch: usize,
    out: &mut [f32],
    per: usize,
    grad: &mut [f32],
    ranges: &[std::ops::Range<usize>],
    f: impl Fn(std::ops::Range<usize>, &mut [f32], &mut [Vec<f32>]) + Sync,
) {
    let size = batch.div_ceil(CHUNKS).max(1);
    let parts: Vec<Vec<Vec<f32>>> = out
        .par_chunks_mut(size * per)
        .enumerate()
        .map(|(c, o)| {
            let mut p: Vec<Vec<f32>> = ranges.iter().map(|r| vec![0.0; r.len()]).collect();
            let first = c * size;
            f(first..(first + size).min(batch), o, &mut p);
            p
        })
        .collect();
    for p in parts {
        for (r, v) in ranges.iter().zip(p) {
            grad[r.clone()].iter_mut().zip(v).for_each(|(g, x)| *g += x);
        }
    }
}

fn bias_rows(rows: usize, b: &[f32]) -> Vec<f32> {
    let mut v = Vec::with_capacity(rows * b.len());
    for _ in 0..rows {
        v.extend_from_slice(b);
    }
    v
}

fn add_bias_rows(x: &mut [f32], b: &[f32]) {
    for r in x.chunks_exact_mut(b.len()) {
        r.iter_mut().zip(b).for_each(|(v, bb)| *v += bb);
    }
}

/// `out[c] += sum over rows of x[r][c]` (x is `rows x n`).
fn col_sum(x: &[f32], n: usize, out: &mut [f32]) {
    for r in x.chunks_exact(n) {
        out.iter_mut().zip(r).for_each(|(o, v)| *o += v);
    }
}

/// `out[r] += sum over columns of x[r]` (x is `rows x n`).
fn row_sum(x: &[f32], n: usize, out: &mut [f32]) {
    for (o, r) in out.iter_mut().zip(x.chunks_exact(n)) {
        *o += r.iter().sum::<f32>();
    }
}

/// Two disjoint `n`-long windows of `v` at `a < b`.
fn two_mut(v: &mut [f32], a: usize, b: usize, n: usize) -> (&mut [f32], &mut [f32]) {
    let (lo, hi) = v.split_at_mut(b);
    (&mut lo[a..a + n], &mut hi[..n])
}
