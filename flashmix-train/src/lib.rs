//! # flashmix-train
//!
//! Trains the FlashMix scene regressor on a descriptor buffer and exports it for
//! `flashmix-core`.
//!
//! - [`gemm`]: matrix products (matrixmultiply), and the FMA chains in its order on
//!   which the aggregation's fused kernels are built;
//! - [`layers`]: LayerNorm, GELU, BatchNorm forward and backward, and [`normal`]: the
//!   standard normal CDF and density of GELU in a form whose loops vectorise;
//! - [`network`]: the regressor in f32 with its backward pass, stage by stage (Mixer,
//!   aggregation, pose head, projector), and BatchNorm folding for export;
//! - [`loss`]: the pose L1 loss and the region cross-entropy;
//! - [`region`]: regions of the training positions (KMeans), their anchor poses, how many
//!   a recording supports, and the soft targets of the region logits;
//! - [`regularise`]: the regularisers on the projector's output (triplet, Barlow Twins,
//!   NT-Xent, SigLIP) and [`cluster`]: the KMeans that mines their positives;
//! - [`optim`]: Adam, the one-cycle schedule, gradient clipping;
//! - [`samples`]: what the trainer reads, a scene's descriptors and poses;
//! - [`settings`]: a run's settings (the `[train]` section) and the range check of a key,
//!   and [`augment`]: the descriptor augmentation of the extra passes;
//! - [`trainer`]: the training loop over any [`samples::Samples`];
//! - [`eval`]: the reference's error measures;
//! - [`checkpoint`]: per-epoch checkpoints for resuming to the same result, and
//!   [`checksum`]: the CRC-64 that names a configuration.

pub mod atomic;
pub mod augment;
pub mod bench;
pub mod checkpoint;
pub mod checksum;
pub mod cluster;
pub mod eval;
pub mod frame;
pub mod gemm;
pub mod layers;
pub mod loss;
pub mod network;
pub mod normal;
pub mod optim;
pub mod region;
pub mod regularise;
pub mod samples;
pub mod settings;
pub mod trainer;
