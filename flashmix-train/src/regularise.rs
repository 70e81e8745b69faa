//! The regulariser on the projector's output: `total = pose + s * reg`. Scans of the same
//! place (the same KMeans cluster of training positions, [`crate::cluster`]) are
//! positives, scans of other clusters negatives.
//!
//! - **Triplet** (the reference on Oxford and DCC): rows L2-normalised, plain Euclidean
//!   distance, every valid (anchor, positive, negative) of the batch, hinge with a
//!   margin (0.05), the mean over the triplets whose hinge is non-zero.
//! - **Barlow Twins** (the reference on vReLoc): for each cluster with two or more members
//!   in the batch its first two form a pair; each dimension is standardised over the
//!   pairs (`(x - mean) / (std + 1e-7)`, unbiased std); `C = A^T B / n`;
//!   `sum (C_ii - 1)^2 + 0.005 sum_{i != j} C_ij^2`.
//! - **NT-Xent** (SimCLR) on the same pairs: L2-normalised rows, cosine similarity over a
//!   temperature, cross-entropy of each of the `2n` rows against its partner.
//! - **SigLIP** on the same pairs: L2-normalised rows, logits `exp(t') <a_i, b_j> + b`
//!   with learnable `t'` and `b`, `-mean_i sum_j log sigmoid(z_ij logit_ij)`, `z = +1`
//!   on the diagonal and `-1` off it.
//!
//! Every function returns the loss and its gradient with respect to its inputs; the tests
//! check each against finite differences.

#![allow(clippy::needless_range_loop)] // index arithmetic over rows and columns

use crate::gemm::{Op, gemm};

/// Which regulariser, with its settings.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Regulariser {
    /// Pose loss only.
    None,
    /// Batch-all triplet loss with this margin [0.05].
    Triplet {
        /// Hinge margin on normalised embeddings.
        margin: f32,
    },
    /// Barlow Twins with this weight on the off-diagonal terms [0.005].
    BarlowTwins {
        /// Off-diagonal weight.
        off_diagonal: f32,
    },
    /// NT-Xent with this temperature.
    NtXent {
        /// Softmax temperature.
        temperature: f32,
    },
    /// SigLIP with learnable temperature and bias.
    SigLip,
}

/// A regulariser's value and gradients.
#[derive(Clone, Debug, PartialEq)]
pub struct RegLoss {
    /// The loss (0 when the batch has no usable positives).
    pub loss: f32,
    /// Gradient with respect to the embeddings (`B x p`).
    pub d_embed: Vec<f32>,
    /// Gradient with respect to the SigLIP scalars (log-temperature, bias).
    pub d_scalars: [f32; 2],
}

impl Regulariser {
    /// The loss of `embed` (`B x p`, one row per scan) with cluster `labels` (`B`);
    /// `scalars` are SigLIP's log-temperature and bias.
    pub fn loss(&self, embed: &[f32], p: usize, labels: &[u32], scalars: [f32; 2]) -> RegLoss {
        let zero = || RegLoss {
            loss: 0.0,
            d_embed: vec![0.0; embed.len()],
            d_scalars: [0.0; 2],
        };
        match *self {
            Regulariser::None => zero(),
            Regulariser::Triplet { margin } => triplet(embed, p, labels, margin),
            _ => {
                let pairs = first_pairs(labels);
                if pairs.len() < 2 {
                    return zero();
                }
                let gather = |k: usize| -> Vec<f32> {
                    pairs
                        .iter()
                        .flat_map(|pr| embed[pr[k] * p..(pr[k] + 1) * p].iter().copied())
                        .collect()
                };
                let (a, b) = (gather(0), gather(1));
                let (loss, da, db, ds) = match *self {
                    Regulariser::BarlowTwins { off_diagonal } => {
                        let (l, da, db) = barlow_twins(&a, &b, p, off_diagonal);
                        (l, da, db, [0.0; 2])
                    }
                    Regulariser::NtXent { temperature } => {
                        let (l, da, db) = nt_xent(&a, &b, p, temperature);
                        (l, da, db, [0.0; 2])
                    }
                    _ => siglip(&a, &b, p, scalars),
                };
                let mut d = vec![0.0; embed.len()];
                for (k, pr) in pairs.iter().enumerate() {
                    for j in 0..p {
                        d[pr[0] * p + j] += da[k * p + j];
                        d[pr[1] * p + j] += db[k * p + j];
                    }
                }
                RegLoss {
                    loss,
                    d_embed: d,
                    d_scalars: ds,
                }
            }
        }
    }
}

