//! The learned backbone's network, forward and backward, on one point at a time.
//!
//! For a point `p` with the offsets `x_j = q_j - p` of its `k` nearest neighbours and its
//! geometric descriptor `f` (the [`Geometric`](crate::stages::backbone::Geometric) backbone's,
//! standardised by the training data's `geo.mean` and `geo.scale`):
//!
//! ```text
//! h_j = ReLU(W1 x_j + b1)            sa.0   [h1, 3]
//! h_j = ReLU(W2 h_j + b2)            sa.1   [h2, h1]
//! g   = max over j of h_j            (a set-abstraction layer)
//! z   = ReLU(W3 [g, f] + b3)         head.0 [h3, h2 + G]
//! e   = W4 z + b4                    head.1 [d, h3]
//! u   = e / |e|                      (the descriptor the contrastive loss compares)
//! ```

#![allow(clippy::needless_range_loop)] // index arithmetic over rows and columns

/// The network's sizes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Shape {
    /// Neighbours per point.
    pub k: usize,
    /// G, geometric descriptor channels.
    pub g: usize,
    /// Set-abstraction widths.
    pub h1: usize,
    /// Second set-abstraction width (the pooled feature).
    pub h2: usize,
    /// Head width.
    pub h3: usize,
    /// d, learned descriptor channels.
    pub d: usize,
}

impl Shape {
    /// The shipped network's sizes.
    pub const DEFAULT: Shape = Shape {
        k: 16,
        g: 32,
        h1: 16,
        h2: 32,
        h3: 64,
        d: 32,
    };

    /// The trained tensors, in the order of the flat parameter vector: name, `[rows,
    /// cols]` (a bias has `cols = 0`).
    pub fn tensors(&self) -> [(&'static str, usize, usize); 8] {
        let s = self;
        [
            ("sa.0.weight", s.h1, 3),
            ("sa.0.bias", s.h1, 0),
            ("sa.1.weight", s.h2, s.h1),
            ("sa.1.bias", s.h2, 0),
            ("head.0.weight", s.h3, s.h2 + s.g),
            ("head.0.bias", s.h3, 0),
            ("head.1.weight", s.d, s.h3),
            ("head.1.bias", s.d, 0),
        ]
    }

    /// Trained parameters in all.
    pub fn params(&self) -> usize {
        self.tensors().iter().map(|t| t.1 * t.2.max(1)).sum()
    }

    /// Floats of one point's input: `k` offsets, then the geometric descriptor.
    pub fn input_len(&self) -> usize {
        self.k * 3 + self.g
    }
}

/// Where each tensor lies in the flat parameter vector.
#[derive(Clone, Copy, Debug)]
struct Offsets {
    w1: usize,
    b1: usize,
    w2: usize,
    b2: usize,
    w3: usize,
    b3: usize,
    w4: usize,
    b4: usize,
}

impl Offsets {
    fn of(s: &Shape) -> Offsets {
        let mut at = [0usize; 8];
        let mut o = 0;
        for (i, t) in s.tensors().iter().enumerate() {
            at[i] = o;
            o += t.1 * t.2.max(1);
        }
        let [w1, b1, w2, b2, w3, b3, w4, b4] = at;
        Offsets {
            w1,
            b1,
            w2,
            b2,
            w3,
            b3,
            w4,
            b4,
        }
    }
}

/// The network: sizes, trained parameters (flat, in [`Shape::tensors`] order) and the
/// input standardisation.
#[derive(Clone, Debug, PartialEq)]
pub struct Net {
    /// Sizes.
    pub shape: Shape,
    /// Trained parameters.
    pub params: Vec<f32>,
    /// Mean of each geometric channel over the training points.
    pub geo_mean: Vec<f32>,
    /// 1 / standard deviation of each geometric channel.
    pub geo_scale: Vec<f32>,
}

/// One point's activations, kept for the backward pass.
#[derive(Clone, Debug, Default)]
pub struct Cache {
    h1: Vec<f32>,
    h2: Vec<f32>,
    arg: Vec<u32>,
    x: Vec<f32>,
    z: Vec<f32>,
    u: Vec<f32>,
    norm: f32,
    off: Vec<f32>,
    neighbours: usize,
}

impl Cache {
    /// The unit descriptor `u` of the last forward pass.
    pub fn unit(&self) -> &[f32] {
        &self.u
    }
}

/// The dot product of `a` and `b` in eight lanes (which the compiler vectorises; a plain
/// sum is a serial chain of additions it may not reorder).
fn dot(a: &[f32], b: &[f32]) -> f32 {
    let mut lanes = [0f32; 8];
    let (ac, bc) = (a.chunks_exact(8), b.chunks_exact(8));
    let tail: f32 = ac
        .remainder()
        .iter()
        .zip(bc.remainder())
        .map(|(x, y)| x * y)
        .sum();
    if a.len() < 8 {
        // No whole chunk (the first layer's 3-wide offsets): the lanes' sum is that of
        // eight zeros, +0.0, so this is the same value without the eight additions.
        return 0.0 + tail;
    }
    for (x, y) in ac.zip(bc) {
        for l in 0..8 {
            lanes[l] += x[l] * y[l];
        }
    }
    lanes.iter().sum::<f32>() + tail
}

/// `out = W x + b`, `W` row-major `[out.len(), x.len()]`.
fn affine(w: &[f32], b: &[f32], x: &[f32], out: &mut [f32]) {
    let n = x.len();
    for (r, o) in out.iter_mut().enumerate() {
        *o = b[r] + dot(&w[r * n..(r + 1) * n], x);
    }
}

/// `dx += W^T dy` and `dW += dy x^T`, `db += dy`.
fn affine_backward(
    w: &[f32],
    x: &[f32],
    dy: &[f32],
    dw: &mut [f32],
    db: &mut [f32],
    dx: Option<&mut [f32]>,
) {
    let n = x.len();
    for (r, &g) in dy.iter().enumerate() {
        if g == 0.0 {
            continue;
        }
        db[r] += g;
        for (d, &xv) in dw[r * n..(r + 1) * n].iter_mut().zip(x) {
            *d += g * xv;
        }
    }
    if let Some(dx) = dx {
        for (r, &g) in dy.iter().enumerate() {
            if g == 0.0 {
                continue;
            }
            for (d, &wv) in dx.iter_mut().zip(&w[r * n..(r + 1) * n]) {
                *d += g * wv;
            }
        }
    }
}

impl Net {
    /// A network of `shape` with He-initialised weights from `seed`, zero biases, and
    /// the given standardisation.
    pub fn init(shape: Shape, seed: u64, geo_mean: Vec<f32>, geo_scale: Vec<f32>) -> Net {
        use rand::{Rng, SeedableRng};
        let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
        let mut params = Vec::with_capacity(shape.params());
        for (_, rows, cols) in shape.tensors() {
            if cols == 0 {
                params.extend(std::iter::repeat_n(0.0, rows));
            } else {
                let bound = (6.0 / cols as f32).sqrt();
                params.extend((0..rows * cols).map(|_| rng.random_range(-bound..bound)));
            }
        }
        Net {
            shape,
            params,
            geo_mean,
            geo_scale,
        }
    }

