//! Buffer-build stages on simulated HDL-32 scans (~47 k points): preprocessing, FPS to
//! 1024, the geometric and the learned backbone on the sampled points, and the whole
//! per-scan pipeline.
//! `cargo bench -p flashmix-host --bench buffer`. End-to-end scans/s (with reading and
//! writing, both cores): `flashmix buffer`, see BENCHMARKS.md.

use criterion::{Criterion, criterion_group, criterion_main};
use flashmix_core::fps::farthest_point_sample;
use flashmix_host::io::sim::{self, SimConfig, world::World};
use flashmix_host::stages::backbone::{Backbone, Geometric};
use flashmix_host::stages::frontend::sample;
use flashmix_host::stages::preprocess::{PreprocessConfig, preprocess};
use std::hint::black_box;

fn bench(c: &mut Criterion) {
    let cfg = SimConfig::outdoor();
    let world = World::new(cfg.kind, cfg.seed);
    let trav = sim::Traversal::nth(&cfg, &world, 0);
    let raw = sim::cast(&cfg, &world, &trav, 40);
    let (pts, _) = preprocess(&raw, &PreprocessConfig::default());
    let bb = Geometric::default();
    let mut g = c.benchmark_group("buffer_stage");
    g.sample_size(20);
    println!(
        "scan: {} points, {} after preprocessing",
        raw.len(),
        pts.len()
    );
    g.bench_function("preprocess", |b| {
        b.iter(|| preprocess(black_box(&raw), &PreprocessConfig::default()))
    });
    let mut idx = vec![0u32; 1024];
    let mut md = vec![0f32; pts.len()];
    g.bench_function("fps_1024_plain", |b| {
        b.iter(|| farthest_point_sample(black_box(&pts), 0, &mut idx, &mut md).unwrap())
    });
    // What a build runs: the bucketed sampler, scratch allocated per scan.
    g.bench_function("fps_1024", |b| {
        b.iter(|| sample(black_box(&pts), 0, 1024).unwrap())
    });
    let mut out = vec![0f32; 1024 * 32];
    // One thread, as in a build (scans run in parallel, not the points of one scan).
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .unwrap();
    g.bench_function("backbone_1024", |b| {
        b.iter(|| pool.install(|| bb.describe(black_box(&pts), &idx, &mut out)))
    });
    // The learned backbone (the shipped weights): the geometric descriptor's work, then
    // the point network on the 16 nearest of each neighbourhood.
    #[cfg(feature = "learned")]
    {
        let learned = flashmix_host::stages::backbone::Learned::shipped();
        let mut out_learned = vec![0f32; 1024 * learned.channels()];
        g.bench_function("learned_backbone_1024", |b| {
            b.iter(|| pool.install(|| learned.describe(black_box(&pts), &idx, &mut out_learned)))
        });
    }
    // The backbone's neighbour search alone: its index (the grid; the kd-tree is built
    // on the first query with equal distances or beyond the grid's rings, so after the
    // first iteration the queries below reuse it), then the 32-NN of each sample.
    g.bench_function("backbone_knn_index", |b| {
        b.iter(|| flashmix_host::stages::backbone::knn::Knn::new(black_box(&pts)))
    });
    let knn = flashmix_host::stages::backbone::knn::Knn::new(&pts);
    let mut found = Vec::new();
    g.bench_function("backbone_knn_1024_queries", |b| {
        b.iter(|| {
            for &q in &idx {
                knn.nearest(black_box(&pts[q as usize]), 32, &mut found);
            }
        })
    });
    g.bench_function("scan_total", |b| {
        b.iter(|| {
            pool.install(|| {
                let (p, _) = preprocess(black_box(&raw), &PreprocessConfig::default());
                let idx = sample(&p, 0, 1024).unwrap();
                bb.describe(&p, &idx, &mut out);
            })
        })
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
