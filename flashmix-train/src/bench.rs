//! Throughput of a full training step, for `flashmix bench train`.

use crate::loss::pose_l1;
use crate::network::Network;
use crate::optim::Adam;
use crate::regularise::Regulariser;
use flashmix_core::model::ModelConfig;
use rand::rngs::SmallRng;
use rand::{Rng, SeedableRng};
use rayon::prelude::*;

/// The benchmark's training step on random data of one shape: the network with the
/// reference's projector (2048, 2048), pose L1 plus the Barlow Twins regulariser
/// (consecutive scans paired as positives, weight 1e-4 as on vReLoc), backward, Adam.
pub struct RandomStep {
    /// The network being trained.
    pub net: Network,
    /// Its optimiser.
    pub adam: Adam,
    batch: usize,
    x: Vec<f32>,
    target: Vec<f32>,
    labels: Vec<u32>,
    grad: Vec<f32>,
}

impl RandomStep {
    /// A fresh network of `cfg` and a batch of `batch` random samples (seed 1).
    pub fn new(cfg: ModelConfig, batch: usize) -> RandomStep {
        let mut rng = SmallRng::seed_from_u64(1);
        let net = Network::with_projector(cfg, Some((2048, 2048)), 1);
        let x = (0..batch * cfg.m() * cfg.d())
            .map(|_| rng.random_range(-1.0..1.0))
            .collect();
        let target = (0..batch * 6)
            .map(|_| rng.random_range(-1.0..1.0))
            .collect();
        RandomStep {
            adam: Adam::new(net.param_count()),
            grad: vec![0f32; net.param_count()],
            net,
            batch,
            x,
            target,
            labels: (0..batch as u32).map(|i| i / 2).collect(),
        }
    }

    /// One step: forward (dropout masks from `seed`), losses, backward, Adam.
    pub fn step(&mut self, seed: u64) {
        let reg = Regulariser::BarlowTwins {
            off_diagonal: 0.005,
        };
        let net = &mut self.net;
        let cache = net.forward(&self.x, self.batch, true, seed);
        let (_, d_out) = pose_l1(&cache.out, &self.target, net.config.head_out(), 50.0);
        let r = reg.loss(&cache.projection, 2048, &self.labels, [0.0; 2]);
        let d_proj: Vec<f32> = r.d_embed.iter().map(|g| g * 1e-4).collect();
        self.grad.par_iter_mut().for_each(|g| *g = 0.0);
        net.backward_with(&cache, &d_out, Some(&d_proj), &mut self.grad);
        self.adam.step(&mut net.params, &self.grad, 1e-3);
    }
}

/// Samples per second of [`RandomStep`] on `cfg`, averaged over `steps` steps after one
/// warm-up step.
pub fn train_step_samples_per_s(cfg: ModelConfig, batch: usize, steps: usize) -> f64 {
    let mut work = RandomStep::new(cfg, batch);
    work.step(3);
    let t = std::time::Instant::now();
    for _ in 0..steps.max(1) {
        work.step(3);
    }
    (batch * steps.max(1)) as f64 / t.elapsed().as_secs_f64()
}
