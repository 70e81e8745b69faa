//! # flashmix-train
//!
//! Will hold the trainer of the scene regressor (f32 forward and backward, losses,
//! Adam with a one-cycle schedule, checkpoints) and the exporter that folds BatchNorm,
//! calibrates and quantises to int8, and writes the `flashmix-core` blob.
//!
//! Not implemented yet: this crate currently exports nothing.
