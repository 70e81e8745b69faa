//! Times farthest point sampling on a point file, for side-by-side runs with other
//! implementations (`bench/fps_vs_fpsample.py`).
//!
//! `fps_time <points.f32> <M> <start> <repeats>`: the file is little-endian f32 x, y, z
//! triples. Prints `fps n=<N> m=<M> best_ms=<float> bucketed_ms=<float>` (the plain loop
//! and the bucketed sampler, best of the repeats) and the first 8 indices, after checking
//! that both samplers picked the same points.

use flashmix_core::fps::{BucketScratch, Node, bucketed_sample, farthest_point_sample, tree_len};
use std::time::Instant;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    if args.len() != 5 {
        return Err("usage: fps_time <points.f32> <M> <start> <repeats>".into());
    }
    let bytes = std::fs::read(&args[1]).map_err(|e| format!("{}: {e}", args[1]))?;
    if bytes.len() % 12 != 0 {
        return Err(format!(
            "{}: {} bytes is not a whole number of xyz f32 triples",
            args[1],
            bytes.len()
        )
        .into());
    }
    let pts: Vec<[f32; 3]> = bytes
        .chunks_exact(12)
        .map(|c| {
            core::array::from_fn(|k| f32::from_le_bytes(c[4 * k..4 * k + 4].try_into().unwrap()))
        })
        .collect();
    let (m, start, reps): (usize, usize, usize) =
        (args[2].parse()?, args[3].parse()?, args[4].parse()?);
    let mut out = vec![0u32; m];
    let mut md = vec![0f32; pts.len()];
    let mut best = f64::INFINITY;
    for _ in 0..reps.max(1) {
        let t = Instant::now();
        farthest_point_sample(&pts, start, &mut out, &mut md).map_err(|e| e.to_string())?;
        best = best.min(t.elapsed().as_secs_f64() * 1e3);
    }
    let n = pts.len();
    let (mut sorted, mut order) = (vec![[0f32; 3]; n], vec![0u64; n]);
    let mut buckets = vec![Node::default(); tree_len(n)];
    let mut out_b = vec![0u32; m];
    let mut best_b = f64::INFINITY;
    for _ in 0..reps.max(1) {
        let t = Instant::now();
        let scratch = BucketScratch {
            points: &mut sorted,
            order: &mut order,
            min_dist: &mut md,
            nodes: &mut buckets,
        };
        bucketed_sample(&pts, start, &mut out_b, scratch).map_err(|e| e.to_string())?;
        best_b = best_b.min(t.elapsed().as_secs_f64() * 1e3);
    }
    if out_b != out {
        return Err("the bucketed sampler picked other points than the plain loop".into());
    }
    println!("fps n={n} m={m} best_ms={best:.3} bucketed_ms={best_b:.3}");
    println!("first {:?}", &out[..m.min(8)]);
    Ok(())
}
