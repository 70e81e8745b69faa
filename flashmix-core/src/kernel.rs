//! The int8 layers' exact dot products, as a trait through which a target may supply
//! its own machine code for them.
//!
//! Every multiply-add of an int8 model is in these dot products (see [`crate::linear`]).
//! The core computes them in safe, portable Rust, which the compiler vectorises on x86
//! and turns into the Cortex-M7's dual multiply-accumulate (`SMLAD`) one batch row at a
//! time. A board can do better with instructions the core cannot name without `unsafe`
//! (two batch rows per pass over a weight row, 64-bit loads): it implements
//! [`DotKernel`] and hands it to [`crate::Regressor::with_kernel`]. The sums are exact
//! integers, so any correct kernel gives the same poses bit for bit; [`self_test`]
//! compares a kernel with [`Portable`] over every length, batch and alignment the trait
//! allows, before a board trusts it.

/// Exact integer dot products of weights (widened to 16 bits, or i8 as stored) and
/// 16-bit input codes.
///
/// A kernel must give, for every input, the sums [`Portable`] gives: each product
/// exact, summed in `i32` (which the int8 layers never overflow: their codes are at
/// most 255 in magnitude, their weights 127, see [`crate::quant`]). Slices may be of any
/// length, including zero, and start at any address their type allows (any byte for i8
/// weights). A kernel is `Sync`: a host shares one regressor across threads.
pub trait DotKernel: core::fmt::Debug + Sync {
    /// One weight row `w` against each of the `out.len()` rows of `x`, each `w.len()`
    /// long and stored one after the other: `out[i] = sum over k of w[k] * x[i * w.len() + k]`.
    /// `x` holds at least `out.len() * w.len()` codes.
    fn dots(&self, w: &[i16], x: &[i16], out: &mut [i32]);

    /// The `out.len()` rows of i8 weights (as stored, a byte each) in `w`, each
    /// `x.len()` long and stored one after the other, against one row of codes `x`:
    /// `out[r] = sum over k of (w[r * x.len() + k] as i8) * x[k]`. `w` holds at least
    /// `out.len() * x.len()` bytes. The int8 layers use it for a batch of fewer than
    /// [`crate::linear::WIDEN_BATCH`] rows (on 32-bit Arm, the pose predictor's one
    /// vector), where widening each weight row first costs more than it saves. The
    /// provided method is the portable one.
    fn dots_i8(&self, w: &[u8], x: &[i16], out: &mut [i32]) {
        if x.is_empty() {
            out.fill(0);
            return;
        }
        for (o, wr) in out.iter_mut().zip(w.chunks_exact(x.len())) {
            *o = dot_i8_i16(wr, x);
        }
    }
}

/// The core's own dot products, the reference every kernel must equal.
#[derive(Clone, Copy, Debug, Default)]
pub struct Portable;

impl DotKernel for Portable {
    fn dots(&self, w: &[i16], x: &[i16], out: &mut [i32]) {
        if w.is_empty() {
            out.fill(0);
            return;
        }
        for (o, xr) in out.iter_mut().zip(x.chunks_exact(w.len())) {
            *o = dot_i16(w, xr);
        }
    }
}

/// Where a kernel first disagreed with [`Portable`] in [`self_test`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct KernelMismatch {
    /// The row length (weights per row).
    pub len: usize,
    /// The batch rows of that call.
    pub rows: usize,
    /// 0 for rows at an 8-byte aligned start, 1 for rows one 16-bit value past it (and
    /// i8 weights three bytes past it).
    pub offset: usize,
    /// Whether it was [`DotKernel::dots_i8`] (else [`DotKernel::dots`]).
    pub i8_weights: bool,
}

impl core::fmt::Display for KernelMismatch {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        let which = if self.i8_weights { "dots_i8" } else { "dots" };
        write!(
            f,
            "the dot-product kernel's {which} differs from the portable sum for rows of {} \
             values, a batch of {} at offset {}",
            self.len, self.rows, self.offset
        )
    }
}

