//! Shared helpers for the cross-crate tests: random models in the flat parameter layout
//! of [`ModelConfig::for_each_tensor`], blob building and calibration through the public
//! core API, an independent naive f64 implementation of the regressor (it shares only
//! the tensor names with the core) to check the core against, and stage recorders;
//! [`data`], where the tests find real data and how they skip what is missing.

pub mod data;

use flashmix_core::blob;
use flashmix_core::blob::InputSource;
use flashmix_core::infer::{InputRanges, Observer, Stage};
use flashmix_core::model::{
    HEAD_OUT, ModelConfig, NormPart, Precision, REGION_POSE, TensorId, TensorSpec,
};
use flashmix_core::{Blob, Regressor, quant};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

/// A random model: LayerNorm gains near 1, linears uniform with variance `gain / cols`
/// (2 for the ReLU predictor, 1 elsewhere), biases small, standardisation statistics and
/// the translation offset arbitrary (standard deviations and the scale positive).
pub fn random_params(cfg: &ModelConfig, seed: u64) -> Vec<f32> {
    let mut rng = StdRng::seed_from_u64(seed);
    let mut out = Vec::with_capacity(cfg.param_count());
    cfg.for_each_tensor::<()>(|id, spec| {
        match spec {
            TensorSpec::Vector { len } if id == TensorId::RegionPoses => {
                // Each anchor: a centre, and a unit quaternion of any rotation.
                for _ in 0..len / REGION_POSE {
                    out.extend((0..3).map(|_| rng.random_range(-5.0f32..5.0)));
                    let q: Vec<f32> = (0..4).map(|_| rng.random_range(-1.0f32..1.0)).collect();
                    let n = q.iter().map(|v| v * v).sum::<f32>().sqrt().max(1e-3);
                    out.extend(q.iter().map(|v| v / n));
                }
            }
            TensorSpec::Vector { len } => {
                let range = match id {
                    TensorId::InputMean => -1.0f32..3.0,
                    TensorId::InputStd | TensorId::TranslationScale => 0.5..2.0,
                    TensorId::TranslationMean => -3.0..3.0,
                    TensorId::TokenNorm(_, NormPart::Gain)
                    | TensorId::ChannelNorm(_, NormPart::Gain)
                    | TensorId::AggregateNorm(NormPart::Gain) => 0.8..1.2,
                    _ => -0.1..0.1,
                };
                out.extend((0..len).map(|_| rng.random_range(range.clone())));
            }
            TensorSpec::Linear { rows, cols } => {
                let gain = if matches!(id, TensorId::Predictor(_)) {
                    2.0
                } else {
                    1.0
                };
                let a = (3.0 * gain / cols as f32).sqrt();
                out.extend((0..rows * cols).map(|_| rng.random_range(-a..a)));
                out.extend((0..rows).map(|_| rng.random_range(-0.05f32..0.05)));
            }
        }
        Ok(())
    })
    .unwrap();
    assert_eq!(out.len(), cfg.param_count());
    out
}

/// Random raw descriptors for `n` points: non-negative like the backbone's (after ReLU),
/// with per-channel offsets.
pub fn random_tokens(cfg: &ModelConfig, n: usize, seed: u64) -> Vec<f32> {
    let mut rng = StdRng::seed_from_u64(seed);
    (0..n * cfg.d())
        .map(|_| rng.random_range(0.0f32..4.0))
        .collect()
}

/// The blob of `params` at `precision` (with `scales` for int8).
pub fn encode(cfg: &ModelConfig, precision: Precision, params: &[f32], scales: &[f32]) -> Vec<u8> {
    let src = InputSource::default();
    let mut out = vec![0u8; blob::encoded_len(cfg, precision, &src).unwrap()];
    let n = blob::encode(cfg, precision, &src, params, scales, &mut out).unwrap();
    assert_eq!(n, out.len());
    out
}

/// Int8 input scales calibrated by running the f32 model over `samples` (each M x d).
pub fn calibrate(cfg: &ModelConfig, params: &[f32], samples: &[Vec<f32>]) -> Vec<f32> {
    let bytes = encode(cfg, Precision::F32, params, &[]);
    let model = Regressor::new(&Blob::new_checked(&bytes).unwrap()).unwrap();
    let mut scratch = vec![0.0; cfg.forward_scratch_len()];
    let mut ranges = vec![0.0; cfg.linear_count()];
    for s in samples {
        model
            .forward(s, &mut scratch, &mut InputRanges(&mut ranges))
            .unwrap();
    }
    ranges.iter().map(|&m| quant::scale_for(m)).collect()
}

/// Records every stage's output.
#[derive(Default)]
pub struct StageRecorder(pub Vec<(Stage, Vec<f32>)>);