/// For each label with two or more rows, its first two rows, in order of first
/// appearance.
pub fn first_pairs(labels: &[u32]) -> Vec<[usize; 2]> {
    let mut first: std::collections::HashMap<u32, (usize, Option<usize>)> =
        std::collections::HashMap::new();
    let mut order = Vec::new();
    for (i, &l) in labels.iter().enumerate() {
        match first.get_mut(&l) {
            None => {
                first.insert(l, (i, None));
                order.push(l);
            }
            Some((_, s @ None)) => *s = Some(i),
            Some(_) => {}
        }
    }
    order
        .iter()
        .filter_map(|l| {
            let (a, b) = first[l];
            b.map(|b| [a, b])
        })
        .collect()
}

/// Rows of `x` (`n x p`) scaled to unit length, and their original lengths.
fn normalise(x: &[f32], p: usize) -> (Vec<f32>, Vec<f32>) {
    let mut u = x.to_vec();
    let mut norms = Vec::with_capacity(x.len() / p);
    for r in u.chunks_exact_mut(p) {
        let n = r.iter().map(|v| v * v).sum::<f32>().sqrt().max(1e-12);
        r.iter_mut().for_each(|v| *v /= n);
        norms.push(n);
    }
    (u, norms)
}

/// Gradient through [`normalise`]: `dx = (du - u <u, du>) / |x|`.
fn normalise_backward(u: &[f32], norms: &[f32], du: &[f32], p: usize) -> Vec<f32> {
    let mut dx = vec![0.0; u.len()];
    for (i, n) in norms.iter().enumerate() {
        let (ur, dr) = (&u[i * p..(i + 1) * p], &du[i * p..(i + 1) * p]);
        let dot: f32 = ur.iter().zip(dr).map(|(a, b)| a * b).sum();
        for j in 0..p {
            dx[i * p + j] = (dr[j] - ur[j] * dot) / n;
        }
    }
    dx
}

fn triplet(x: &[f32], p: usize, labels: &[u32], margin: f32) -> RegLoss {
    let n = labels.len();
    let (u, norms) = normalise(x, p);
    // Unit rows: |u_i - u_j|^2 = 2 - 2 <u_i, u_j>, one product for all pairs.
    let mut dist = vec![0.0f32; n * n];
    gemm(n, p, n, 1.0, &u, Op::N, &u, Op::T, 0.0, &mut dist);
    dist.iter_mut()
        .for_each(|s| *s = (2.0 - 2.0 * *s).max(1e-12).sqrt());
    // Count how often each distance enters an active hinge, with its sign.
    let mut coef = vec![0.0f32; n * n];
    let (mut total, mut active) = (0.0f32, 0usize);
    for a in 0..n {
        for pos in (0..n).filter(|&j| j != a && labels[j] == labels[a]) {
            for neg in (0..n).filter(|&j| labels[j] != labels[a]) {
                let h = dist[a * n + pos] - dist[a * n + neg] + margin;
                if h > 0.0 {
                    total += h;
                    active += 1;
                    coef[a * n + pos] += 1.0;
                    coef[a * n + neg] -= 1.0;
                }
            }
        }
    }
    let mut du = vec![0.0f32; n * p];
    if active > 0 {
        // d dist_ij / d u_i = (u_i - u_j) / dist_ij = -(d / d u_j). With W = coef / dist
        // / active: dU = diag(rowsum W + colsum W) U - (W + W^T) U.
        let scale = 1.0 / active as f32;
        let w: Vec<f32> = coef.iter().zip(&dist).map(|(c, d)| c * scale / d).collect();
        let sym: Vec<f32> = (0..n * n).map(|k| w[k] + w[(k % n) * n + k / n]).collect();
        gemm(n, n, p, -1.0, &sym, Op::N, &u, Op::N, 0.0, &mut du);
        for i in 0..n {
            let diag: f32 = sym[i * n..(i + 1) * n].iter().sum();
            for k in 0..p {
                du[i * p + k] += diag * u[i * p + k];
            }
        }
    }
    RegLoss {
        loss: if active > 0 {
            total / active as f32
        } else {
            0.0
        },
        d_embed: normalise_backward(&u, &norms, &du, p),
        d_scalars: [0.0; 2],
    }
}

