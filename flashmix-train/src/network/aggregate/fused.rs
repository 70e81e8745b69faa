//! The aggregation's products on x86-64 with AVX2 and FMA, fused with what is done to
//! their outputs. Forward, each pre-activation `z = a . w + b` is made in registers,
//! rectified and added to its pooled sum, and its sign packed into the ReLU mask, so the
//! `M x l` pre-activations never reach memory. Backward, a tile's gradient `dz` is made
//! from the mask a piece at a time, and its two products (the weight gradient `dz^T a`
//! and the input gradient `dz W`) read the weights from panels packed once per step,
//! not once per product.
//!
//! Every value is the same bits as the unfused path's (matrixmultiply): the products
//! are [`crate::gemm::chain`]'s chains, cut into the same pieces and added in the same
//! order, and the rectified values are added to the pooled sums token by token, as the
//! unfused loop does. The tests compare each product with matrixmultiply's.

use super::mask;
use crate::gemm::chain::{KC, LANES, padded, panels, supported};

/// The aggregation's weights, packed for the kernels, and its bias. Elsewhere than on
/// x86-64 none is ever made ([`Panels::new`] says `None`), so its fields go unread there.
#[cfg_attr(not(target_arch = "x86_64"), allow(dead_code))]
pub(crate) struct Panels {
    /// Forward: panel `p` holds outputs `16 p .. 16 p + 16`, input by input
    /// (`d x 16`), the last panel padded with zeros.
    by_input: Vec<f32>,
    /// Backward: panel `q` holds inputs `16 q .. 16 q + 16`, output by output
    /// (`l x 16`), the last panel padded with zeros.
    by_output: Vec<f32>,
    /// The bias, padded to whole panels.
    bias: Vec<f32>,
    l: usize,
    d: usize,
}

impl Panels {
    /// The panels of `weight` (`l x d`, row-major) and `bias`, or `None` where the CPU
    /// lacks AVX2 or FMA or `d` is past [`KC`] (then the unfused path runs).
    pub fn new(weight: &[f32], bias: &[f32], l: usize, d: usize) -> Option<Panels> {
        if !supported() || d == 0 || l == 0 || d > KC || weight.len() < l * d {
            return None;
        }
        let by_input = panels(weight, l, d);
        let mut by_output = vec![0.0; l * padded(d)];
        for (j, row) in weight.chunks_exact(d).take(l).enumerate() {
            for (k, &w) in row.iter().enumerate() {
                by_output[((k / LANES) * l + j) * LANES + k % LANES] = w;
            }
        }
        let mut padded_bias = vec![0.0; padded(l)];
        padded_bias[..l].copy_from_slice(&bias[..l]);
        Some(Panels {
            by_input,
            by_output,
            bias: padded_bias,
            l,
            d,
        })
    }

    /// Forward over the tokens of `a` (`n x d`): `pooled[j] += max(z_tj, 0)` token by
    /// token, in order, and bit `j` of token `t`'s `words` words set where `z_tj > 0`
    /// (`bits` holds zeros there on entry).
    pub fn relu_pool(&self, a: &[f32], pooled: &mut [f32], bits: &mut [u64], words: usize) {
        let n = a.len() / self.d;
        assert!(
            pooled.len() >= self.l && bits.len() >= n * words && words * 64 >= padded(self.l),
            "aggregation kernel operands too short"
        );
        #[cfg(target_arch = "x86_64")]
        // SAFETY: `new` made `self` only where the CPU has AVX and FMA, and the lengths
        // the kernel relies on are asserted above.
        unsafe {
            x86::relu_pool(self, a, n, pooled, bits, words)
        }
        #[cfg(not(target_arch = "x86_64"))]
        unreachable!("panels are made only on x86-64");
    }