impl Observer for StageRecorder {
    fn stage(&mut self, stage: Stage, values: &[f32]) {
        self.0.push((stage, values.to_vec()));
    }
}

/// Relative L2 difference `|a - b| / |b|` (b the reference).
pub fn rel_l2(a: &[f32], b: &[f32]) -> f32 {
    let num: f64 = a.iter().zip(b).map(|(x, y)| ((x - y) as f64).powi(2)).sum();
    let den: f64 = b.iter().map(|y| (*y as f64).powi(2)).sum();
    (num.sqrt() / den.sqrt().max(1e-12)) as f32
}

/// The flat parameter vector's tensors, looked up by name.
struct Params<'a> {
    cfg: &'a ModelConfig,
    values: &'a [f32],
}

impl Params<'_> {
    fn len_of(&self, want: TensorId) -> usize {
        let mut n = 0;
        self.cfg
            .for_each_tensor::<()>(|id, spec| {
                if id == want {
                    n = spec.param_len();
                }
                Ok(())
            })
            .unwrap();
        n
    }
    fn get(&self, id: TensorId) -> Vec<f64> {
        let at = self.cfg.param_offset(id).unwrap();
        self.values[at..at + self.len_of(id)]
            .iter()
            .map(|&v| v as f64)
            .collect()
    }
    fn linear(&self, id: TensorId, rows: usize) -> (Vec<f64>, Vec<f64>) {
        let mut w = self.get(id);
        let b = w.split_off(w.len() - rows);
        (w, b)
    }
    fn norm(&self, id: impl Fn(NormPart) -> TensorId) -> (Vec<f64>, Vec<f64>) {
        (self.get(id(NormPart::Gain)), self.get(id(NormPart::Bias)))
    }
}

fn lin(w: &(Vec<f64>, Vec<f64>), x: &[f64]) -> Vec<f64> {
    let (w, b) = w;
    let cols = x.len();
    b.iter()
        .enumerate()
        .map(|(r, &br)| br + (0..cols).map(|c| w[r * cols + c] * x[c]).sum::<f64>())
        .collect()
}

fn ln(x: &[f64], g: &[f64], b: &[f64]) -> Vec<f64> {
    let n = x.len() as f64;
    let mean = x.iter().sum::<f64>() / n;
    let var = x.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n;
    let inv = 1.0 / (var + 1e-5).sqrt();
    x.iter()
        .enumerate()
        .map(|(i, v)| (v - mean) * inv * g[i] + b[i])
        .collect()
}

fn gelu(x: f64) -> f64 {
    0.5 * x * (1.0 + libm::erf(x / std::f64::consts::SQRT_2))
}

/// The regressor written the plain way in f64, straight from the network drawn in
/// parameter layout, with no code shared with the core. Returns the raw head outputs
/// (6, then the region logits) and the pooled global descriptor.
pub fn reference_forward(
    cfg: &ModelConfig,
    params: &[f32],
    tokens: &[f32],
) -> (Vec<f64>, Vec<f64>) {
    let (m, d, l) = (cfg.m(), cfg.d(), cfg.l());
    let (th, ch) = (cfg.token_hidden as usize, cfg.channel_hidden as usize);
    let p = Params {
        cfg,
        values: params,
    };
    let mean = p.get(TensorId::InputMean);
    let std = p.get(TensorId::InputStd);
    let mut x: Vec<Vec<f64>> = (0..m)
        .map(|t| {
            (0..d)
                .map(|c| (tokens[t * d + c] as f64 - mean[c]) / (std[c] + 1e-6))
                .collect()
        })
        .collect();
    for k in 0..cfg.mixer_layers {
        let (g, b) = p.norm(|n| TensorId::TokenNorm(k, n));
        let l1 = p.linear(TensorId::TokenIn(k), th);
        let l2 = p.linear(TensorId::TokenOut(k), m);
        let normed: Vec<Vec<f64>> = x.iter().map(|r| ln(r, &g, &b)).collect();
        for c in 0..d {
            let col: Vec<f64> = (0..m).map(|t| normed[t][c]).collect();
            let h: Vec<f64> = lin(&l1, &col).into_iter().map(gelu).collect();
            let o = lin(&l2, &h);
            for t in 0..m {
                x[t][c] += o[t];
            }
        }
        let (g, b) = p.norm(|n| TensorId::ChannelNorm(k, n));
        let c1 = p.linear(TensorId::ChannelIn(k), ch);
        let c2 = p.linear(TensorId::ChannelOut(k), d);
        for row in x.iter_mut() {
            let h: Vec<f64> = lin(&c1, &ln(row, &g, &b)).into_iter().map(gelu).collect();
            let o = lin(&c2, &h);
            for c in 0..d {
                row[c] += o[c];
            }
        }
    }
    let (g, b) = p.norm(TensorId::AggregateNorm);
    let agg = p.linear(TensorId::Aggregate, l);
    let mut pooled = vec![0.0; l];
    for row in &x {
        for (pv, o) in pooled.iter_mut().zip(lin(&agg, &ln(row, &g, &b))) {
            *pv += o.max(0.0) / m as f64;
        }
    }
    let mut v = pooled.clone();
    for k in 0..cfg.predictor_depth {
        let layer = p.linear(TensorId::Predictor(k), cfg.predictor_width as usize);
        v = lin(&layer, &v).into_iter().map(|a| a.max(0.0)).collect();
    }
    let head = p.linear(TensorId::Head, cfg.head_out());
    let out = lin(&head, &v);
    (out, pooled)
}