/// Each column of `x` (`n x p`) standardised with the unbiased std; also the centred
/// values and `std + eps` per column.
fn standardise(x: &[f32], p: usize) -> (Vec<f32>, Vec<f32>, Vec<f32>, Vec<f32>) {
    let n = x.len() / p;
    let mut mean = vec![0.0f32; p];
    for r in x.chunks_exact(p) {
        mean.iter_mut().zip(r).for_each(|(m, v)| *m += v / n as f32);
    }
    let c: Vec<f32> = x
        .chunks_exact(p)
        .flat_map(|r| r.iter().zip(&mean).map(|(v, m)| v - m))
        .collect();
    let mut sd = vec![0.0f32; p];
    for r in c.chunks_exact(p) {
        sd.iter_mut().zip(r).for_each(|(s, v)| *s += v * v);
    }
    sd.iter_mut()
        .for_each(|s| *s = (*s / (n - 1) as f32).sqrt());
    let den: Vec<f32> = sd.iter().map(|s| s + 1e-7).collect();
    let hat = c
        .chunks_exact(p)
        .flat_map(|r| r.iter().zip(&den).map(|(v, d)| v / d))
        .collect();
    (hat, c, sd, den)
}

/// Gradient through [`standardise`].
fn standardise_backward(c: &[f32], sd: &[f32], den: &[f32], dhat: &[f32], p: usize) -> Vec<f32> {
    let n = c.len() / p;
    let mut mean_d = vec![0.0f32; p];
    let mut dot = vec![0.0f32; p];
    for (cr, dr) in c.chunks_exact(p).zip(dhat.chunks_exact(p)) {
        for j in 0..p {
            mean_d[j] += dr[j] / n as f32;
            dot[j] += dr[j] * cr[j];
        }
    }
    let mut dx = vec![0.0; c.len()];
    for i in 0..n {
        for j in 0..p {
            let k = i * p + j;
            let spread = if sd[j] > 0.0 {
                c[k] * dot[j] / (den[j] * den[j] * sd[j] * (n - 1) as f32)
            } else {
                0.0
            };
            dx[k] = (dhat[k] - mean_d[j]) / den[j] - spread;
        }
    }
    dx
}

