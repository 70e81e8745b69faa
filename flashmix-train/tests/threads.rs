//! Training steps give the same parameters, bit for bit, on any number of threads: with
//! every product, LayerNorm, GELU and Adam update split across a pool of four, and with
//! all of it on one thread.

use flashmix_core::model::ModelConfig;
use flashmix_train::bench::RandomStep;

/// The paper's network with one Mixer layer over 128 points: large enough that the
/// whole-batch products (channel mixing, predictor, projector) are split across threads.
const SHAPE: ModelConfig = ModelConfig {
    points: 128,
    token_hidden: 128,
    ..ModelConfig::PAPER
};

/// Three steps of the benchmark's training step (pose L1 plus Barlow Twins) on 64 random
/// samples, then the parameters, the BatchNorm running statistics and Adam's moments as
/// bits.
fn three_steps() -> Vec<u32> {
    let mut work = RandomStep::new(SHAPE, 64);
    for step in 0..3 {
        work.step(step);
    }
    let (m, v, _) = work.adam.state();
    let running = work.net.running.iter().flatten();
    let all = work.net.params.iter().chain(running).chain(m).chain(v);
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
