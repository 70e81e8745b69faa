//! Matrix products for the trainer, over `matrixmultiply` (runtime-dispatched SIMD
//! kernels). Matrices are row-major slices; a transpose is a stride, so no copy is ever
//! made.

pub(crate) mod chain;

use rayon::prelude::*;

/// How an operand of [`gemm`] is read.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Op {
    /// As stored.
    N,
    /// Transposed.
    T,
}

/// Products of at least this many multiply-adds, called from outside rayon's pool, are
/// split by rows of `C` across its threads.
const PARALLEL_MACS: usize = 1 << 22;

/// Elements per piece of a scaled product's scaling, run in parallel.
const SCALE_PIECE: usize = 1 << 15;

/// `C = alpha * op(A) * op(B) + beta * C`, where `op(A)` is `m x k` and `op(B)` is
/// `k x n`, all row-major: `A` is stored `m x k` (or `k x m` for [`Op::T`]), `B` is stored
/// `k x n` (or `n x k`), `C` is `m x n`.
///
/// A large product called from outside rayon's pool (a whole batch's layer, not one
/// sample's inside a parallel loop) runs on all of the pool's threads, each on its own
/// rows of `C`. Every element is still the same sum in the same order, so the result
/// does not depend on the number of threads. Called from a rayon worker (inside a
/// parallel loop, or a caller's `ThreadPool::install`), a product stays on its thread:
/// splitting the per-sample products of a parallel loop as well was slower (255 against
/// 282 samples a second in the training step, M = 512).
#[allow(clippy::too_many_arguments)]
pub fn gemm(
    m: usize,
    k: usize,
    n: usize,
    alpha: f32,
    a: &[f32],
    ta: Op,
    b: &[f32],
    tb: Op,
    beta: f32,
    c: &mut [f32],
) {
    assert!(
        a.len() >= m * k && b.len() >= k * n && c.len() >= m * n,
        "gemm operand too short"
    );
    let (rsa, csa) = match ta {
        Op::N => (k, 1),
        Op::T => (1, m),
    };
    let (rsb, csb) = match tb {
        Op::N => (n, 1),
        Op::T => (1, k),
    };
    let c = &mut c[..m * n];
    if alpha != 1.0 {
        // matrixmultiply scales the products of a whole tile of `C` and of a tile cut
        // short by its edge in two different roundings, so with `alpha` other than one
        // an element's bits would depend on where the rows are split across threads.
        // The product is made unscaled and scaled after.
        let mut ab = vec![0.0; m * n];
        gemm(m, k, n, 1.0, a, ta, b, tb, 0.0, &mut ab);
        let scale = |c: &mut [f32], ab: &[f32]| {
            for (c, &v) in c.iter_mut().zip(ab) {
                *c = if beta == 0.0 {
                    alpha * v
                } else {
                    alpha * v + beta * *c
                };
            }
        };
        if rayon::current_thread_index().is_some() {
            scale(c, &ab);
        } else {
            let pieces = c
                .par_chunks_mut(SCALE_PIECE)
                .zip(ab.par_chunks(SCALE_PIECE));
            pieces.for_each(|(c, ab)| scale(c, ab));
        }
        return;
    }
    let threads = rayon::current_num_threads();
    let small = threads < 2 || m < 2 * threads || m * k * n < PARALLEL_MACS;
    if small || rayon::current_thread_index().is_some() {
        strided(m, k, n, alpha, a, [rsa, csa], b, [rsb, csb], beta, c);
        return;
    }
    let rows = m.div_ceil(threads);
    c.par_chunks_mut(rows * n).enumerate().for_each(|(i, cp)| {
        let first = i * rows;
        let part = cp.len() / n;
        let a = &a[first * rsa..];
        strided(part, k, n, alpha, a, [rsa, csa], b, [rsb, csb], beta, cp);
    });
}

