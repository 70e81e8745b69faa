//! Farthest point sampling: 1024 of 30 k points, 4096 of 50 k points and a voxelised
//! scan's 1024 of 4 186, f32 and fixed point, the plain loop and the bucketed sampler;
//! and eight starts of 128 of a scan's 4 700 voxels (the localiser's default), a tree a
//! start against one tree for all ([`BucketTree`]).
//! `cargo bench -p flashmix-core --bench fps`; `bench/fps_vs_fpsample.py` runs the same
//! sizes against the `fpsample` Python package in one go.

use criterion::measurement::WallTime;
use criterion::{BenchmarkGroup, Criterion, criterion_group, criterion_main};
use flashmix_core::fps::{
    Bounded, BucketScratch, BucketTree, Fixed3, Node, bucketed_sample, farthest_point_sample,
    quantize_points, tree_len,
};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use std::hint::black_box;

/// A LiDAR-like cloud: points on a disc of 60 m radius, z within +-3 m.
fn cloud(n: usize) -> Vec<[f32; 3]> {
    let mut rng = StdRng::seed_from_u64(1);
    (0..n)
        .map(|_| {
            let (r, a): (f32, f32) = (
                rng.random_range(1.0..60.0),
                rng.random_range(0.0..std::f32::consts::TAU),
            );
            [r * a.cos(), r * a.sin(), rng.random_range(-3.0..3.0)]
        })
        .collect()
}

/// The bucketed sampler's buffers for `n` points, allocated once and lent to each run.
struct Buffers<P: Bounded> {
    points: Vec<P>,
    order: Vec<u64>,
    min_dist: Vec<P::Dist>,
    nodes: Vec<Node<P>>,
}

impl<P: Bounded> Buffers<P> {
    fn new(n: usize) -> Self {
        Buffers {
            points: vec![P::default(); n],
            order: vec![0; n],
            min_dist: vec![P::FAR; n],
            nodes: vec![Node::default(); tree_len(n)],
        }
    }

    fn scratch(&mut self) -> BucketScratch<'_, P> {
        BucketScratch {
            points: &mut self.points,
            order: &mut self.order,
            min_dist: &mut self.min_dist,
            nodes: &mut self.nodes,
        }
    }
}

/// The bucketed sampler picking `m` of `pts`, its scratch allocated once.
fn bench_bucketed<P: Bounded>(
    g: &mut BenchmarkGroup<'_, WallTime>,
    name: &str,
    pts: &[P],
    m: usize,
) {
    let mut buffers = Buffers::new(pts.len());
    let mut out = vec![0u32; m];
    g.bench_function(name, |b| {
        b.iter(|| bucketed_sample(black_box(pts), 0, &mut out, buffers.scratch()).unwrap())
    });
}

fn bench(c: &mut Criterion) {
    let mut g = c.benchmark_group("fps");
    g.sample_size(10);
    for (n, m) in [(30_000usize, 1024usize), (50_000, 4096), (4_186, 1024)] {
        let pts = cloud(n);
        let mut out = vec![0u32; m];
        let mut md = vec![0f32; n];
        g.bench_function(format!("f32/{m}_of_{n}"), |b| {
            b.iter(|| farthest_point_sample(black_box(&pts), 0, &mut out, &mut md).unwrap())
        });
        let mut q = vec![Fixed3::default(); n];
        quantize_points(&pts, 0.01, &mut q).unwrap();
        let mut mdq = vec![0i32; n];
        g.bench_function(format!("fixed/{m}_of_{n}"), |b| {
            b.iter(|| farthest_point_sample(black_box(&q), 0, &mut out, &mut mdq).unwrap())
        });
        bench_bucketed(&mut g, &format!("f32-bucketed/{m}_of_{n}"), &pts, m);
        bench_bucketed(&mut g, &format!("fixed-bucketed/{m}_of_{n}"), &q, m);
    }
    g.finish();
    bench_starts(c);
}

/// Eight starts spread over one scan: a tree built for each, and one tree sampled eight
/// times (the same picks).
fn bench_starts(c: &mut Criterion) {
    let mut g = c.benchmark_group("fps-starts");
    g.sample_size(20);
    let (n, m, k) = (4_700usize, 128usize, 8usize);
    let pts = cloud(n);
    let starts: Vec<usize> = (0..k).map(|j| j * n / k).collect();
    let mut buffers = Buffers::new(n);
    let mut out = vec![0u32; m];
    g.bench_function(format!("tree-a-start/{k}x{m}_of_{n}"), |b| {
        b.iter(|| {
            for &start in &starts {
                bucketed_sample(black_box(&pts), start, &mut out, buffers.scratch()).unwrap();
            }
        })
    });
    g.bench_function(format!("one-tree/{k}x{m}_of_{n}"), |b| {
        b.iter(|| {
            let mut tree = BucketTree::build(black_box(&pts), buffers.scratch()).unwrap();
            for &start in &starts {
                tree.sample(start, &mut out).unwrap();
            }
        })
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
