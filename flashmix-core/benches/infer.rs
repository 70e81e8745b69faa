//! One localisation's forward pass (M x d descriptors in, pose out) for both presets in
//! f32, f16 and int8, on one core. `cargo bench -p flashmix-core --bench infer`.

use criterion::{Criterion, criterion_group, criterion_main};
use flashmix_core::blob;
use flashmix_core::model::{ModelConfig, Precision, TensorId};
use flashmix_core::{Blob, Regressor};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use std::hint::black_box;

fn bench(c: &mut Criterion) {
    let mut g = c.benchmark_group("infer");
    g.sample_size(20);
    for (name, cfg) in [
        ("paper", ModelConfig::PAPER),
        ("compact", ModelConfig::COMPACT),
    ] {
        let mut rng = StdRng::seed_from_u64(2);
        let mut params: Vec<f32> = (0..cfg.param_count())
            .map(|_| rng.random_range(-0.05..0.05))
            .collect();
        // Standard deviations and the translation scale must be positive.
        let std = cfg.param_offset(TensorId::InputStd).unwrap();
        params[std..std + cfg.d()].fill(1.0);
        params[cfg.param_offset(TensorId::TranslationScale).unwrap()] = 1.0;
        let tokens: Vec<f32> = (0..cfg.m() * cfg.d())
            .map(|_| rng.random_range(0.0..3.0))
            .collect();
        let scales = vec![0.0; cfg.linear_count()];
        let mut scratch = vec![0.0; cfg.forward_scratch_len()];
        for p in [Precision::F32, Precision::F16, Precision::Int8] {
            let mut bytes = vec![0u8; blob::encoded_len(&cfg, p, &Default::default()).unwrap()];
            blob::encode(&cfg, p, &Default::default(), &params, &scales, &mut bytes).unwrap();
            let b = Blob::new_checked(&bytes).unwrap();
            let r = Regressor::new(&b).unwrap();
            g.bench_function(format!("{name}/{p:?}"), |bch| {
                bch.iter(|| {
                    r.forward(black_box(&tokens), &mut scratch, &mut ())
                        .unwrap()
                })
            });
        }
    }
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