/// The pose of raw head outputs, the plain way in f64: the anchor (none without regions)
/// is the region centres weighted by the softmax of the logits and the top region's
/// orientation; translation `(t + c) * scale + mean`, rotation `r * exp(log q)` as
/// `(w, x, y, z)`. Also returns the margin of the largest logit over the next (infinite
/// without regions), so that a test can skip near ties of the orientation.
pub fn reference_pose(
    cfg: &ModelConfig,
    params: &[f32],
    head: &[f64],
) -> ([f64; 3], [f64; 4], f64) {
    let p = Params {
        cfg,
        values: params,
    };
    let (mut anchor, mut margin) = ([0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0], f64::INFINITY);
    if cfg.regions > 0 {
        let logits = &head[HEAD_OUT..];
        let mut order: Vec<usize> = (0..logits.len()).collect();
        order.sort_by(|&a, &b| logits[b].total_cmp(&logits[a]));
        if let [best, second, ..] = order[..] {
            margin = logits[best] - logits[second];
        }
        let poses = p.get(TensorId::RegionPoses);
        let pose = |k: usize| &poses[k * REGION_POSE..(k + 1) * REGION_POSE];
        anchor[3..].copy_from_slice(&pose(order[0])[3..]);
        let w: Vec<f64> = logits
            .iter()
            .map(|z| (z - logits[order[0]]).exp())
            .collect();
        let sum: f64 = w.iter().sum();
        for (i, a) in anchor.iter_mut().take(3).enumerate() {
            *a = (0..w.len()).map(|k| w[k] * pose(k)[i]).sum::<f64>() / sum;
        }
    }
    let (mean, scale) = (
        p.get(TensorId::TranslationMean),
        p.get(TensorId::TranslationScale)[0],
    );
    let t = [0, 1, 2].map(|i| (head[i] + anchor[i]) * scale + mean[i]);
    let u = [head[3], head[4], head[5]];
    let n = (u[0] * u[0] + u[1] * u[1] + u[2] * u[2]).sqrt();
    let s = if n > 0.0 { n.sin() / n } else { 1.0 };
    let e = [n.cos(), u[0] * s, u[1] * s, u[2] * s];
    let a = [anchor[3], anchor[4], anchor[5], anchor[6]];
    let q = [
        a[0] * e[0] - a[1] * e[1] - a[2] * e[2] - a[3] * e[3],
        a[0] * e[1] + a[1] * e[0] + a[2] * e[3] - a[3] * e[2],
        a[0] * e[2] - a[1] * e[3] + a[2] * e[0] + a[3] * e[1],
        a[0] * e[3] + a[1] * e[2] - a[2] * e[1] + a[3] * e[0],
    ];
    let qn = q.iter().map(|v| v * v).sum::<f64>().sqrt();
    (t, q.map(|v| v / qn), margin)
}

/// Small random configs for property tests (fast in debug builds). Every layer has at least 8
/// inputs and widths start at 16: int8's stated bounds
/// assume a layer averages over at least that many inputs.
pub fn small_config(seed: u64) -> ModelConfig {
    let mut rng = StdRng::seed_from_u64(seed);
    ModelConfig {
        points: rng.random_range(16u16..64),
        channels: rng.random_range(8u16..40),
        mixer_layers: rng.random_range(0u8..3),
        token_hidden: rng.random_range(16u16..64),
        channel_hidden: rng.random_range(16u16..40),
        descriptor: rng.random_range(16u16..96),
        predictor_depth: rng.random_range(1u8..4),
        predictor_width: rng.random_range(16u16..96),
        // Half of them classify into regions.
        regions: match rng.random_range(0u16..40) {
            k if k < 20 => 0,
            k => k - 18,
        },
    }
}
