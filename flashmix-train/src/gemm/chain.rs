//! Products made as matrixmultiply makes them, on x86-64 with AVX2 and FMA, for kernels
//! that fuse a product with what is done to its outputs, or that keep its operands in
//! a layout of their own.
//!
//! matrixmultiply's FMA kernels (AVX2 with FMA, and AVX-512, which it picks on every
//! CPU that has them) make each element of `C = A B + beta C` as a chain of fused
//! multiply-adds over the inner dimension, in order, started at zero, one chain per
//! piece of [`KC`] inputs, each piece then added to the element (`beta C` for the
//! first, the sum so far after). [`x86::chain`] is that chain for a block of rows by
//! [`LANES`] outputs. A kernel that cuts its inner dimension into the same pieces and
//! adds them in the same order gets the same bits as matrixmultiply; each kernel's
//! tests compare the two (so they fail if matrixmultiply changes its kernels, or a
//! build sets its `MATMUL_SGEMM_KC`).

/// Outputs a chain makes side by side: two 8-wide registers.
pub(crate) const LANES: usize = 16;
/// matrixmultiply's f32 `kc`: a product's inner dimension is summed in pieces of this.
pub(crate) const KC: usize = 256;

/// Whether the kernels can run and match matrixmultiply: x86-64 with AVX2 and FMA,
/// where matrixmultiply runs an FMA kernel (with FMA but not AVX2, as on AMD's
/// Piledriver, it runs one without, whose sums round differently).
#[cfg(target_arch = "x86_64")]
pub(crate) fn supported() -> bool {
    use std::arch::is_x86_feature_detected as has;
    has!("avx") && has!("avx2") && has!("fma")
}

/// Whether the kernels can run: x86-64 with AVX2 and FMA.
#[cfg(not(target_arch = "x86_64"))]
pub(crate) fn supported() -> bool {
    false
}

/// `n` rounded up to whole chains of [`LANES`].
pub(crate) fn padded(n: usize) -> usize {
    n.div_ceil(LANES) * LANES
}

/// `x` (`n x d`, row-major) as panels of [`LANES`] rows, column by column: panel `p`
/// holds `x[16 p + lane][k]` at `(p d + k) 16 + lane`, zero past row `n`. The layout a
/// chain's vector operand reads 16 values at a time.
pub(crate) fn panels(x: &[f32], n: usize, d: usize) -> Vec<f32> {
    let mut out = vec![0.0; padded(n) * d];
    for (j, row) in x.chunks_exact(d).take(n).enumerate() {
        for (k, &v) in row.iter().enumerate() {
            out[((j / LANES) * d + k) * LANES + j % LANES] = v;
        }
    }
    out
}

#[cfg(target_arch = "x86_64")]
pub(crate) mod x86 {
    //! The chain and the kernels built on it; each caller has asserted the lengths the
    //! kernel relies on, and runs it only where the CPU has AVX and FMA.

    use super::LANES;
    use std::arch::x86_64::{
        __m256, _mm256_add_ps, _mm256_broadcast_ss, _mm256_fmadd_ps, _mm256_loadu_ps,
        _mm256_setzero_ps, _mm256_storeu_ps,
    };

    /// Rows a chain makes at once: 6 rows x 2 registers of accumulators, with two
    /// vector loads and a broadcast, fill 15 of the 16 registers.
    pub(crate) const ROWS: usize = 6;

    /// A chain's scalar operand, one value per row and step: row `i`, step `s` is
    /// `base[i * row + s * step]`. Rows from `rows` on read row `rows - 1` again
    /// (their sums are made and dropped), so a short block runs the same code.
    #[derive(Clone, Copy)]
    pub(crate) struct Scalars {
        pub base: *const f32,
        pub rows: usize,
        pub row: usize,
        pub step: usize,
    }

    /// For `i < N`: `acc_i = sum over s < steps of x(i, s) * v[s * vstep .. + 16]`, as
    /// fused multiply-adds in order of `s`, from zero.
    ///
    /// # Safety
    /// AVX and FMA are present; `x.rows >= 1`; every row below `x.rows` and step below
    /// `steps` lies inside the slice `x.base` comes from, and so do the 16 values at
    /// `v` of every step.
    #[target_feature(enable = "avx,fma")]
    #[inline]
    pub(crate) unsafe fn chain<const N: usize>(
        x: Scalars,
        v: *const f32,
        vstep: usize,
        steps: usize,
    ) -> [[__m256; 2]; N] {
        // SAFETY: the caller's contract.
        unsafe {
            let rows: [*const f32; N] =
                std::array::from_fn(|i| x.base.add(i.min(x.rows - 1) * x.row));
            let mut acc = [[_mm256_setzero_ps(); 2]; N];
            for s in 0..steps {
                let v0 = _mm256_loadu_ps(v.add(s * vstep));
                let v1 = _mm256_loadu_ps(v.add(s * vstep + 8));
                for (acc, r) in acc.iter_mut().zip(rows) {
                    let xs = _mm256_broadcast_ss(&*r.add(s * x.step));
                    acc[0] = _mm256_fmadd_ps(xs, v0, acc[0]);
                    acc[1] = _mm256_fmadd_ps(xs, v1, acc[1]);
                }
            }
            acc
        }
    }

    /// A chain's 16 sums as values.
    ///
    /// # Safety
    /// AVX is present.
    #[target_feature(enable = "avx")]
    #[inline]
    pub(crate) unsafe fn to_array(acc: [__m256; 2]) -> [f32; LANES] {
        let mut out = [0.0; LANES];
        // SAFETY: two 8-wide stores into the 16 values of `out`.
        unsafe {
            _mm256_storeu_ps(out.as_mut_ptr(), acc[0]);
            _mm256_storeu_ps(out[8..].as_mut_ptr(), acc[1]);
        }
        out
    }

    /// Adds the first `rows` sums of a chain, `cols` lanes of each, to the rows of
    /// `out` that start at `first` and follow `stride` apart.
    ///
    /// # Safety
    /// AVX is present.
    #[target_feature(enable = "avx")]
    #[inline]
    pub(crate) unsafe fn add_to<const N: usize>(
        acc: &[[__m256; 2]; N],
        (rows, cols): (usize, usize),
        out: &mut [f32],
        (first, stride): (usize, usize),
    ) {
        for (i, acc) in acc[..rows].iter().enumerate() {
            let o = &mut out[first + i * stride..][..cols];
            if cols == LANES {
                // SAFETY: AVX is present, and `o` holds the 16 values loaded and stored.
                unsafe {
                    let p = o.as_mut_ptr();
                    _mm256_storeu_ps(p, _mm256_add_ps(_mm256_loadu_ps(p), acc[0]));
                    _mm256_storeu_ps(p.add(8), _mm256_add_ps(_mm256_loadu_ps(p.add(8)), acc[1]));
                }
            } else {
                // SAFETY: AVX is present.
                let sums = unsafe { to_array(*acc) };
                o.iter_mut().zip(sums).for_each(|(o, s)| *o += s);
            }
        }
    }
}