    /// Backward over one tile of `n <= KC` tokens `a` (`n x d`), from their mask
    /// (`words` words a token) and `dp`, the pooled gradient over M: with `dz` the
    /// pre-activations' gradient (`dp` where the ReLU was on, else zero),
    /// `gw += dz^T a`, `gb += ` each row of `dz` in order, and `da = dz W`
    /// (overwritten).
    ///
    /// `dz` is made a piece of [`KC`] outputs at a time (the pieces in which the input
    /// gradient's inner dimension is summed) into `scratch`, 278 KB, so that it is
    /// still in L2 when both products read it; a whole tile's (1 MB at l = 1024) was
    /// not. Its rows are one panel longer than the piece: at a power-of-two length
    /// the weight gradient's reads down a column all fell in one set of the L1 cache.
    #[allow(clippy::too_many_arguments)]
    pub fn backward_tile(
        &self,
        bits: &[u64],
        words: usize,
        dp: &[f32],
        a: &[f32],
        (gw, gb): (&mut [f32], &mut [f32]),
        da: &mut [f32],
        scratch: &mut Vec<f32>,
    ) {
        let (l, d) = (self.l, self.d);
        let n = a.len() / d;
        let fits = bits.len() >= n * words && words * 64 >= l && dp.len() >= l;
        assert!(
            n <= KC && fits && da.len() >= n * d && gw.len() >= l * d && gb.len() >= l,
            "aggregation kernel operands too short"
        );
        da[..n * d].iter_mut().for_each(|v| *v = 0.0);
        let row = KC + LANES;
        scratch.resize(n * row, 0.0);
        for j in (0..l).step_by(KC) {
            let len = (l - j).min(KC);
            let dz = &mut scratch[..n * row];
            for (zr, br) in dz.chunks_exact_mut(row).zip(bits.chunks_exact(words)) {
                mask::select(&br[j / 64..], &dp[j..j + len], &mut zr[..len]);
            }
            for zr in dz.chunks_exact(row) {
                gb[j..j + len].iter_mut().zip(zr).for_each(|(g, v)| *g += v);
            }
            self.piece_products(&Piece { dz, row, j, len, n }, a, gw, da);
        }
    }

    /// Both products of one piece: `gw += dz^T a` and `da += dz W`.
    #[cfg(target_arch = "x86_64")]
    fn piece_products(&self, piece: &Piece<'_>, a: &[f32], gw: &mut [f32], da: &mut [f32]) {
        // SAFETY: as in `relu_pool`; `backward_tile` asserted the lengths.
        unsafe {
            x86::weight_grad(self, piece, a, gw);
            x86::input_grad(self, piece, da);
        }
    }

    #[cfg(not(target_arch = "x86_64"))]
    fn piece_products(&self, _: &Piece<'_>, _: &[f32], _: &mut [f32], _: &mut [f32]) {
        unreachable!("panels are made only on x86-64");
    }
}

/// One piece of a tile's pre-activation gradient: outputs `j .. j + len` of `n`
/// tokens, token `t`'s at `dz[t * row ..][.. len]` (read by the x86-64 kernels only).
#[cfg_attr(not(target_arch = "x86_64"), allow(dead_code))]
struct Piece<'z> {
    dz: &'z [f32],
    row: usize,
    j: usize,
    len: usize,
    n: usize,
}

#[cfg(target_arch = "x86_64")]
mod x86 {
    //! The kernels. Each is called once its caller has asserted the lengths it relies
    //! on, and only where the CPU has AVX and FMA.

    use super::{LANES, Panels, Piece, padded};
    use crate::gemm::chain::x86::{ROWS, Scalars, add_to, chain, to_array};
    use std::arch::x86_64::{
        _CMP_GT_OQ, _mm256_add_ps, _mm256_cmp_ps, _mm256_loadu_ps, _mm256_max_ps,
        _mm256_movemask_ps, _mm256_setzero_ps,
    };

    /// See [`Panels::relu_pool`].
    #[target_feature(enable = "avx,fma")]
    pub(super) unsafe fn relu_pool(
        p: &Panels,
        a: &[f32],
        n: usize,
        pooled: &mut [f32],
        bits: &mut [u64],
        words: usize,
    ) {
        let d = p.d;
        // SAFETY: rows stay below `n` and steps below `d`, inside `a` (`n x d`); each
        // panel holds `d x 16` values; the mask words and pooled sums written are
        // inside the lengths `relu_pool` asserted.
        unsafe {
            let zero = _mm256_setzero_ps();
            for (j, w) in p.by_input.chunks_exact(d * LANES).enumerate() {
                let b = [0, 8].map(|o| _mm256_loadu_ps(p.bias[j * LANES + o..].as_ptr()));
                let (word, shift) = (j / 4, 16 * (j % 4));
                let mut sums = [zero; 2];
                for t in (0..n).step_by(ROWS) {
                    let rows = (n - t).min(ROWS);
                    let x = Scalars {
                        base: a[t * d..].as_ptr(),
                        rows,
                        row: d,
                        step: 1,
                    };
                    let acc = chain::<ROWS>(x, w.as_ptr(), LANES, d);
                    for (i, acc) in acc[..rows].iter().enumerate() {
                        let z = [_mm256_add_ps(acc[0], b[0]), _mm256_add_ps(acc[1], b[1])];
                        sums[0] = _mm256_add_ps(sums[0], _mm256_max_ps(z[0], zero));
                        sums[1] = _mm256_add_ps(sums[1], _mm256_max_ps(z[1], zero));
                        let positive = z.map(|z| _mm256_cmp_ps::<_CMP_GT_OQ>(z, zero));
                        let lo = _mm256_movemask_ps(positive[0]) as u64;
                        let hi = _mm256_movemask_ps(positive[1]) as u64;
                        bits[(t + i) * words + word] |= (lo | hi << 8) << shift;
                    }
                }
                let first = j * LANES;
                let valid = (p.l - first).min(LANES);
                let sums = to_array(sums);
                let out = &mut pooled[first..first + valid];
                out.iter_mut().zip(sums).for_each(|(o, s)| *o += s);
            }
        }
    }

