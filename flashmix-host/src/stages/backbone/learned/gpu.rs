//! The learned backbone's network on a GPU (feature `wgpu`, `--device gpu`): a WGSL
//! compute shader, one invocation per point, through wgpu's Vulkan backend. The
//! neighbour search and the geometric descriptor, its inputs, stay on the CPU; the
//! descriptors equal the CPU path's within float rounding (`tests/gpu.rs`: 1e-4). Without
//! a GPU, Mesa's lavapipe (`mesa-vulkan-drivers`) runs it on the CPU, which is how CI
//! tests it.

use super::Learned;
use super::net::Shape;
use crate::stages::backbone::Backbone;
use std::sync::mpsc;
use wgpu::util::DeviceExt;

/// Points per workgroup.
const WORKGROUP: u32 = 64;

/// Why the GPU path cannot run.
#[derive(Debug, thiserror::Error)]
pub enum GpuError {
    /// No Vulkan adapter.
    #[error(
        "no GPU adapter was found ({0}); install the GPU's Vulkan driver, or Mesa's lavapipe (mesa-vulkan-drivers) to run on the CPU"
    )]
    NoAdapter(String),
    /// The adapter refused a device, or a run failed.
    #[error("the GPU failed: {0}")]
    Device(String),
}

/// The learned backbone with its network on a GPU.
pub struct GpuLearned {
    cpu: Learned,
    device: wgpu::Device,
    queue: wgpu::Queue,
    pipeline: wgpu::ComputePipeline,
    weights: wgpu::Buffer,
    adapter: String,
}

impl std::fmt::Debug for GpuLearned {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("GpuLearned")
            .field("adapter", &self.adapter)
            .finish()
    }
}

/// The shader for `s`: the network of [`super::net`], its sizes as constants.
fn shader(s: &Shape) -> String {
    format!(
        "const K: u32 = {k}u;\nconst G: u32 = {g}u;\nconst H1: u32 = {h1}u;\nconst H2: u32 = {h2}u;\nconst H3: u32 = {h3}u;\nconst D: u32 = {d}u;\n{body}",
        k = s.k,
        g = s.g,
        h1 = s.h1,
        h2 = s.h2,
        h3 = s.h3,
        d = s.d,
        body = include_str!("gpu.wgsl")
    )
}

