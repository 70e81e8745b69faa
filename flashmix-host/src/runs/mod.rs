//! The top layer: what a command does, composed of stages. Training ([`train`]) on the train / test [`split`],
//! evaluation ([`evaluate`]), localisation of recorded or live scans ([`localize`]),
//! the accuracy protocol ([`accuracy`]), the board's data ([`board`]), the demo ([`demo`]), the learned
//! backbone's own training ([`backbone_training`]) and every format from bytes for the
//! fuzz target ([`formats`]) and what a file is ([`inspect`]).

pub mod accuracy;
#[cfg(feature = "learned")]
pub mod backbone_training;
pub mod board;
pub mod demo;
pub mod evaluate;
pub mod formats;
pub mod inspect;
pub mod localize;
pub mod split;
pub mod train;