    /// `gw += dz^T a` for the piece's outputs: output `(j, k)` is one chain over the
    /// tile's `n <= KC` tokens, added to the gradient so far; chains of 6 outputs `j`
    /// (read across a row of `dz`) by 16 inputs `k` (a row of `a`, which a chain
    /// reads 16 values at a time, so a `d` short of whole panels is first copied into
    /// rows padded with zeros).
    #[target_feature(enable = "avx,fma")]
    pub(super) unsafe fn weight_grad(p: &Panels, z: &Piece<'_>, a: &[f32], gw: &mut [f32]) {
        let (d, n) = (p.d, z.n);
        let dp = padded(d);
        let copy;
        let a = if dp == d {
            a
        } else {
            let mut padded_rows = vec![0.0; n * dp];
            for (o, r) in padded_rows.chunks_exact_mut(dp).zip(a.chunks_exact(d)) {
                o[..d].copy_from_slice(r);
            }
            copy = padded_rows;
            &copy
        };
        for j in (0..z.len).step_by(ROWS) {
            let rows = (z.len - j).min(ROWS);
            for k in (0..d).step_by(LANES) {
                let cols = (d - k).min(LANES);
                let x = Scalars {
                    base: z.dz[j..].as_ptr(),
                    rows,
                    row: 1,
                    step: z.row,
                };
                // SAFETY: rows stay below `len - j` and steps below `n`, inside `dz`
                // (`n x row`, `len <= row`); each step reads 16 values of a row of `a`
                // (`n x dp`, `k + 16 <= dp`); AVX and FMA are present.
                unsafe {
                    let acc = chain::<ROWS>(x, a[k..].as_ptr(), dp, n);
                    add_to(&acc, (rows, cols), gw, ((z.j + j) * d + k, d));
                }
            }
        }
    }

