//! The descriptor augmentation of a run's extra passes over the buffer.

use rand::rngs::SmallRng;
use rand::{Rng, SeedableRng};

/// Strengths of the augmentation of one scan's standardised descriptors:
/// `x * (1 + scale * u) + shift * s_c + jitter * e`, with `u` uniform in [-1, 1] per
/// scan, `s_c` uniform in [-1, 1] per scan and channel, `e` uniform in [-1, 1] per value.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Augment {
    /// Relative scale change per scan.
    pub scale: f32,
    /// Shift per scan and channel.
    pub shift: f32,
    /// Noise per value.
    pub jitter: f32,
}

impl Default for Augment {
    fn default() -> Self {
        Augment {
            scale: 0.1,
            shift: 0.1,
            jitter: 0.05,
        }
    }
}

impl Augment {
    /// Augments one scan's `M x d` standardised descriptors in place, from `seed`.
    pub fn apply(&self, x: &mut [f32], d: usize, seed: u64) {
        let mut rng = SmallRng::seed_from_u64(seed);
        let scale = 1.0 + self.scale * rng.random_range(-1.0f32..=1.0);
        let shift: Vec<f32> = (0..d)
            .map(|_| self.shift * rng.random_range(-1.0f32..=1.0))
            .collect();
        for row in x.chunks_exact_mut(d) {
            for (v, s) in row.iter_mut().zip(&shift) {
                *v = *v * scale + s + self.jitter * rng.random_range(-1.0f32..=1.0);
            }
        }
    }
}
