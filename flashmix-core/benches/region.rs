//! The region head's decoding of one scan's logits: the anchor and the position's
//! certainty (`decode`), and the rotation's (`angular_spread`), for the demo preset's 512
//! regions, on one core. `cargo bench -p flashmix-core --bench region`.

use criterion::{Criterion, criterion_group, criterion_main};
use flashmix_core::pose::Quat;
use flashmix_core::region::{angular_spread, decode};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use std::hint::black_box;

const REGIONS: usize = 512;

fn bench(c: &mut Criterion) {
    let mut rng = StdRng::seed_from_u64(3);
    let logits: Vec<f32> = (0..REGIONS).map(|_| rng.random_range(-8.0..8.0)).collect();
    let centres: Vec<[f32; 3]> = (0..REGIONS)
        .map(|_| {
            [
                rng.random_range(-300.0..300.0),
                rng.random_range(-300.0..300.0),
                0.0,
            ]
        })
        .collect();
    let orientations: Vec<Quat> = (0..REGIONS)
        .map(|_| {
            let yaw: f32 = rng.random_range(-3.1..3.1);
            Quat::new((0.5 * yaw).cos(), 0.0, 0.0, (0.5 * yaw).sin())
        })
        .collect();
    let mut g = c.benchmark_group("region");
    g.bench_function("decode/512", |b| {
        b.iter(|| decode(black_box(&logits), |k| centres[k]))
    });
    g.bench_function("angular_spread/512", |b| {
        b.iter(|| angular_spread(black_box(&logits), |k| orientations[k]))
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