    /// `da += dz W` for the piece: output `(t, k)` gains one chain over the piece's
    /// outputs `j`; chains of 6 tokens by 16 inputs `k`.
    #[target_feature(enable = "avx,fma")]
    pub(super) unsafe fn input_grad(p: &Panels, z: &Piece<'_>, da: &mut [f32]) {
        let (l, d) = (p.l, p.d);
        for (q, w) in p.by_output.chunks_exact(l * LANES).enumerate() {
            let cols = (d - q * LANES).min(LANES);
            for t in (0..z.n).step_by(ROWS) {
                let rows = (z.n - t).min(ROWS);
                let x = Scalars {
                    base: z.dz[t * z.row..].as_ptr(),
                    rows,
                    row: z.row,
                    step: 1,
                };
                // SAFETY: rows stay below `n - t` and steps below `len`, inside `dz`
                // (`n x row`); each step reads 16 of the panel's `l x 16` values
                // (`j + len <= l`); AVX and FMA are present.
                unsafe {
                    let acc = chain::<ROWS>(x, w[z.j * LANES..].as_ptr(), LANES, z.len);
                    add_to(&acc, (rows, cols), da, (t * d + q * LANES, d));
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::gemm::{Op, gemm};

    fn values(n: usize, f: f32) -> Vec<f32> {
        (0..n).map(|i| (i as f32 * f).sin()).collect()
    }

    fn same(x: &[f32], y: &[f32]) -> bool {
        x.len() == y.len() && x.iter().zip(y).all(|(a, b)| a.to_bits() == b.to_bits())
    }

    #[test]
    fn forward_equals_the_unfused_product_bit_for_bit() {
        // Full and short token blocks, a padded last panel, the reference's d = 32,
        // pre-activations that are exactly zero (a zero token, a zero bias) and NaN.
        for (n, l, d) in [(1, 16, 1), (13, 70, 8), (100, 1024, 32), (7, 33, 256)] {
            let w = values(l * d, 0.731);
            let mut bias = values(l, 0.37);
            bias[0] = 0.0;
            let mut a = values(n * d, 0.177);
            a[..d].iter_mut().for_each(|v| *v = 0.0);
            if n > 2 {
                a[2 * d] = f32::NAN;
            }
            let Some(panels) = Panels::new(&w, &bias, l, d) else {
                eprintln!("no AVX2 and FMA here: the unfused path runs, nothing to compare");
                return;
            };
            let words = l.div_ceil(64);
            let (mut pooled, mut bits) = (vec![0.0; l], vec![0u64; n * words]);
            panels.relu_pool(&a, &mut pooled, &mut bits, words);

            let mut z: Vec<f32> = (0..n).flat_map(|_| bias.iter().copied()).collect();
            gemm(n, d, l, 1.0, &a, Op::N, &w, Op::T, 1.0, &mut z);
            let mut want_pooled = vec![0.0; l];
            let mut want_bits = vec![0u64; n * words];
            for (t, zr) in z.chunks_exact(l).enumerate() {
                for (j, (p, &v)) in want_pooled.iter_mut().zip(zr).enumerate() {
                    *p += v.max(0.0);
                    want_bits[t * words + j / 64] |= u64::from(v > 0.0) << (j % 64);
                }
            }
            assert!(
                same(&pooled, &want_pooled),
                "pooled sums, n {n} l {l} d {d}"
            );
            assert_eq!(bits, want_bits, "mask, n {n} l {l} d {d}");
        }
    }

    #[test]
    fn backward_equals_the_unfused_products_bit_for_bit() {
        // l past one and several pieces of KC, and not a multiple of 16 or 64; d short
        // of a panel, across one, and the reference's 32; tiles of one token to KC,
        // with the ReLU off at about a third of the pre-activations.
        for (n, l, d) in [(1, 16, 1), (13, 600, 20), (KC, 1024, 32), (40, 70, 8)] {
            let w = values(l * d, 0.731);
            let a = values(n * d, 0.177);
            let dp = values(l, 0.53);
            let words = l.div_ceil(64);
            let on = |t: usize, j: usize| (t * 7 + j * 13) % 3 != 0;
            let mut bits = vec![0u64; n * words];
            let mut dz = vec![0.0; n * l];
            for t in 0..n {
                for j in (0..l).filter(|&j| on(t, j)) {
                    bits[t * words + j / 64] |= 1 << (j % 64);
                    dz[t * l + j] = dp[j];
                }
            }
            let Some(panels) = Panels::new(&w, &vec![0.0; l], l, d) else {
                eprintln!("no AVX2 and FMA here: the unfused path runs, nothing to compare");
                return;
            };
            let gw0 = values(l * d, 0.29);
            let gb0 = values(l, 0.41);
            let (mut gw, mut gb, mut da) = (gw0.clone(), gb0.clone(), vec![7.0; n * d]);
            let mut scratch = vec![3.0; 5];
            let grads = (&mut gw[..], &mut gb[..]);
            panels.backward_tile(&bits, words, &dp, &a, grads, &mut da, &mut scratch);

            let (mut want_gw, mut want_gb, mut want_da) = (gw0, gb0, vec![7.0; n * d]);
            gemm(l, n, d, 1.0, &dz, Op::T, &a, Op::N, 1.0, &mut want_gw);
            for r in dz.chunks_exact(l) {
                want_gb.iter_mut().zip(r).for_each(|(g, v)| *g += v);
            }
            gemm(n, l, d, 1.0, &dz, Op::N, &w, Op::N, 0.0, &mut want_da);
            assert!(same(&gw, &want_gw), "weight gradient, n {n} l {l} d {d}");
            assert!(same(&gb, &want_gb), "bias gradient, n {n} l {l} d {d}");
            assert!(same(&da, &want_da), "input gradient, n {n} l {l} d {d}");
        }
    }

    #[test]
    fn inner_dimensions_past_kc_take_the_unfused_path() {
        let (l, d) = (16, KC + 1);
        assert!(Panels::new(&vec![0.0; l * d], &[0.0; 16], l, d).is_none());
    }
}
