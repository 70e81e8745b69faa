//! The backward pass against central finite differences, and the exported (folded)
//! network against the core's inference.

#![allow(clippy::needless_range_loop)] // perturbs parameter i of several vectors

use flashmix_core::blob;
use flashmix_core::model::{ModelConfig, Precision};
use flashmix_core::pose::Quat;
use flashmix_core::{Blob, Regressor};
use flashmix_train::network::{DataStats, Network};
use rand::rngs::SmallRng;
use rand::{Rng, SeedableRng};

const TINY: ModelConfig = ModelConfig {
    points: 6,
    channels: 4,
    mixer_layers: 2,
    token_hidden: 5,
    channel_hidden: 3,
    descriptor: 8,
    predictor_depth: 2,
    predictor_width: 7,
    regions: 0,
};

/// TINY with a head that also classifies into three regions.
const TINY_REGIONS: ModelConfig = ModelConfig { regions: 3, ..TINY };

/// A smooth scalar of the outputs: `sum(out * r)`, so `d_out = r`.
fn loss(net: &mut Network, x: &[f32], batch: usize, r: &[f32]) -> f64 {
    let c = net.forward(x, batch, true, 7);
    c.out
        .iter()
        .zip(r)
        .map(|(a, b)| (*a as f64) * (*b as f64))
        .sum()
}

fn setup(seed: u64, dropout: f32) -> (Network, Vec<f32>, Vec<f32>, usize) {
    setup_with(TINY, None, 5, seed, seed + 1, dropout)
}

/// A perturbed TINY network (with `projector` if given), a batch of inputs and a head
/// weighting `r`; weights from `net_seed`, data from `data_seed`.
fn setup_with(
    model: ModelConfig,
    projector: Option<(usize, usize)>,
    batch: usize,
    net_seed: u64,
    data_seed: u64,
    dropout: f32,
) -> (Network, Vec<f32>, Vec<f32>, usize) {
    let mut net = Network::with_projector(model, projector, net_seed);
    net.dropout = dropout;
    let mut rng = SmallRng::seed_from_u64(data_seed);
    // Larger-than-init weights so every path carries gradient.
    for v in &mut net.params {
        *v += rng.random_range(-0.4..0.4);
    }
    let x: Vec<f32> = (0..batch * 6 * 4)
        .map(|_| rng.random_range(-2.0..2.0))
        .collect();
    let r: Vec<f32> = (0..batch * model.head_out())
        .map(|_| rng.random_range(-1.0..1.0))
        .collect();
    (net, x, r, batch)
}

#[test]
fn every_tensor_gradient_matches_finite_differences() {
    // For each tensor, the directional derivative along a random direction inside it:
    // (L(p + h v) - L(p - h v)) / 2h against <grad, v>. One check per tensor localises a
    // wrong backward to its layer, and summing over the tensor averages away the f32
    // noise and the ReLU kinks that make single-parameter differences unreliable.
    for (seed, dropout) in [(1u64, 0.0f32), (2, 0.0), (2, 0.3), (5, 0.08)] {
        let (mut net, x, r, batch) = setup(seed, dropout);
        let running = net.running.clone();
        let cache = net.forward(&x, batch, true, 7);
        let mut grad = vec![0.0; net.param_count()];
        net.backward(&cache, &r, &mut grad);
        let what = format!("dropout {dropout}");
        check_tensors(&mut net, &grad, seed + 100, &what, &|net| {
            let l = loss(net, &x, batch, &r);
            net.running = running.clone();
            l
        });
    }
}

/// For each tensor, the directional derivative of `f` along a random unit direction
/// inside it, central differences against `<grad, v>`.
fn check_tensors(
    net: &mut Network,
    grad: &[f32],
    seed: u64,
    what: &str,
    f: &dyn Fn(&mut Network) -> f64,
) {
    let mut rng = SmallRng::seed_from_u64(seed);
    let tensors = net.tensors();
    assert_eq!(
        tensors.iter().map(|t| t.1.len()).sum::<usize>(),
        net.param_count()
    );
    for (name, range) in tensors {
        let dir: Vec<f32> = range
            .clone()
            .map(|_| rng.random_range(-1.0f32..1.0))
            .collect();
        let norm = dir.iter().map(|v| v * v).sum::<f32>().sqrt();
        let dir: Vec<f32> = dir.iter().map(|v| v / norm).collect();
        let analytic: f64 = range
            .clone()
            .zip(&dir)
            .map(|(i, v)| grad[i] as f64 * *v as f64)
            .sum();
        let orig = net.params[range.clone()].to_vec();
        let h = 3e-3f32;
        let mut at = |s: f32| {
            for ((p, o), v) in net.params[range.clone()].iter_mut().zip(&orig).zip(&dir) {
                *p = o + s * v;
            }
            f(net)
        };
        let fd = (at(h) - at(-h)) / (2.0 * h as f64);
        net.params[range.clone()].copy_from_slice(&orig);
        // Relative, with an absolute floor at the f32 noise of the difference (~1e-3).
        let err = (fd - analytic).abs() / (fd.abs().max(analytic.abs()) + 5e-2);
        assert!(
            err < 3e-2,
            "{name} ({what}): backward {analytic:.6} vs finite difference {fd:.6}"
        );
    }
}

