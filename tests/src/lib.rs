//! Shared helpers for the cross-crate tests: an independent naive f32 implementation of
//! the regressor, random models, and blob builders.