/// `C = alpha * A * B + beta * C` with `A` and `B` read through (row, column) strides
/// and `C` (`m x n`) row-major.
#[allow(clippy::too_many_arguments)]
fn strided(
    m: usize,
    k: usize,
    n: usize,
    alpha: f32,
    a: &[f32],
    [rsa, csa]: [usize; 2],
    b: &[f32],
    [rsb, csb]: [usize; 2],
    beta: f32,
    c: &mut [f32],
) {
    if m == 0 || n == 0 {
        return;
    }
    let last = |rows: usize, cols: usize, rs: usize, cs: usize| {
        if rows == 0 || cols == 0 {
            0
        } else {
            (rows - 1) * rs + (cols - 1) * cs + 1
        }
    };
    assert!(
        a.len() >= last(m, k, rsa, csa) && b.len() >= last(k, n, rsb, csb) && c.len() >= m * n,
        "gemm operand too short"
    );
    // SAFETY: every element the strides address lies inside its slice (asserted above),
    // and `c` does not alias `a` or `b` (Rust borrows).
    unsafe {
        matrixmultiply::sgemm(
            m,
            k,
            n,
            alpha,
            a.as_ptr(),
            rsa as isize,
            csa as isize,
            b.as_ptr(),
            rsb as isize,
            csb as isize,
            beta,
            c.as_mut_ptr(),
            n as isize,
            1,
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[allow(clippy::too_many_arguments)]
    fn naive(m: usize, k: usize, n: usize, a: &[f32], ta: Op, b: &[f32], tb: Op) -> Vec<f32> {
        let at = |i: usize, p: usize| match ta {
            Op::T => a[p * m + i],
            Op::N => a[i * k + p],
        };
        let bt = |p: usize, j: usize| match tb {
            Op::T => b[j * k + p],
            Op::N => b[p * n + j],
        };
        (0..m * n)
            .map(|ij| (0..k).map(|p| at(ij / n, p) * bt(p, ij % n)).sum())
            .collect()
    }

    #[test]
    fn a_product_split_across_threads_equals_the_serial_one_bit_for_bit() {
        // Above the split threshold, with a row count the threads do not divide evenly.
        let (m, k, n) = (333, 160, 96);
        assert!(m * k * n >= PARALLEL_MACS);
        let a: Vec<f32> = (0..m * k).map(|i| (i as f32 * 0.37).sin()).collect();
        let b: Vec<f32> = (0..k * n).map(|i| (i as f32 * 0.91).cos()).collect();
        let c0: Vec<f32> = (0..m * n).map(|i| (i as f32 * 0.13).sin()).collect();
        for ta in [Op::N, Op::T] {
            let mut split = c0.clone();
            gemm(m, k, n, 0.5, &a, ta, &b, Op::T, 1.0, &mut split);
            let mut serial = c0.clone();
            let sa = if ta == Op::N { [k, 1] } else { [1, m] };
            strided(m, k, n, 0.5, &a, sa, &b, [1, k], 1.0, &mut serial);
            let same = split
                .iter()
                .zip(&serial)
                .all(|(x, y)| x.to_bits() == y.to_bits());
            assert!(same, "{ta:?}");
        }
    }

    #[test]
    fn a_scaled_product_does_not_depend_on_the_split() {
        // An `alpha` that is not a power of two, and row counts whose split leaves tiles
        // cut short by an edge: matrixmultiply rounds those differently.
        let (m, k, n) = (40, 200, 64);
        let a: Vec<f32> = (0..m * k).map(|i| (i as f32 * 0.37).sin()).collect();
        let b: Vec<f32> = (0..k * n).map(|i| (i as f32 * 0.91).cos()).collect();
        let c0: Vec<f32> = (0..m * n).map(|i| (i as f32 * 0.13).sin()).collect();
        for beta in [0.0, 0.75] {
            let mut whole = c0.clone();
            gemm(m, k, n, 1.0 / 40.0, &a, Op::N, &b, Op::N, beta, &mut whole);
            let mut split = c0.clone();
            let (top, bottom) = split.split_at_mut(20 * n);
            gemm(20, k, n, 1.0 / 40.0, &a, Op::N, &b, Op::N, beta, top);
            gemm(
                20,
                k,
                n,
                1.0 / 40.0,
                &a[20 * k..],
                Op::N,
                &b,
                Op::N,
                beta,
                bottom,
            );
            let same = whole
                .iter()
                .zip(&split)
                .all(|(x, y)| x.to_bits() == y.to_bits());
            assert!(same, "beta {beta}");
        }
    }

    #[test]
    fn all_transpose_combinations_match_the_definition() {
        let (m, k, n) = (5, 7, 3);
        let a: Vec<f32> = (0..m * k).map(|i| (i as f32 * 0.37).sin()).collect();
        let b: Vec<f32> = (0..k * n).map(|i| (i as f32 * 0.91).cos()).collect();
        for ta in [Op::N, Op::T] {
            for tb in [Op::N, Op::T] {
                let mut c = vec![1.0; m * n];
                gemm(m, k, n, 2.0, &a, ta, &b, tb, 0.5, &mut c);
                let want = naive(m, k, n, &a, ta, &b, tb);
                for (x, w) in c.iter().zip(&want) {
                    assert!((x - (2.0 * w + 0.5)).abs() < 1e-4);
                }
            }
        }
    }
}