/// Longest row [`self_test`] tries: every length up to it, so that each unrolled block
/// size and every tail shorter than it are covered.
pub const SELF_TEST_LEN: usize = 67;

/// Compares `kernel` with [`Portable`] on pseudo-random codes over the full range
/// (weights in -127..=127, codes in -255..=255, the extremes included) for every row
/// length up to [`SELF_TEST_LEN`], batches of zero to five rows (so a kernel that takes
/// rows two at a time meets two pairs and an odd row), and rows starting at either
/// parity of 16-bit offset (so 4-byte aligned and not). About 70 k multiply-adds of
/// each kernel, on the stack; `Err` names the first disagreement.
pub fn self_test(kernel: &dyn DotKernel) -> Result<(), KernelMismatch> {
    const ROWS: usize = 5;
    // 8-byte aligned, so that offset 0 is aligned for any load a kernel makes.
    #[repr(align(8))]
    struct Aligned<T>(T);
    let mut wa = Aligned([0i16; SELF_TEST_LEN + 1]);
    let mut xa = Aligned([0i16; ROWS * SELF_TEST_LEN + 1]);
    let (w, x) = (&mut wa.0, &mut xa.0);
    let mut wb = [0u8; ROWS * SELF_TEST_LEN + 3];
    let mut seed = 0x9e37_79b9u32;
    let mut next = |m: i32| {
        seed = seed.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
        ((seed >> 8) % (2 * m as u32 + 1)) as i32 - m
    };
    for (i, v) in w.iter_mut().enumerate() {
        *v = if i % 11 == 3 { -127 } else { next(127) as i16 };
    }
    for (i, v) in x.iter_mut().enumerate() {
        *v = if i % 13 == 5 { -255 } else { next(255) as i16 };
    }
    for (i, b) in wb.iter_mut().enumerate() {
        *b = if i % 7 == 2 {
            -127i8 as u8
        } else {
            next(127) as i8 as u8
        };
    }
    for len in 0..=SELF_TEST_LEN {
        for offset in 0..2 {
            let wr = &w[offset..offset + len];
            let mismatch = |rows, i8_weights| KernelMismatch {
                len,
                rows,
                offset,
                i8_weights,
            };
            for rows in 0..=ROWS {
                let xs = &x[offset..offset + rows * len];
                let (mut got, mut want) = ([i32::MIN; ROWS], [0i32; ROWS]);
                kernel.dots(wr, xs, &mut got[..rows]);
                Portable.dots(wr, xs, &mut want[..rows]);
                if got[..rows] != want[..rows] {
                    return Err(mismatch(rows, false));
                }
                // i8 weights at an odd byte, or aligned, against one row of codes.
                let (wi, xs) = (
                    &wb[3 * offset..3 * offset + rows * len],
                    &x[offset..offset + len],
                );
                let (mut got, mut want) = ([i32::MIN; ROWS], [0i32; ROWS]);
                kernel.dots_i8(wi, xs, &mut got[..rows]);
                Portable.dots_i8(wi, xs, &mut want[..rows]);
                if got[..rows] != want[..rows] {
                    return Err(mismatch(rows, true));
                }
            }
        }
    }
    Ok(())
}

/// Exact dot product in i32 of i8 weights (as stored) with input codes, for short
/// batches; the same sum as [`dot_i16`] of the widened weights. Summed four products at
/// a time, which LLVM unrolls to sixteen a loop on the M7 (the predictor's 1 M
/// multiply-adds: 5.0 M -> 3.8 M instructions against a plain running sum). It has
/// [`dot_i16`]'s shape (the tail, then whole blocks); one generic function for both,
/// taking the block's sum as a closure, gave the same results but cost aggregation one
/// instruction more per dot product on the M7 (31.29 M against 31.22 M a scan), so
/// each is written out.
#[inline(always)]
pub(crate) fn dot_i8_i16(w: &[u8], x: &[i16]) -> i32 {
    let mul = |a: u8, b: i16| a as i8 as i32 * b as i32;
    let (wc, xc) = (w.chunks_exact(4), x.chunks_exact(4));
    let tail: i32 = wc
        .remainder()
        .iter()
        .zip(xc.remainder())
        .map(|(&a, &b)| mul(a, b))
        .sum();
    let mut acc = tail;
    for (a, b) in wc.zip(xc) {
        acc += (mul(a[0], b[0]) + mul(a[1], b[1])) + (mul(a[2], b[2]) + mul(a[3], b[3]));
    }
    acc
}

