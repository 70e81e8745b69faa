//! The learned backbone's GPU path (feature `wgpu`) against its CPU path. Without a
//! Vulkan adapter the test says so and passes, except under CI (`CI=true`), which
//! installs Mesa's lavapipe and so must find one.
#![cfg(feature = "wgpu")]

use flashmix_host::io::sim::{self, SimConfig, world::World};
use flashmix_host::stages::backbone::learned::gpu::{GpuError, GpuLearned};
use flashmix_host::stages::backbone::{Backbone, Choice, Device, Learned};
use flashmix_host::stages::preprocess::preprocess;

fn gpu(test: &str) -> Option<GpuLearned> {
    match GpuLearned::new(Learned::shipped()) {
        Ok(g) => Some(g),
        Err(e @ GpuError::NoAdapter(_)) => {
            flashmix_tests::data::require(
                test,
                false,
                &format!("a Vulkan adapter ({e})"),
                "apt-get install mesa-vulkan-drivers libvulkan1",
            );
            None
        }
        Err(e) => panic!("{e}"),
    }
}

#[test]
fn gpu_descriptors_equal_the_cpu_ones_within_rounding() {
    let Some(gpu) = gpu("gpu_descriptors_equal_the_cpu_ones_within_rounding") else {
        return;
    };
    eprintln!("adapter: {}", gpu.adapter());
    let cfg = SimConfig::outdoor();
    let world = World::new(cfg.kind, 301);
    let trav = sim::Traversal::nth(&cfg, &world, 0);
    let raw = sim::cast(&cfg, &world, &trav, 5);
    let config = flashmix_host::config::Config::resolve(None).unwrap();
    let (pts, _) = preprocess(&raw, &config.preprocess);
    let queries: Vec<u32> = (0..pts.len() as u32).step_by(3).take(1500).collect();
    let cpu = Learned::shipped();
    let c = cpu.channels();
    assert_eq!(gpu.channels(), c);
    assert_eq!(gpu.config_hash(), cpu.config_hash());
    let (mut a, mut b) = (vec![0f32; queries.len() * c], vec![0f32; queries.len() * c]);
    cpu.describe(&pts, &queries, &mut a);
    gpu.describe(&pts, &queries, &mut b);
    let worst = a
        .iter()
        .zip(&b)
        .map(|(x, y)| (x - y).abs())
        .fold(0f32, f32::max);
    eprintln!("{} points, largest difference {worst:e}", queries.len());
    assert!(worst < 1e-4, "largest difference {worst}");
    // An empty request, and the choice the command line makes.
    assert!(gpu.run(&[], 0).unwrap().is_empty());
    let chosen = Choice::Learned(None).load_on(Device::Gpu).unwrap();
    assert_eq!(chosen.channels(), c);
    assert!(Choice::Geometric.load_on(Device::Gpu).is_err());
}