/// Barlow Twins of pair rows `a`, `b` (`n x p`): loss and gradients.
///
/// The `p x p` cross-correlation `C = A^T B / n` is never made: with
/// `D = diag(2 (C_ii - 1) - 2 off C_ii)`, `dL/dC = 2 off C + D`, so
/// `dA = (2 off B B^T A / n + B D) / n` and
/// `dB = (2 off A A^T B / n + A D) / n`, and `sum C_ij^2 = <A A^T, B B^T> / n^2`, so
/// the products are of the `n x n` Gram matrices: `4 n^2 p` multiply-adds where `C`
/// and its two gradient products took `3 n p^2` (for 128 pairs of 2048 values, 134 M
/// against 1.6 G).
pub fn barlow_twins(a: &[f32], b: &[f32], p: usize, off: f32) -> (f32, Vec<f32>, Vec<f32>) {
    let n = a.len() / p;
    let (ah, ac, asd, aden) = standardise(a, p);
    let (bh, bc, bsd, bden) = standardise(b, p);
    let (mut ka, mut kb) = (vec![0.0f32; n * n], vec![0.0f32; n * n]);
    gemm(n, p, n, 1.0, &ah, Op::N, &ah, Op::T, 0.0, &mut ka);
    gemm(n, p, n, 1.0, &bh, Op::N, &bh, Op::T, 0.0, &mut kb);
    // The diagonal of C, each a sum over the pairs in order.
    let mut diag = vec![0.0f32; p];
    for (ar, br) in ah.chunks_exact(p).zip(bh.chunks_exact(p)) {
        for ((c, &x), &y) in diag.iter_mut().zip(ar).zip(br) {
            *c += x * y;
        }
    }
    diag.iter_mut().for_each(|c| *c /= n as f32);
    let nf = n as f64;
    let frobenius = ka
        .iter()
        .zip(&kb)
        .map(|(&x, &y)| x as f64 * y as f64)
        .sum::<f64>()
        / (nf * nf);
    let on_diag: f64 = diag
        .iter()
        .map(|&c| (c as f64 - 1.0).powi(2) - off as f64 * (c as f64).powi(2))
        .sum();
    let loss = (on_diag + off as f64 * frobenius) as f32;
    let scale: Vec<f32> = diag
        .iter()
        .map(|&c| (2.0 * (c - 1.0) - 2.0 * off * c) / n as f32)
        .collect();
    let cross = 2.0 * off / (n * n) as f32;
    let (mut dah, mut dbh) = (vec![0.0; n * p], vec![0.0; n * p]);
    gemm(n, n, p, cross, &kb, Op::N, &ah, Op::N, 0.0, &mut dah);
    gemm(n, n, p, cross, &ka, Op::N, &bh, Op::N, 0.0, &mut dbh);
    let rows = dah.chunks_exact_mut(p).zip(dbh.chunks_exact_mut(p));
    for ((da, db), (ar, br)) in rows.zip(ah.chunks_exact(p).zip(bh.chunks_exact(p))) {
        for j in 0..p {
            da[j] += br[j] * scale[j];
            db[j] += ar[j] * scale[j];
        }
    }
    (
        loss,
        standardise_backward(&ac, &asd, &aden, &dah, p),
        standardise_backward(&bc, &bsd, &bden, &dbh, p),
    )
}

/// NT-Xent of pair rows `a`, `b` (`n x p`) at temperature `tau`.
pub fn nt_xent(a: &[f32], b: &[f32], p: usize, tau: f32) -> (f32, Vec<f32>, Vec<f32>) {
    let n = a.len() / p;
    let mut x = a.to_vec();
    x.extend_from_slice(b);
    let (u, norms) = normalise(&x, p);
    let m = 2 * n;
    let mut s = vec![0.0f32; m * m];
    gemm(m, p, m, 1.0 / tau, &u, Op::N, &u, Op::T, 0.0, &mut s);
    let mut loss = 0.0f32;
    let mut g = vec![0.0f32; m * m];
    for i in 0..m {
        let partner = (i + n) % m;
        let row = &s[i * m..(i + 1) * m];
        let mx = (0..m)
            .filter(|&k| k != i)
            .map(|k| row[k])
            .fold(f32::NEG_INFINITY, f32::max);
        let z: f32 = (0..m)
            .filter(|&k| k != i)
            .map(|k| (row[k] - mx).exp())
            .sum();
        loss += (z.ln() + mx - row[partner]) / m as f32;
        for k in (0..m).filter(|&k| k != i) {
            let soft = (row[k] - mx).exp() / z;
            let t = if k == partner { 1.0 } else { 0.0 };
            g[i * m + k] = (soft - t) / m as f32;
        }
    }
    // s = U U^T / tau: dU = (G + G^T) U / tau.
    let gs: Vec<f32> = (0..m * m).map(|k| g[k] + g[(k % m) * m + k / m]).collect();
    let mut du = vec![0.0; m * p];
    gemm(m, m, p, 1.0 / tau, &gs, Op::N, &u, Op::N, 0.0, &mut du);
    let dx = normalise_backward(&u, &norms, &du, p);
    let (da, db) = dx.split_at(n * p);
    (loss, da.to_vec(), db.to_vec())
}

