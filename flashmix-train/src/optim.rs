//! Adam (no weight decay), the one-cycle cosine schedule and gradient-norm clipping, as
//! the reference trains.

use rayon::prelude::*;

/// Parameters per piece of the optimiser's update run in parallel.
const PIECE: usize = 1 << 15;

/// Adam with PyTorch's defaults (beta 0.9 / 0.999, eps 1e-8).
#[derive(Clone, Debug, PartialEq)]
pub struct Adam {
    m: Vec<f32>,
    v: Vec<f32>,
    t: u64,
    /// First-moment decay.
    pub beta1: f32,
    /// Second-moment decay.
    pub beta2: f32,
    /// Denominator term.
    pub eps: f32,
}

impl Adam {
    /// State for `n` parameters.
    pub fn new(n: usize) -> Adam {
        Adam {
            m: vec![0.0; n],
            v: vec![0.0; n],
            t: 0,
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-8,
        }
    }

    /// One update of `params` from `grad` at learning rate `lr`. Each parameter's update
    /// is its own, so pieces of them run in parallel.
    pub fn step(&mut self, params: &mut [f32], grad: &[f32], lr: f32) {
        self.t += 1;
        let bc1 = 1.0 - self.beta1.powi(self.t as i32);
        let bc2 = 1.0 - self.beta2.powi(self.t as i32);
        let (beta1, beta2, eps) = (self.beta1, self.beta2, self.eps);
        let pieces = params.par_chunks_mut(PIECE).zip(grad.par_chunks(PIECE));
        let pieces = pieces.zip(self.m.par_chunks_mut(PIECE));
        let pieces = pieces.zip(self.v.par_chunks_mut(PIECE));
        pieces.for_each(|(((params, grad), m), v)| {
            for (((p, g), m), v) in params.iter_mut().zip(grad).zip(m).zip(v) {
                *m = beta1 * *m + (1.0 - beta1) * g;
                *v = beta2 * *v + (1.0 - beta2) * g * g;
                *p -= lr * (*m / bc1) / ((*v / bc2).sqrt() + eps);
            }
        });
    }

    /// Steps taken.
    pub fn steps(&self) -> u64 {
        self.t
    }

    /// First and second moments and steps, for checkpoints.
    pub fn state(&self) -> (&[f32], &[f32], u64) {
        (&self.m, &self.v, self.t)
    }

    /// Restores a saved state; `None` if its length does not match.
    pub fn restore(&mut self, m: Vec<f32>, v: Vec<f32>, t: u64) -> Option<()> {
        if m.len() != self.m.len() || v.len() != self.v.len() {
            return None;
        }
        (self.m, self.v, self.t) = (m, v, t);
        Some(())
    }
}

/// One-cycle schedule with cosine phases (PyTorch's `OneCycleLR`, `anneal_strategy='cos'`,
/// `three_phase=False`): from `max_lr / div` up to `max_lr` over the first `warmup`
/// fraction of the steps, then down to `final_lr`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct OneCycle {
    /// Peak learning rate.
    pub max_lr: f32,
    /// Total optimiser steps.
    pub total_steps: u64,
    /// Fraction of the steps spent warming up (the reference: 0.1; vReLoc 0.01).
    pub warmup: f32,
    /// Start at `max_lr / div` (the reference: 25).
    pub div: f32,
    /// Learning rate at the last step.
    pub final_lr: f32,
}

impl OneCycle {
    /// Learning rate at step `s` (0-based).
    pub fn lr(&self, s: u64) -> f32 {
        let cos = |a: f32, b: f32, pct: f32| {
            b + (a - b) / 2.0 * (1.0 + (std::f32::consts::PI * pct).cos())
        };
        let start = self.max_lr / self.div;
        let up = ((self.warmup * self.total_steps as f32) - 1.0).max(1.0);
        let s = s as f32;
        if s <= up {
            cos(start, self.max_lr, s / up)
        } else {
            let down = (self.total_steps as f32 - 1.0 - up).max(1.0);
            cos(self.max_lr, self.final_lr, ((s - up) / down).min(1.0))
        }
    }
}

/// Scales `grad` so its L2 norm is at most `max_norm`; returns the norm before.
pub fn clip_grad_norm(grad: &mut [f32], max_norm: f32) -> f32 {
    let norm = grad
        .iter()
        .map(|g| (*g as f64) * (*g as f64))
        .sum::<f64>()
        .sqrt() as f32;
    if norm > max_norm && norm > 0.0 {
        let s = max_norm / norm;
        grad.iter_mut().for_each(|g| *g *= s);
    }
    norm
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn adam_minimises_a_quadratic() {
        let mut p = vec![3.0f32, -2.0];
        let mut adam = Adam::new(2);
        for _ in 0..500 {
            let g: Vec<f32> = p.iter().map(|x| 2.0 * x).collect();
            adam.step(&mut p, &g, 0.05);
        }
        assert!(p.iter().all(|x| x.abs() < 1e-2), "{p:?}");
    }

    #[test]
    fn first_adam_step_is_lr_in_size() {
        let mut p = vec![1.0f32];
        Adam::new(1).step(&mut p, &[123.0], 0.01);
        assert!((p[0] - 0.99).abs() < 1e-6);
    }

    #[test]
    fn one_cycle_shape() {
        let s = OneCycle {
            max_lr: 0.01,
            total_steps: 1000,
            warmup: 0.1,
            div: 25.0,
            final_lr: 1e-6,
        };
        assert!((s.lr(0) - 0.0004).abs() < 1e-9);
        assert!((s.lr(99) - 0.01).abs() < 1e-6);
        assert!(s.lr(50) > s.lr(10) && s.lr(500) < s.lr(100));
        assert!((s.lr(999) - 1e-6).abs() < 1e-8);
    }

    #[test]
    fn clipping_caps_the_norm() {
        let mut g = vec![3.0, 4.0];
        assert_eq!(clip_grad_norm(&mut g, 1.0), 5.0);
        assert!((g[0] - 0.6).abs() < 1e-6 && (g[1] - 0.8).abs() < 1e-6);
        let mut small = vec![0.1, 0.1];
        clip_grad_norm(&mut small, 1.0);
        assert_eq!(small, vec![0.1, 0.1]);
    }
}