    /// The unit descriptor of one point from its input (`k` offsets, fewer if the scan
    /// has fewer points, then the G geometric channels), with its activations in `c`.
    pub fn forward(&self, input: &[f32], c: &mut Cache) {
        let s = &self.shape;
        let o = Offsets::of(s);
        let p = &self.params;
        let (off, geo) = input.split_at(input.len() - s.g);
        let nb = off.len() / 3;
        c.neighbours = nb;
        c.off.clear();
        c.off.extend_from_slice(off);
        c.h1.resize(nb * s.h1, 0.0);
        c.h2.resize(nb * s.h2, 0.0);
        c.arg.clear();
        c.arg.resize(s.h2, u32::MAX);
        c.x.clear();
        c.x.resize(s.h2, 0.0); // ReLU outputs: the max starts at 0
        for j in 0..nb {
            let h1 = &mut c.h1[j * s.h1..(j + 1) * s.h1];
            affine(&p[o.w1..o.b1], &p[o.b1..o.w2], &off[j * 3..j * 3 + 3], h1);
            h1.iter_mut().for_each(|v| *v = v.max(0.0));
            let h2 = &mut c.h2[j * s.h2..(j + 1) * s.h2];
            affine(&p[o.w2..o.b2], &p[o.b2..o.w3], h1, h2);
            for (ch, v) in h2.iter_mut().enumerate() {
                *v = v.max(0.0);
                if *v > c.x[ch] {
                    c.x[ch] = *v;
                    c.arg[ch] = j as u32;
                }
            }
        }
        c.x.extend(
            geo.iter()
                .zip(self.geo_mean.iter().zip(&self.geo_scale))
                .map(|(v, (m, sc))| (v - m) * sc),
        );
        c.z.resize(s.h3, 0.0);
        affine(&p[o.w3..o.b3], &p[o.b3..o.w4], &c.x, &mut c.z);
        c.z.iter_mut().for_each(|v| *v = v.max(0.0));
        c.u.resize(s.d, 0.0);
        affine(&p[o.w4..o.b4], &p[o.b4..], &c.z, &mut c.u);
        c.norm = c.u.iter().map(|v| v * v).sum::<f32>().sqrt().max(1e-6);
        let inv = 1.0 / c.norm;
        c.u.iter_mut().for_each(|v| *v *= inv);
    }