/// SigLIP of pair rows `a`, `b` (`n x p`) with `scalars` = (log-temperature, bias).
pub fn siglip(
    a: &[f32],
    b: &[f32],
    p: usize,
    scalars: [f32; 2],
) -> (f32, Vec<f32>, Vec<f32>, [f32; 2]) {
    let n = a.len() / p;
    let (ua, na) = normalise(a, p);
    let (ub, nb) = normalise(b, p);
    let t = scalars[0].exp();
    let mut dots = vec![0.0f32; n * n];
    gemm(n, p, n, 1.0, &ua, Op::N, &ub, Op::T, 0.0, &mut dots);
    let (mut loss, mut dt, mut dbias) = (0.0f32, 0.0f32, 0.0f32);
    let mut g = vec![0.0f32; n * n];
    for i in 0..n {
        for j in 0..n {
            let z = if i == j { 1.0 } else { -1.0 };
            let logit = t * dots[i * n + j] + scalars[1];
            let m = z * logit;
            // -log sigmoid(m) = softplus(-m), computed stably.
            loss += ((-m).max(0.0) + (-m.abs()).exp().ln_1p()) / n as f32;
            let dl = -z / (1.0 + m.exp()) / n as f32;
            g[i * n + j] = dl * t;
            dt += dl * dots[i * n + j] * t;
            dbias += dl;
        }
    }
    let (mut dua, mut dub) = (vec![0.0; n * p], vec![0.0; n * p]);
    gemm(n, n, p, 1.0, &g, Op::N, &ub, Op::N, 0.0, &mut dua);
    gemm(n, n, p, 1.0, &g, Op::T, &ua, Op::N, 0.0, &mut dub);
    (
        loss,
        normalise_backward(&ua, &na, &dua, p),
        normalise_backward(&ub, &nb, &dub, p),
        [dt, dbias],
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::rngs::SmallRng;
    use rand::{Rng, SeedableRng};

    /// Directional finite difference of `f` at `x` along a random `v`, in f64 steps.
    fn check(f: &dyn Fn(&[f32]) -> f32, x: &[f32], grad: &[f32], seed: u64, what: &str) {
        let mut rng = SmallRng::seed_from_u64(seed);
        for _ in 0..3 {
            let v: Vec<f32> = (0..x.len()).map(|_| rng.random_range(-1.0..1.0)).collect();
            let h = 1e-3f32;
            let at = |s: f32| -> Vec<f32> { x.iter().zip(&v).map(|(a, b)| a + s * b).collect() };
            let fd = (f(&at(h)) as f64 - f(&at(-h)) as f64) / (2.0 * h as f64);
            let an: f64 = grad
                .iter()
                .zip(&v)
                .map(|(g, b)| (*g as f64) * (*b as f64))
                .sum();
            let tol = 2e-2 * an.abs().max(fd.abs()) + 2e-3;
            assert!((fd - an).abs() < tol, "{what}: fd {fd} vs analytic {an}");
        }
    }

    fn data(n: usize, p: usize, seed: u64) -> Vec<f32> {
        let mut rng = SmallRng::seed_from_u64(seed);
        (0..n * p).map(|_| rng.random_range(-1.0..1.0)).collect()
    }

    #[test]
    fn barlow_twins_gradient() {
        let (n, p) = (6, 5);
        let a = data(n, p, 1);
        let b: Vec<f32> = data(n, p, 2)
            .iter()
            .zip(&a)
            .map(|(x, y)| 0.5 * x + y)
            .collect();
        let (l, da, db) = barlow_twins(&a, &b, p, 0.005);
        assert!(l > 0.0);
        check(&|x| barlow_twins(x, &b, p, 0.005).0, &a, &da, 3, "BT dA");
        check(&|x| barlow_twins(&a, x, p, 0.005).0, &b, &db, 4, "BT dB");
        // Fewer pairs than dimensions, as in training (128 pairs of 2048), and the loss
        // against its definition over C.
        let (n2, p2) = (4, 9);
        let (a2, b2) = (data(n2, p2, 21), data(n2, p2, 22));
        let (l2, da2, db2) = barlow_twins(&a2, &b2, p2, 0.3);
        check(
            &|x| barlow_twins(x, &b2, p2, 0.3).0,
            &a2,
            &da2,
            23,
            "BT dA, n < p",
        );
        check(
            &|x| barlow_twins(&a2, x, p2, 0.3).0,
            &b2,
            &db2,
            24,
            "BT dB, n < p",
        );
        let (ah, bh) = (standardise(&a2, p2).0, standardise(&b2, p2).0);
        let mut want = 0.0f32;
        for i in 0..p2 {
            for j in 0..p2 {
                let c: f32 = (0..n2)
                    .map(|k| ah[k * p2 + i] * bh[k * p2 + j])
                    .sum::<f32>()
                    / n2 as f32;
                want += if i == j {
                    (c - 1.0).powi(2)
                } else {
                    0.3 * c * c
                };
            }
        }
        assert!((l2 - want).abs() < 1e-4 * want.max(1.0), "{l2} vs {want}");
        // Identical twins without the off-diagonal term: C_ii = (n - 1) / n (unbiased
        // std), so the loss is p / n^2.
        let (l0, _, _) = barlow_twins(&a, &a, p, 0.0);
        let expect = p as f32 / (n * n) as f32;
        assert!((l0 - expect).abs() < 1e-4, "{l0} vs {expect}");
    }

    #[test]
    fn nt_xent_gradient() {
        let (n, p) = (4, 6);
        let (a, b) = (data(n, p, 5), data(n, p, 6));
        let (_, da, db) = nt_xent(&a, &b, p, 0.5);
        check(&|x| nt_xent(x, &b, p, 0.5).0, &a, &da, 7, "NT-Xent dA");
        check(&|x| nt_xent(&a, x, p, 0.5).0, &b, &db, 8, "NT-Xent dB");
        // Matching pairs score lower than shuffled ones.
        let (matched, _, _) = nt_xent(&a, &a, p, 0.5);
        let (random, _, _) = nt_xent(&a, &b, p, 0.5);
        assert!(matched < random);
    }

    #[test]
    fn siglip_gradient() {
        let (n, p) = (5, 4);
        let (a, b) = (data(n, p, 9), data(n, p, 10));
        let s = [1.2f32, -0.7];
        let (_, da, db, ds) = siglip(&a, &b, p, s);
        check(&|x| siglip(x, &b, p, s).0, &a, &da, 11, "SigLIP dA");
        check(&|x| siglip(&a, x, p, s).0, &b, &db, 12, "SigLIP dB");
        check(
            &|x| siglip(&a, &b, p, [x[0], x[1]]).0,
            &s,
            &ds,
            13,
            "SigLIP scalars",
        );
    }

    #[test]
    fn triplet_gradient_and_value() {
        let p = 5;
        let labels = [0u32, 0, 1, 1, 2, 0];
        let x = data(labels.len(), p, 14);
        let r = Regulariser::Triplet { margin: 0.5 }.loss(&x, p, &labels, [0.0; 2]);
        assert!(r.loss > 0.0);
        let f = |y: &[f32]| {
            Regulariser::Triplet { margin: 0.5 }
                .loss(y, p, &labels, [0.0; 2])
                .loss
        };
        check(&f, &x, &r.d_embed, 15, "triplet");
        // Well separated clusters pay nothing.
        let mut sep = vec![0.0f32; labels.len() * p];
        for (i, &l) in labels.iter().enumerate() {
            sep[i * p + l as usize] = 1.0;
        }
        let r = Regulariser::Triplet { margin: 0.5 }.loss(&sep, p, &labels, [0.0; 2]);
        assert_eq!(r.loss, 0.0);
    }

    #[test]
    fn pairs_are_the_first_two_of_each_cluster() {
        assert_eq!(first_pairs(&[3, 1, 3, 2, 1, 3, 7]), vec![[0, 2], [1, 4]]);
        let x = data(3, 4, 1);
        let r = Regulariser::BarlowTwins {
            off_diagonal: 0.005,
        }
        .loss(&x, 4, &[0, 1, 2], [0.0; 2]);
        assert_eq!(r.loss, 0.0, "no positives, no loss");
    }

    #[test]
    fn scattering_through_pairs_matches_finite_differences() {
        let p = 4;
        let labels = [0u32, 1, 0, 2, 1, 2, 0];
        let x = data(labels.len(), p, 20);
        for reg in [
            Regulariser::BarlowTwins {
                off_diagonal: 0.005,
            },
            Regulariser::NtXent { temperature: 0.3 },
            Regulariser::SigLip,
        ] {
            let s = [0.5, -1.0];
            let r = reg.loss(&x, p, &labels, s);
            check(
                &|y| reg.loss(y, p, &labels, s).loss,
                &x,
                &r.d_embed,
                21,
                &format!("{reg:?}"),
            );
        }
    }
}