#[test]
fn projector_and_regulariser_gradients_reach_every_tensor() {
    // Pose-like term plus each regulariser on the projector's output, through
    // backward_with: the projector's tensors, the SigLIP scalars and everything upstream
    // of the global descriptor.
    use flashmix_train::regularise::Regulariser;
    let labels = [0u32, 1, 0, 1, 2, 2, 0];
    let batch = labels.len();
    for reg in [
        Regulariser::Triplet { margin: 0.3 },
        Regulariser::BarlowTwins {
            off_diagonal: 0.005,
        },
        Regulariser::NtXent { temperature: 0.5 },
        Regulariser::SigLip,
    ] {
        let (mut net, x, r, _) = setup_with(TINY, Some((6, 5)), batch, 3, 4, 0.0);
        let sc = net.siglip_scalars().unwrap();
        let weight = 0.7f32;
        let total = |net: &mut Network| -> f64 {
            let c = net.forward(&x, batch, true, 7);
            let scalars = [net.params[sc], net.params[sc + 1]];
            let pose: f64 = c.out.iter().zip(&r).map(|(a, b)| (a * b) as f64).sum();
            pose + (weight * reg.loss(&c.projection, 5, &labels, scalars).loss) as f64
        };
        let running = net.running.clone();
        let c = net.forward(&x, batch, true, 7);
        let scalars = [net.params[sc], net.params[sc + 1]];
        let rl = reg.loss(&c.projection, 5, &labels, scalars);
        let d_proj: Vec<f32> = rl.d_embed.iter().map(|g| g * weight).collect();
        let mut grad = vec![0.0; net.param_count()];
        net.backward_with(&c, &r, Some(&d_proj), &mut grad);
        grad[sc] += weight * rl.d_scalars[0];
        grad[sc + 1] += weight * rl.d_scalars[1];
        assert!(rl.loss > 0.0, "{reg:?} has no positives in the batch");
        check_tensors(&mut net, &grad, 9, &format!("{reg:?}"), &|net| {
            let l = total(net);
            net.running = running.clone();
            l
        });
    }
}

#[test]
fn single_parameter_gradients_without_dropout() {
    // Per parameter, where no dropout noise enlarges the loss: all within 4 %, nearly all
    // within 2 % (a difference straddling a ReLU kink explains the rest).
    let (mut net, x, r, batch) = setup(1, 0.0);
    let running = net.running.clone();
    let cache = net.forward(&x, batch, true, 7);
    let mut grad = vec![0.0; net.param_count()];
    net.backward(&cache, &r, &mut grad);
    let h = 2e-3f32;
    let mut loose = 0;
    for i in 0..net.param_count() {
        let orig = net.params[i];
        net.params[i] = orig + h;
        let lp = loss(&mut net, &x, batch, &r);
        net.params[i] = orig - h;
        let lm = loss(&mut net, &x, batch, &r);
        net.params[i] = orig;
        net.running = running.clone();
        let fd = (lp - lm) / (2.0 * h as f64);
        let g = grad[i] as f64;
        let err = (fd - g).abs() / (fd.abs().max(g.abs()) + 5e-2);
        assert!(
            err < 4e-2,
            "param {i}: backward {g:.6} vs finite difference {fd:.6}"
        );
        loose += (err > 2e-2) as usize;
    }
    assert!(
        loose * 100 <= net.param_count(),
        "{loose} parameters off by more than 2 %"
    );
}

