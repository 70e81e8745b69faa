//! Training steps give the same parameters, bit for bit, on any number of threads: with
//! every product, LayerNorm, GELU and Adam update split across a pool of four, and with
//! all of it on one thread.

use flashmix_core::model::ModelConfig;
use flashmix_train::loss::pose_l1;
use flashmix_train::network::Network;
use flashmix_train::optim::Adam;
use flashmix_train::regularise::Regulariser;
use rand::rngs::SmallRng;
use rand::{Rng, SeedableRng};

/// The paper's network with one Mixer layer over 128 points: large enough that the
/// whole-batch products (channel mixing, predictor, projector) are split across threads.
const SHAPE: ModelConfig = ModelConfig {
    points: 128,
    token_hidden: 128,
    ..ModelConfig::PAPER
};

/// Three steps of pose L1 plus Barlow Twins, then the parameters, the BatchNorm running
/// statistics and Adam's moments as bits.
fn three_steps() -> Vec<u32> {
    let batch = 64;
    let mut rng = SmallRng::seed_from_u64(1);
    let mut net = Network::with_projector(SHAPE, Some((2048, 2048)), 1);
    let x: Vec<f32> = (0..batch * SHAPE.m() * SHAPE.d())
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
    for step in 0..3 {
        let cache = net.forward(&x, batch, true, step);
        let (_, d_out) = pose_l1(&cache.out, &target, SHAPE.head_out(), 50.0);
        let r = reg.loss(&cache.projection, 2048, &labels, [0.0; 2]);
        let d_proj: Vec<f32> = r.d_embed.iter().map(|g| g * 1e-4).collect();
        grad.iter_mut().for_each(|g| *g = 0.0);
        net.backward_with(&cache, &d_out, Some(&d_proj), &mut grad);
        adam.step(&mut net.params, &grad, 1e-3);
    }
    let (m, v, _) = adam.state();
    let running = net.running.iter().flatten();
    let all = net.params.iter().chain(running).chain(m).chain(v);
    all.map(|v| v.to_bits()).collect()
}

#[test]
fn training_steps_do_not_depend_on_the_thread_count() {
    // This file's only test, so the global pool is this one.
    rayon::ThreadPoolBuilder::new()
        .num_threads(4)
        .build_global()
        .expect("the global pool is built once");
    let four = three_steps();
    let one = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .expect("a one-thread pool")
        .install(three_steps);
    assert_eq!(four.len(), one.len());
    let differ = four.iter().zip(&one).filter(|(a, b)| a != b).count();
    assert_eq!(differ, 0, "{differ} of {} values differ", four.len());
}
