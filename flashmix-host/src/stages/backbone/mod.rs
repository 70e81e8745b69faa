//! The frozen, scene-agnostic backbone: preprocessed points in the sensor frame in, one
//! d-dimensional descriptor per point out. It runs once per scan, when the buffer is
//! built, and never during training.

pub mod geometric;
pub mod knn;
#[cfg(feature = "learned")]
pub mod learned;

pub use geometric::{Geometric, GeometricConfig};
#[cfg(feature = "learned")]
pub use learned::{Learned, LearnedError};

/// Which backbone describes the points: what a user picks with `--backbone` and
/// `--weights`.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub enum Choice {
    /// [`Geometric`], the default.
    #[default]
    Geometric,
    /// The learned backbone: the shipped weights, or these.
    Learned(Option<std::path::PathBuf>),
}

/// Why the chosen backbone cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum ChoiceError {
    /// The weights file cannot be used.
    #[cfg(feature = "learned")]
    #[error(transparent)]
    Learned(#[from] LearnedError),
    /// This build has no learned backbone.
    #[error(
        "the learned backbone needs the `learned` feature, which this flashmix was built without (cargo build --features learned)"
    )]
    NotBuilt,
    /// The GPU path cannot run.
    #[cfg(feature = "wgpu")]
    #[error(transparent)]
    Gpu(#[from] learned::gpu::GpuError),
    /// This build has no GPU path.
    #[error(
        "--device gpu needs the `wgpu` feature, which this flashmix was built without (cargo build --release -p flashmix-host --features wgpu)"
    )]
    GpuNotBuilt,
    /// Only the learned backbone has a GPU path.
    #[error("the geometric backbone runs on the CPU only; --device gpu needs --backbone learned")]
    GpuNeedsLearned,
}

/// Where the learned backbone's network runs.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Device {
    /// On the CPU, with rayon.
    #[default]
    Cpu,
    /// On a GPU through wgpu (feature `wgpu`).
    Gpu,
}

impl Choice {
    /// The backbone, its network on `device`.
    pub fn load_on(&self, device: Device) -> Result<Box<dyn Backbone>, ChoiceError> {
        match (device, self) {
            (Device::Cpu, _) => self.load(),
            (Device::Gpu, Choice::Geometric) => Err(ChoiceError::GpuNeedsLearned),
            #[cfg(feature = "wgpu")]
            (Device::Gpu, Choice::Learned(w)) => {
                let cpu = match w {
                    None => Learned::shipped(),
                    Some(w) => Learned::load(w)?,
                };
                Ok(Box::new(learned::gpu::GpuLearned::new(cpu)?))
            }
            #[cfg(not(feature = "wgpu"))]
            (Device::Gpu, Choice::Learned(_)) => Err(ChoiceError::GpuNotBuilt),
        }
    }

    /// The backbone, on the CPU.
    pub fn load(&self) -> Result<Box<dyn Backbone>, ChoiceError> {
        match self {
            Choice::Geometric => Ok(Box::new(Geometric::default())),
            #[cfg(feature = "learned")]
            Choice::Learned(None) => Ok(Box::new(Learned::shipped())),
            #[cfg(feature = "learned")]
            Choice::Learned(Some(w)) => Ok(Box::new(Learned::load(w)?)),
            #[cfg(not(feature = "learned"))]
            Choice::Learned(_) => Err(ChoiceError::NotBuilt),
        }
    }
}

/// A per-point descriptor network.
///
/// Descriptors of a point may depend on its neighbourhood in `points`, never on the
/// other queries: so a caller may describe only the M points that sampling keeps.
pub trait Backbone: Send + Sync {
    /// Stable name, recorded in the buffer (`geometric`, ...).
    fn id(&self) -> &str;
    /// Hash of everything that changes the descriptors (recorded in the buffer: a
    /// buffer is only read with the backbone that wrote it).
    fn config_hash(&self) -> u64;
    /// d, descriptor channels.
    fn channels(&self) -> usize;
    /// Writes the descriptors of `points[q]` for each `q` in `queries` into `out`
    /// (`queries.len() x channels()`, row-major). Neighbourhoods come from all of
    /// `points` (the scan after preprocessing, in the sensor frame).
    fn describe(&self, points: &[[f32; 3]], queries: &[u32], out: &mut [f32]);
}
