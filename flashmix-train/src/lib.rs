//! # flashmix-train
//!
//! Trains the FlashMix scene regressor on a descriptor buffer and exports it for
//! `flashmix-core`.
//!
//! - [`gemm`]: matrix products (matrixmultiply);
//! - [`layers`]: LayerNorm, GELU, BatchNorm forward and backward;
//! - [`network`]: the regressor in f32 with its backward pass, and BatchNorm folding for
//!   export.
//!
//! Not yet here (issue 5 is open): the regularisers and their cluster mining, the
//! optimiser and schedule, checkpoints, the training loop, evaluation and int8
//! calibration.

pub mod gemm;
pub mod layers;
pub mod network;
