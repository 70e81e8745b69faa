//! The middle layer: the paper's stages, each with the settings it reads. A scan is
//! cleaned ([`preprocess`]), described ([`backbone`]) and sampled ([`frontend`]); the
//! descriptors of a scene form the [`buffer`]; a trained regressor is a [`model`] file; a
//! regressed pose is registered to the training scans' points by [`refine`]. Stages read
//! and write through [`crate::io`] and never import a run; [`bins`] is the counting sort
//! two of them bin points with.

pub mod backbone;
pub mod bins;
pub mod buffer;
pub mod frontend;
pub mod model;
pub mod preprocess;
pub mod refine;
