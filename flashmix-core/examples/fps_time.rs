//! Times farthest point sampling on a point file, for side-by-side runs with other
//! implementations (`bench/fps_vs_fpsample.py`).
//!
//! `fps_time <points.f32> <M> <start> <repeats>`: the file is little-endian f32 x, y, z
//! triples. Prints `fps n=<N> m=<M> best_ms=<float>` and the first 8 indices.

use flashmix_core::fps::farthest_point_sample;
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
        farthest_point_sample(&pts, start, &mut out, &mut md).map_err(|e| format!("{e:?}"))?;
        best = best.min(t.elapsed().as_secs_f64() * 1e3);
    }
    println!("fps n={} m={} best_ms={best:.3}", pts.len(), m);
    println!("first {:?}", &out[..m.min(8)]);
    Ok(())
}
