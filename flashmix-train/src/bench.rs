//! Throughput of a full training step, for `flashmix bench train`.

use crate::loss::pose_l1;
use crate::network::Network;
use crate::optim::Adam;
use crate::regularise::Regulariser;
use flashmix_core::model::ModelConfig;
use rand::rngs::SmallRng;
use rand::{Rng, SeedableRng};

/// Samples per second of a full step on random data of `cfg`: forward with the
/// reference's projector (2048, 2048), pose L1 plus the Barlow Twins regulariser
/// (consecutive scans paired as positives, weight 1e-4 as on vReLoc), backward, Adam;
/// averaged over `steps` steps after one warm-up step.
pub fn train_step_samples_per_s(cfg: ModelConfig, batch: usize, steps: usize) -> f64 {
    let mut rng = SmallRng::seed_from_u64(1);
    let mut net = Network::with_projector(cfg, Some((2048, 2048)), 1);
    let x: Vec<f32> = (0..batch * cfg.m() * cfg.d())
        .map(|_| rng.random_range(-1.0..1.0))
        .collect();
    let target: Vec<f32> = (0..batch * 6)
        .map(|_| rng.random_range(-1.0..1.0))
        .collect();
    let labels: Vec<u32> = (0..batch as u32).map(|i| i / 2).collect();
    let reg = Regulariser::BarlowTwins {
        off_diagonal: 0.005,
    };
    let mut adam = Adam::new(net.param_count());
    let mut grad = vec![0f32; net.param_count()];
    let mut step = |net: &mut Network| {
        let cache = net.forward(&x, batch, true, 3);
        let (_, d_out) = pose_l1(&cache.out, &target, cfg.head_out(), 50.0);
        let r = reg.loss(&cache.projection, 2048, &labels, [0.0; 2]);
        let d_proj: Vec<f32> = r.d_embed.iter().map(|g| g * 1e-4).collect();
        grad.iter_mut().for_each(|g| *g = 0.0);
        net.backward_with(&cache, &d_out, Some(&d_proj), &mut grad);
        adam.step(&mut net.params, &grad, 1e-3);
    };
    step(&mut net);
    let t = std::time::Instant::now();
    for _ in 0..steps.max(1) {
        step(&mut net);
    }
    (batch * steps.max(1)) as f64 / t.elapsed().as_secs_f64()
}
