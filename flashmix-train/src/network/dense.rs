//! The one linear layer of training, `y = W x + b`, forward and backward, over weights
//! at fixed offsets of the flat parameter vector (`W` row-major `rows x cols`, the bias
//! right after it).
//!
//! Two orientations of a batch: *rows* (each row of `X` is one input: channel mixing,
//! aggregation, predictor, head, projector) and *columns* (each column of `X` is one
//! input: token mixing, where a sample's `M x d` tokens are mixed along M).

use crate::gemm::{Op, gemm};

/// Offsets and shape of a linear layer.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Dense {
    pub w: usize,
    pub b: usize,
    pub rows: usize,
    pub cols: usize,
}

/// Whether a product overwrites its output or adds to it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Acc {
    Overwrite,
    Add,
}

impl Acc {
    fn beta(self) -> f32 {
        match self {
            Acc::Overwrite => 0.0,
            Acc::Add => 1.0,
        }
    }
}

impl Dense {
    pub fn weight<'p>(&self, p: &'p [f32]) -> &'p [f32] {
        &p[self.w..self.w + self.rows * self.cols]
    }

    pub fn bias<'p>(&self, p: &'p [f32]) -> &'p [f32] {
        &p[self.b..self.b + self.rows]
    }

    /// The ranges of the weight and the bias in the parameter vector.
    pub fn ranges(&self) -> [std::ops::Range<usize>; 2] {
        [
            self.w..self.w + self.rows * self.cols,
            self.b..self.b + self.rows,
        ]
    }

    /// The weight's and the bias's gradients inside `grad` (the bias follows the weight).
    pub fn grads<'g>(&self, grad: &'g mut [f32]) -> (&'g mut [f32], &'g mut [f32]) {
        let (w, rest) = grad[self.w..].split_at_mut(self.rows * self.cols);
        (
            w,
            &mut rest[self.b - self.w - self.rows * self.cols..][..self.rows],
        )
    }

    /// Rows: `y = x W^T + b` for the `n` rows of `x` (`n x cols`), into `y` (`n x rows`).
    pub fn forward_into(&self, p: &[f32], x: &[f32], n: usize, y: &mut [f32]) {
        y.chunks_exact_mut(self.rows)
            .for_each(|r| r.copy_from_slice(self.bias(p)));
        self.forward_add(p, x, n, y);
    }

    /// Rows, allocating the output.
    pub fn forward(&self, p: &[f32], x: &[f32], n: usize) -> Vec<f32> {
        let mut y = vec![0.0; n * self.rows];
        self.forward_into(p, x, n, &mut y);
        y
    }

    /// Rows, added to `y`: `y += b`, then `y += x W^T` (a residual connection).
    pub fn forward_residual(&self, p: &[f32], x: &[f32], n: usize, y: &mut [f32]) {
        for r in y.chunks_exact_mut(self.rows) {
            r.iter_mut().zip(self.bias(p)).for_each(|(v, b)| *v += b);
        }
        self.forward_add(p, x, n, y);
    }

    fn forward_add(&self, p: &[f32], x: &[f32], n: usize, y: &mut [f32]) {
        let (r, c) = (self.rows, self.cols);
        gemm(n, c, r, 1.0, x, Op::N, self.weight(p), Op::T, 1.0, y);
    }

    /// Rows backward from `dy` (`n x rows`) with the forward input `x`: `dW += dy^T x`,
    /// `db += sum of dy's rows`, and `dx = dy W` (overwritten or added, as `into` says).
    #[allow(clippy::too_many_arguments)]
    pub fn backward(
        &self,
        p: &[f32],
        x: &[f32],
        dy: &[f32],
        n: usize,
        (gw, gb): (&mut [f32], &mut [f32]),
        dx: &mut [f32],
        into: Acc,
    ) {
        let (r, c) = (self.rows, self.cols);
        gemm(r, n, c, 1.0, dy, Op::T, x, Op::N, 1.0, gw);
        for row in dy.chunks_exact(r) {
            gb.iter_mut().zip(row).for_each(|(o, v)| *o += v);
        }
        gemm(
            n,
            r,
            c,
            1.0,
            dy,
            Op::N,
            self.weight(p),
            Op::N,
            into.beta(),
            dx,
        );
    }

    /// Columns: `y += W x + b 1^T` for `x` of `cols x n` (`n` inputs as columns), into
    /// `y` (`rows x n`); `y` holds zeros, or a residual stream to add to.
    pub fn forward_columns(&self, p: &[f32], x: &[f32], n: usize, y: &mut [f32]) {
        for (yr, &b) in y.chunks_exact_mut(n).zip(self.bias(p)) {
            yr.iter_mut().for_each(|v| *v += b);
        }
        let (r, c) = (self.rows, self.cols);
        gemm(r, c, n, 1.0, self.weight(p), Op::N, x, Op::N, 1.0, y);
    }

    /// Columns, the product alone: `y = W x` (overwritten), for `x` of `cols x n` and `y`
    /// of `rows x n`.
    pub fn product_columns(&self, p: &[f32], x: &[f32], n: usize, y: &mut [f32]) {
        let (r, c) = (self.rows, self.cols);
        gemm(r, c, n, 1.0, self.weight(p), Op::N, x, Op::N, 0.0, y);
    }

    /// The sums of the weight's rows, `W 1`.
    pub fn row_sums(&self, p: &[f32]) -> Vec<f32> {
        let w = self.weight(p).chunks_exact(self.cols);
        w.map(|row| row.iter().sum()).collect()
    }

    /// Columns backward, the weights' part: `dW += dy x^T` and `db += sum of dy's
    /// columns`, for `x` of `cols x n` and `dy` of `rows x n`.
    pub fn weight_grads_columns(
        &self,
        x: &[f32],
        dy: &[f32],
        n: usize,
        (gw, gb): (&mut [f32], &mut [f32]),
    ) {
        let (r, c) = (self.rows, self.cols);
        gemm(r, n, c, 1.0, dy, Op::N, x, Op::T, 1.0, gw);
        for (o, row) in gb.iter_mut().zip(dy.chunks_exact(n)) {
            *o += row.iter().sum::<f32>();
        }
    }

    /// Columns backward, the input's part: `dx = W^T dy` (overwritten), `dy` of
    /// `rows x n`, `dx` of `cols x n`.
    pub fn input_grad_columns(&self, p: &[f32], dy: &[f32], n: usize, dx: &mut [f32]) {
        let (r, c) = (self.rows, self.cols);
        gemm(c, r, n, 1.0, self.weight(p), Op::T, dy, Op::N, 0.0, dx);
    }
}