    /// Adds to `grad` (flat, like `params`) the gradient of a loss whose gradient with
    /// respect to the unit descriptor of the forward pass `c` is `du`.
    pub fn backward(&self, c: &Cache, du: &[f32], grad: &mut [f32]) {
        let s = &self.shape;
        let o = Offsets::of(s);
        let p = &self.params;
        // Through the normalisation: de = (du - u (u . du)) / |e|.
        let dot: f32 = c.u.iter().zip(du).map(|(a, b)| a * b).sum();
        let de: Vec<f32> =
            c.u.iter()
                .zip(du)
                .map(|(u, g)| (g - u * dot) / c.norm)
                .collect();
        let mut dz = vec![0f32; s.h3];
        {
            let (head, bias) = grad[o.w4..].split_at_mut(o.b4 - o.w4);
            affine_backward(&p[o.w4..o.b4], &c.z, &de, head, bias, Some(&mut dz));
        }
        for (d, z) in dz.iter_mut().zip(&c.z) {
            if *z <= 0.0 {
                *d = 0.0;
            }
        }
        let mut dx = vec![0f32; s.h2 + s.g];
        {
            let (w, rest) = grad[o.w3..o.w4].split_at_mut(o.b3 - o.w3);
            affine_backward(&p[o.w3..o.b3], &c.x, &dz, w, rest, Some(&mut dx));
        }
        // The max passes the gradient to the neighbour that gave each channel.
        let mut dh2 = vec![0f32; s.h2];
        let mut dh1 = vec![0f32; s.h1];
        for j in 0..c.neighbours {
            let mut any = false;
            for ch in 0..s.h2 {
                dh2[ch] = if c.arg[ch] == j as u32 { dx[ch] } else { 0.0 };
                any |= dh2[ch] != 0.0;
            }
            if !any {
                continue;
            }
            let h1 = &c.h1[j * s.h1..(j + 1) * s.h1];
            dh1.iter_mut().for_each(|v| *v = 0.0);
            {
                let (w, b) = grad[o.w2..o.w3].split_at_mut(o.b2 - o.w2);
                affine_backward(&p[o.w2..o.b2], h1, &dh2, w, b, Some(&mut dh1));
            }
            for (d, h) in dh1.iter_mut().zip(h1) {
                if *h <= 0.0 {
                    *d = 0.0;
                }
            }
            let (w, b) = grad[o.w1..o.w2].split_at_mut(o.b1 - o.w1);
            affine_backward(&p[o.w1..o.b1], &c.off[j * 3..j * 3 + 3], &dh1, w, b, None);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::dot;

    /// [`dot`] without its short cut: eight lanes of whole chunks (none here), their
    /// sum, then the tail.
    fn lanes_then_tail(a: &[f32], b: &[f32]) -> f32 {
        let lanes = [0f32; 8];
        let tail: f32 = a.iter().zip(b).map(|(x, y)| x * y).sum();
        lanes.iter().sum::<f32>() + tail
    }

    #[test]
    fn short_dot_products_are_the_same_bits_as_through_the_lanes() {
        let values = [0.0, -0.0, 1.5, -2.25, 1e-30, -3.0e7, f32::MIN_POSITIVE];
        for &a0 in &values {
            for &b0 in &values {
                for len in 0..8 {
                    let a: Vec<f32> = (0..len)
                        .map(|i| if i == 0 { a0 } else { a0 * i as f32 })
                        .collect();
                    let b: Vec<f32> = (0..len).map(|i| if i == 0 { b0 } else { -b0 }).collect();
                    let (got, want) = (dot(&a, &b), lanes_then_tail(&a, &b));
                    assert_eq!(got.to_bits(), want.to_bits(), "{a:?} . {b:?}");
                }
            }
        }
    }
}