/// Exact dot product in i32 of widened i8 weights with input codes (at most 255 in
/// magnitude, see [`crate::quant::Codes`]); no overflow below 66 k inputs. A sum of 16-bit
/// products is the pattern the compiler turns into `SMLAD` on a Cortex-M7 (two
/// multiply-adds an instruction) and `pmaddwd` on x86.
#[inline(always)]
pub(crate) fn dot_i16(w: &[i16], x: &[i16]) -> i32 {
    const BLOCK: usize = 8;
    let mul = |a: i16, b: i16| a as i32 * b as i32;
    let (wc, xc) = (w.chunks_exact(BLOCK), x.chunks_exact(BLOCK));
    // Blocks of adjacent pairs, the shape the M7's dual multiply-accumulate is matched
    // from, unrolled so that the loop's own instructions are spread over eight. Each
    // block's sum is a tree of its four pairs: as a running sum LLVM paired lanes 1-2,
    // 3-4, ... instead and left two products of each block on `SMLABB`.
    let tail: i32 = wc
        .remainder()
        .iter()
        .zip(xc.remainder())
        .map(|(&a, &b)| mul(a, b))
        .sum();
    let mut acc = tail;
    for (a, b) in wc.zip(xc) {
        let pair = |k: usize| mul(a[k], b[k]) + mul(a[k + 1], b[k + 1]);
        acc += (pair(0) + pair(2)) + (pair(4) + pair(6));
    }
    acc
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::string::ToString;

    #[test]
    fn the_portable_kernel_passes_its_own_self_test() {
        assert_eq!(self_test(&Portable), Ok(()));
    }

    /// A kernel that drops the last product of every row longer than 40.
    #[derive(Debug)]
    struct DropsTail;
    impl DotKernel for DropsTail {
        fn dots(&self, w: &[i16], x: &[i16], out: &mut [i32]) {
            let n = if w.len() > 40 { w.len() - 1 } else { w.len() };
            Portable.dots(w, x, out);
            if n < w.len() {
                for (o, xr) in out.iter_mut().zip(x.chunks_exact(w.len())) {
                    *o -= w[n] as i32 * xr[n] as i32;
                }
            }
        }
    }

    #[test]
    fn a_kernel_that_loses_a_product_fails_the_self_test() {
        let e = self_test(&DropsTail).unwrap_err();
        assert_eq!((e.len, e.rows, e.offset, e.i8_weights), (41, 1, 0, false));
        assert!(e.to_string().contains("rows of 41 values"), "{e}");
    }

    /// A kernel whose i8 dot products take the weights as unsigned.
    #[derive(Debug)]
    struct UnsignedI8;
    impl DotKernel for UnsignedI8 {
        fn dots(&self, w: &[i16], x: &[i16], out: &mut [i32]) {
            Portable.dots(w, x, out)
        }
        fn dots_i8(&self, w: &[u8], x: &[i16], out: &mut [i32]) {
            for (o, wr) in out.iter_mut().zip(w.chunks_exact(x.len().max(1))) {
                *o = wr.iter().zip(x).map(|(&a, &b)| a as i32 * b as i32).sum();
            }
        }
    }

    #[test]
    fn a_wrong_i8_dot_fails_the_self_test() {
        let e = self_test(&UnsignedI8).unwrap_err();
        assert!(e.i8_weights, "{e:?}");
    }
}
