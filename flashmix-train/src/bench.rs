//! Throughput of a full training step, for `flashmix bench train`.

use crate::loss::pose_l1;
use crate::network::Network;
use crate::optim::Adam;
use flashmix_core::model::ModelConfig;
use rand::rngs::SmallRng;
use rand::{Rng, SeedableRng};

/// Samples per second of forward + pose loss + backward + Adam on random data of `cfg`,
/// averaged over `steps` steps after one warm-up step.
pub fn train_step_samples_per_s(cfg: ModelConfig, batch: usize, steps: usize) -> f64 {
    let mut rng = SmallRng::seed_from_u64(1);
    let mut net = Network::new(cfg, 1);
    let x: Vec<f32> = (0..batch * cfg.m() * cfg.d())
        .map(|_| rng.random_range(-1.0..1.0))
        .collect();
    let target: Vec<f32> = (0..batch * 6)
        .map(|_| rng.random_range(-1.0..1.0))
        .collect();
    let mut adam = Adam::new(net.param_count());
    let mut grad = vec![0f32; net.param_count()];
    let mut step = |net: &mut Network| {
        let cache = net.forward(&x, batch, true, 3);
        let (_, d_out) = pose_l1(&cache.out, &target, 50.0);
        grad.iter_mut().for_each(|g| *g = 0.0);
        net.backward(&cache, &d_out, &mut grad);
        adam.step(&mut net.params, &grad, 1e-3);
    };
    step(&mut net);
    let t = std::time::Instant::now();
    for _ in 0..steps.max(1) {
        step(&mut net);
    }
    (batch * steps.max(1)) as f64 / t.elapsed().as_secs_f64()
}