#[test]
fn input_gradient_flows_through_every_layer() {
    // A zero head would hide everything upstream; the check above would then pass
    // trivially. Make sure gradients reach the first Mixer layer.
    let (mut net, x, r, batch) = setup(3, 0.0);
    let cache = net.forward(&x, batch, true, 7);
    let mut grad = vec![0.0; net.param_count()];
    net.backward(&cache, &r, &mut grad);
    let first_token_weights = &grad[8..8 + 5 * 6];
    assert!(
        first_token_weights.iter().any(|g| g.abs() > 1e-4),
        "{first_token_weights:?}"
    );
}

#[test]
fn exported_network_equals_core_inference() {
    let (mut net, x, _, batch) = setup_with(TINY_REGIONS, None, 8, 4, 5, 0.2);
    // Region logits that vary from scan to scan: larger logit weights, no logit bias.
    let named = net.tensors();
    let range = |n: &str| named.iter().find(|t| t.0 == n).unwrap().1.clone();
    let (w, b) = (range("head.weight"), range("head.bias"));
    let cols = w.len() / TINY_REGIONS.head_out();
    for (i, v) in net.params[w.start + 6 * cols..w.end].iter_mut().enumerate() {
        *v = 3.0 * ((i as f32) * 1.7).sin();
    }
    net.params[b.start + 6..b.end].fill(0.0);
    // Train-mode passes move the running statistics away from their initial values.
    for s in 0..5 {
        net.forward(&x, batch, true, s);
    }
    let eval = net.forward(&x, batch, false, 0);
    let mean = [0.0f32; 4];
    let std = [1.0f32 - 1e-6; 4]; // (x - 0) / (std + 1e-6) = x: tokens are already standardised
    let t_mean = [10.0, -5.0, 2.0];
    let h = std::f64::consts::FRAC_1_SQRT_2;
    let anchors = [
        [1.0, 2.0, 3.0, 1.0, 0.0, 0.0, 0.0],
        [-4.0, 0.0, 1.0, h, 0.0, 0.0, h],
        [0.0, 5.0, -2.0, h, h, 0.0, 0.0],
    ];
    // A trainer's translation factor f (targets (t - mean) * f) is exported as the scale
    // 1 / f; the exporter divides the anchors by the scale, so in metres they stay put.
    for scale in [1.0f32, 0.2] {
        let params = net.export_params(&DataStats {
            input_mean: &mean,
            input_std: &std,
            translation_mean: t_mean,
            translation_scale: scale,
            region_poses: &anchors,
        });
        assert_eq!(params.len(), TINY_REGIONS.param_count());
        let src = Default::default();
        let cfg = TINY_REGIONS;
        let mut bytes = vec![0u8; blob::encoded_len(&cfg, Precision::F32, &src).unwrap()];
        blob::encode(&cfg, Precision::F32, &src, &params, &[], &mut bytes).unwrap();
        let b = Blob::new_checked(&bytes).unwrap();
        let core = Regressor::new(&b).unwrap();
        let mut scratch = vec![0.0; cfg.forward_scratch_len()];
        let mut regions = std::collections::HashSet::new();
        for s in 0..batch {
            let est = core
                .forward(&x[s * 24..(s + 1) * 24], &mut scratch, &mut ())
                .unwrap();
            let o = &eval.out[s * 9..(s + 1) * 9];
            // The region of the largest logit; the centres weighted by the softmax of the
            // logits added to the translation, the top region's orientation composed with the
            // rotation.
            let region = (0..3)
                .max_by(|&a, &b| o[6 + a].total_cmp(&o[6 + b]))
                .unwrap();
            assert_eq!(est.region, Some(region as u16));
            regions.insert(region);
            let w: Vec<f64> = (0..3)
                .map(|j| ((o[6 + j] - o[6 + region]) as f64).exp())
                .collect();
            let centre = |k: usize| {
                (0..3).map(|j| w[j] * anchors[j][k]).sum::<f64>() / w.iter().sum::<f64>()
            };
            let a = anchors[region].map(|v| v as f32);
            for k in 0..3 {
                let want = o[k] * scale + centre(k) as f32 + t_mean[k];
                assert!(
                    (est.pose.translation[k] - want).abs() < 1e-4,
                    "{:?} vs {want}",
                    est.pose.translation
                );
                assert!((est.log_q[k] - o[3 + k]).abs() < 1e-4);
            }
            let anchor = Quat::new(a[3], a[4], a[5], a[6]);
            let want = anchor.mul(&Quat::exp([o[3], o[4], o[5]]));
            assert!(est.pose.rotation.angle_deg(&want) < 1e-2);
        }
        // More than one region is chosen, so the anchors are told apart.
        assert!(regions.len() > 1, "{regions:?}");
    }
}
