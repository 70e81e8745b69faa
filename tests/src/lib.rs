//! Shared helpers for the cross-crate tests: random models in the flat parameter layout
//! of [`ModelConfig::for_each_tensor`], blob building and calibration through the public
//! core API, an independent naive f64 implementation of the regressor to check the core
//! against, and stage recorders.

use flashmix_core::blob;
use flashmix_core::infer::{InputRanges, Observer, Stage};
use flashmix_core::model::{ModelConfig, Precision, TensorSpec};
use flashmix_core::{Blob, Regressor, quant};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

/// What a random tensor is for, so its initialisation keeps activations O(1).
fn tensor_roles(cfg: &ModelConfig) -> Vec<TensorSpec> {
    let mut v = Vec::new();
    cfg.for_each_tensor::<()>(|t| {
        v.push(t);
        Ok(())
    })
    .unwrap();
    v
}

/// A random model: LayerNorm gains near 1, linears uniform with variance `gain / cols`
/// (2 for the ReLU predictor, 1 elsewhere), biases small, standardisation statistics and
/// the translation offset arbitrary.
pub fn random_params(cfg: &ModelConfig, seed: u64) -> Vec<f32> {
    let mut rng = StdRng::seed_from_u64(seed);
    let specs = tensor_roles(cfg);
    let n_linear = cfg.linear_count();
    let predictor = (n_linear - 1 - cfg.predictor_depth as usize)..(n_linear - 1);
    let (mut vectors, mut linears) = (0usize, 0usize);
    let n_vectors = specs.len() - n_linear;
    let mut out = Vec::with_capacity(cfg.param_count());
    for t in &specs {
        match *t {
            TensorSpec::Vector { len } => {
                // Pairs (input mean, std), (gamma, beta)...; then translation mean, scale.
                let range = match (vectors, vectors % 2) {
                    (v, _) if v == n_vectors - 2 => -3.0f32..3.0,
                    (v, _) if v == n_vectors - 1 => 0.5..2.0,
                    (0, _) => -1.0..3.0,
                    (1, _) => 0.5..2.0,
                    (_, 0) => 0.8..1.2,
                    _ => -0.1..0.1,
                };
                out.extend((0..len).map(|_| rng.random_range(range.clone())));
                vectors += 1;
            }
            TensorSpec::Linear { rows, cols } => {
                let gain = if predictor.contains(&linears) {
                    2.0
                } else {
                    1.0
                };
                let a = (3.0 * gain / cols as f32).sqrt();
                out.extend((0..rows * cols).map(|_| rng.random_range(-a..a)));
                out.extend((0..rows).map(|_| rng.random_range(-0.05f32..0.05)));
                linears += 1;
            }
        }
    }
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
    let mut out = vec![0u8; blob::encoded_len(cfg, precision).unwrap()];
    let n = blob::encode(cfg, precision, params, scales, &mut out).unwrap();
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

/// Walks the flat parameter vector in storage order.
struct Params<'a>(&'a [f32]);

impl<'a> Params<'a> {
    fn take(&mut self, n: usize) -> Vec<f64> {
        let (a, b) = self.0.split_at(n);
        self.0 = b;
        a.iter().map(|&v| v as f64).collect()
    }
    fn linear(&mut self, rows: usize, cols: usize) -> (Vec<f64>, Vec<f64>) {
        (self.take(rows * cols), self.take(rows))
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

/// The regressor written the plain way in f64, straight from DESIGN.md and the flat
/// parameter layout, with no code shared with the core. Returns the 6 raw head outputs
/// and the pooled global descriptor.
pub fn reference_forward(
    cfg: &ModelConfig,
    params: &[f32],
    tokens: &[f32],
) -> (Vec<f64>, Vec<f64>) {
    let (m, d, l) = (cfg.m(), cfg.d(), cfg.l());
    let (th, ch) = (cfg.token_hidden as usize, cfg.channel_hidden as usize);
    let mut p = Params(params);
    let mean = p.take(d);
    let std = p.take(d);
    let mut x: Vec<Vec<f64>> = (0..m)
        .map(|t| {
            (0..d)
                .map(|c| (tokens[t * d + c] as f64 - mean[c]) / (std[c] + 1e-6))
                .collect()
        })
        .collect();
    for _ in 0..cfg.mixer_layers {
        let (g, b) = (p.take(d), p.take(d));
        let l1 = p.linear(th, m);
        let l2 = p.linear(m, th);
        let normed: Vec<Vec<f64>> = x.iter().map(|r| ln(r, &g, &b)).collect();
        for c in 0..d {
            let col: Vec<f64> = (0..m).map(|t| normed[t][c]).collect();
            let h: Vec<f64> = lin(&l1, &col).into_iter().map(gelu).collect();
            let o = lin(&l2, &h);
            for t in 0..m {
                x[t][c] += o[t];
            }
        }
        let (g, b) = (p.take(d), p.take(d));
        let c1 = p.linear(ch, d);
        let c2 = p.linear(d, ch);
        for row in x.iter_mut() {
            let h: Vec<f64> = lin(&c1, &ln(row, &g, &b)).into_iter().map(gelu).collect();
            let o = lin(&c2, &h);
            for c in 0..d {
                row[c] += o[c];
            }
        }
    }
    let (g, b) = (p.take(d), p.take(d));
    let agg = p.linear(l, d);
    let mut pooled = vec![0.0; l];
    for row in &x {
        for (pv, o) in pooled.iter_mut().zip(lin(&agg, &ln(row, &g, &b))) {
            *pv += o.max(0.0) / m as f64;
        }
    }
    let mut v = pooled.clone();
    for _ in 0..cfg.predictor_depth {
        let layer = p.linear(cfg.predictor_width as usize, v.len());
        v = lin(&layer, &v).into_iter().map(|a| a.max(0.0)).collect();
    }
    let head = p.linear(6, v.len());
    let out = lin(&head, &v);
    let _t_mean = p.take(3);
    let _t_scale = p.take(1);
    assert!(p.0.is_empty());
    (out, pooled)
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
    }
}
