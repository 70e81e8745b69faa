//! The top layer: what a command does, composed of stages. Training ([`pipeline`]),
//! evaluation ([`evaluate`]), localisation of recorded or live scans ([`localize`]),
//! the accuracy protocol ([`accuracy`]), the board's data ([`board`]), the learned
//! backbone's own training ([`backbone_training`]) and every format from bytes for the
//! fuzz target and `inspect` ([`formats`]).

pub mod accuracy;
pub mod backbone_training;
pub mod board;
pub mod evaluate;
pub mod formats;
pub mod localize;
pub mod pipeline;