impl GpuLearned {
    /// Uploads `cpu`'s network to the first GPU adapter wgpu finds.
    pub fn new(cpu: Learned) -> Result<GpuLearned, GpuError> {
        let instance = wgpu::Instance::new(&wgpu::InstanceDescriptor {
            backends: wgpu::Backends::VULKAN,
            ..Default::default()
        });
        let adapter = pollster::block_on(instance.request_adapter(&wgpu::RequestAdapterOptions {
            power_preference: wgpu::PowerPreference::HighPerformance,
            force_fallback_adapter: false,
            compatible_surface: None,
        }))
        .map_err(|e| GpuError::NoAdapter(e.to_string()))?;
        let info = adapter.get_info();
        let (device, queue) = pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor {
            label: Some("flashmix learned backbone"),
            required_features: wgpu::Features::empty(),
            required_limits: wgpu::Limits::downlevel_defaults(),
            memory_hints: wgpu::MemoryHints::Performance,
            trace: wgpu::Trace::Off,
        }))
        .map_err(|e| GpuError::Device(e.to_string()))?;
        let net = cpu.net();
        let mut flat = net.params.clone();
        flat.extend_from_slice(&net.geo_mean);
        flat.extend_from_slice(&net.geo_scale);
        let weights = device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
            label: Some("weights"),
            contents: bytemuck::cast_slice(&flat),
            usage: wgpu::BufferUsages::STORAGE,
        });
        let module = device.create_shader_module(wgpu::ShaderModuleDescriptor {
            label: Some("learned backbone"),
            source: wgpu::ShaderSource::Wgsl(shader(&net.shape).into()),
        });
        let pipeline = device.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
            label: Some("learned backbone"),
            layout: None,
            module: &module,
            entry_point: Some("main"),
            compilation_options: Default::default(),
            cache: None,
        });
        Ok(GpuLearned {
            cpu,
            device,
            queue,
            pipeline,
            weights,
            adapter: format!("{} ({:?})", info.name, info.device_type),
        })
    }

    /// The adapter's name and type.
    pub fn adapter(&self) -> &str {
        &self.adapter
    }

    /// The network's unit descriptors (times sqrt(d)) of `n` points from their padded
    /// inputs ([`super::padded_inputs`]).
    pub fn run(&self, inputs: &[f32], n: usize) -> Result<Vec<f32>, GpuError> {
        let d = self.cpu.net().shape.d;
        if n == 0 {
            return Ok(Vec::new());
        }
        let input = self
            .device
            .create_buffer_init(&wgpu::util::BufferInitDescriptor {
                label: Some("inputs"),
                contents: bytemuck::cast_slice(inputs),
                usage: wgpu::BufferUsages::STORAGE,
            });
        let count = self
            .device
            .create_buffer_init(&wgpu::util::BufferInitDescriptor {
                label: Some("count"),
                contents: bytemuck::cast_slice(&[n as u32, 0, 0, 0]),
                usage: wgpu::BufferUsages::UNIFORM,
            });
        let bytes = (n * d * 4) as u64;
        let output = self.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("descriptors"),
            size: bytes,
            usage: wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_SRC,
            mapped_at_creation: false,
        });
        let staging = self.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("read back"),
            size: bytes,
            usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        let layout = self.pipeline.get_bind_group_layout(0);
        let bind = self.device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: None,
            layout: &layout,
            entries: &[
                wgpu::BindGroupEntry {
                    binding: 0,
                    resource: self.weights.as_entire_binding(),
                },
                wgpu::BindGroupEntry {
                    binding: 1,
                    resource: input.as_entire_binding(),
                },
                wgpu::BindGroupEntry {
                    binding: 2,
                    resource: output.as_entire_binding(),
                },
                wgpu::BindGroupEntry {
                    binding: 3,
                    resource: count.as_entire_binding(),
                },
            ],
        });
        let mut encoder = self.device.create_command_encoder(&Default::default());
        {
            let mut pass = encoder.begin_compute_pass(&wgpu::ComputePassDescriptor {
                label: None,
                timestamp_writes: None,
            });
            pass.set_pipeline(&self.pipeline);
            pass.set_bind_group(0, &bind, &[]);
            pass.dispatch_workgroups((n as u32).div_ceil(WORKGROUP), 1, 1);
        }
        encoder.copy_buffer_to_buffer(&output, 0, &staging, 0, bytes);
        self.queue.submit([encoder.finish()]);
        let slice = staging.slice(..);
        let (tx, rx) = mpsc::channel();
        slice.map_async(wgpu::MapMode::Read, move |r| {
            let _ = tx.send(r);
        });
        self.device
            .poll(wgpu::PollType::Wait)
            .map_err(|e| GpuError::Device(e.to_string()))?;
        rx.recv()
            .map_err(|e| GpuError::Device(e.to_string()))?
            .map_err(|e| GpuError::Device(e.to_string()))?;
        let out = bytemuck::cast_slice::<u8, f32>(&slice.get_mapped_range()).to_vec();
        staging.unmap();
        Ok(out)
    }
}

impl Backbone for GpuLearned {
    fn id(&self) -> &str {
        self.cpu.id()
    }

    /// The CPU path's: the descriptors are the same within float rounding.
    fn config_hash(&self) -> u64 {
        self.cpu.config_hash()
    }

    fn channels(&self) -> usize {
        self.cpu.channels()
    }

    /// On the GPU; should a run fail there (a lost device), the network runs on the CPU
    /// for this scan instead, with a warning.
    fn describe(&self, points: &[[f32; 3]], queries: &[u32], out: &mut [f32]) {
        self.cpu.describe_with(points, queries, out, |inputs, n| {
            self.run(inputs, n).unwrap_or_else(|e| {
                eprintln!("warning: {e}; running this scan's network on the CPU");
                self.cpu.run(inputs)
            })
        });
    }
}
