//! The one linear layer of the network, `y = W x + b`, over weights borrowed from a
//! blob's bytes, in any [`Precision`]: the network is written once against [`Linear`]
//! and only the inner dot product changes with the element type.
//!
//! A call applies the layer to a batch of `n` input rows (`x` is `n x cols`, row-major)
//! and writes `n x rows`. The weight row stays in cache while the batch streams past it,
//! which is what makes token mixing (d = 32 rows of M values) cheap.
//!
//! Arithmetic is deterministic on every target: the f32 dot product sums in eight fixed
//! lanes, the int8 one in i32 (exact), so a board and a host give identical results.

use crate::kernel::{DotKernel, dot_i8_i16, dot_i16};
use crate::model::Precision;
use crate::quant::{self, Codes};
use half::f16;

/// A little-endian f32 array inside a byte slice (blob bytes need no alignment).
#[derive(Clone, Copy, Debug)]
pub struct F32s<'a>(&'a [u8]);

impl<'a> F32s<'a> {
    /// Views `bytes` (a multiple of 4 long) as f32 values.
    pub fn new(bytes: &'a [u8]) -> Self {
        F32s(bytes)
    }
    /// Number of values.
    pub fn len(&self) -> usize {
        self.0.len() / 4
    }
    /// Whether there are no values.
    pub fn is_empty(&self) -> bool {
        self.0.len() < 4
    }
    /// Value `i` (0 past the end).
    #[inline(always)]
    pub fn get(&self, i: usize) -> f32 {
        match self.0.get(4 * i..4 * i + 4) {
            Some(&[a, b, c, d]) => f32::from_le_bytes([a, b, c, d]),
            _ => 0.0,
        }
    }
    /// The values in order.
    pub fn iter(&self) -> impl Iterator<Item = f32> + 'a {
        self.0
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
    }
}

/// Weight storage of one linear layer.
#[derive(Clone, Copy, Debug)]
pub enum Weights<'a> {
    /// `rows x cols` little-endian f32.
    F32(&'a [u8]),
    /// `rows x cols` little-endian IEEE half.
    F16(&'a [u8]),
    /// `rows x cols` i8, a scale per row, and the layer's input scale: calibrated
    /// (static, > 0), or 0 for a scale computed from each input row (dynamic).
    Int8 {
        /// Quantised weights, one byte each.
        q: &'a [u8],
        /// Per-row weight scale.
        row_scale: F32s<'a>,
        /// Scale of the layer's int8 inputs.
        input_scale: f32,
    },
}

/// Working memory of the int8 path: the quantised inputs, one scale per input row, and
/// one weight row widened to 16 bits; and the dot-product kernel, if not the core's own.
#[derive(Debug, Default)]
pub struct QuantBuf<'s> {
    /// `n x cols` quantised inputs.
    pub values: &'s mut [i16],
    /// Scale of each of the `n` input rows.
    pub scales: &'s mut [f32],
    /// `cols` entries: the weight row the batch is multiplied by.
    pub row: &'s mut [i16],
    /// A target's own dot products (see [`crate::kernel`]); `None` runs the core's.
    pub kernel: Option<&'s dyn DotKernel>,
}

/// A linear layer view.
#[derive(Clone, Copy, Debug)]
pub struct Linear<'a> {
    rows: usize,
    cols: usize,
    index: usize,
    weights: Weights<'a>,
    bias: F32s<'a>,
}

impl<'a> Linear<'a> {
    /// Splits a `rows x cols` layer of precision `p` off the front of `bytes`, in the
    /// layout of [`crate::model::TensorSpec::stored_len`]. `None` if `bytes` is short or
    /// a dimension is zero.
    pub fn parse(
        bytes: &'a [u8],
        rows: usize,
        cols: usize,
        p: Precision,
        index: usize,
    ) -> Option<(Self, &'a [u8])> {
        if rows == 0 || cols == 0 {
            return None;
        }
        let (w, rest) = bytes.split_at_checked(rows * cols * p.weight_bytes())?;
        let (bias, rest) = rest.split_at_checked(4 * rows)?;
        let (weights, rest) = match p {
            Precision::F32 => (Weights::F32(w), rest),
            Precision::F16 => (Weights::F16(w), rest),
            Precision::Int8 => {
                let (scales, rest) = rest.split_at_checked(4 * rows)?;
                let (inp, rest) = rest.split_at_checked(4)?;
                let input_scale = F32s::new(inp).get(0);
                (
                    Weights::Int8 {
                        q: w,
                        row_scale: F32s::new(scales),
                        input_scale,
                    },
                    rest,
                )
            }
        };
        Some((
            Linear {
                rows,
                cols,
                index,
                weights,
                bias: F32s::new(bias),
            },
            rest,
        ))
    }

    /// Output width.
    pub fn rows(&self) -> usize {
        self.rows
    }

    /// Input width.
    pub fn cols(&self) -> usize {
        self.cols
    }

    /// Ordinal of this layer among the model's linears (calibration and tracing).
    pub fn index(&self) -> usize {
        self.index
    }

    /// The weight storage.
    pub fn weights(&self) -> &Weights<'a> {
        &self.weights
    }

    /// The bias.
    pub fn bias(&self) -> F32s<'a> {
        self.bias
    }

    /// `y[i] = W x[i] + b` for each of the `n = x.len() / cols` rows of `x`.
    ///
    /// `y` must hold `n * rows` values and `q` (int8 only) `n * cols` values, `n`
    /// scales and a row of `cols`; the caller (the network, which sized the scratch from the config)
    /// guarantees both, and shorter slices only shorten the batch.
    pub fn forward(&self, x: &[f32], y: &mut [f32], q: &mut QuantBuf<'_>) {
        let n = (x.len() / self.cols).min(y.len() / self.rows);
        let rows = self.rows;
        self.outputs(x, n, n.max(1), q, &mut Out::Store { y, rows });
    }

    /// `pooled[r] = sum over i of max(0, (W x[i] + b)[r])` for the `n = x.len() / cols`
    /// rows of `x`, summed in row order: the same values, in the same order, as
    /// [`Linear::forward`] on blocks of `block` rows followed by a ReLU and a running sum,
    /// without the `n x rows` outputs. For int8 the rows are quantised a block at a time
    /// (the codes' kind is decided per block, as `forward` on that block would), so `q`
    /// must hold `n * cols` values and `n` scales.
    pub fn relu_sum(&self, x: &[f32], block: usize, pooled: &mut [f32], q: &mut QuantBuf<'_>) {
        let n = x.len() / self.cols;
        self.outputs(x, n, block.max(1), q, &mut Out::ReluSum(pooled));
    }

    /// Every weight row's outputs over the `n` batch rows of `x` into `out`, a weight row
    /// at a time; int8 inputs are quantised in blocks of `block` rows.
    fn outputs(&self, x: &[f32], n: usize, block: usize, q: &mut QuantBuf<'_>, out: &mut Out<'_>) {
        let cols = self.cols;
        match self.weights {
            Weights::F32(w) => self.rows_by(w, 4 * cols, &x[..n * cols], out, |wr, xi| {
                dot_f32(wr, xi, 4, |b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
            }),
            Weights::F16(w) => self.rows_by(w, 2 * cols, &x[..n * cols], out, |wr, xi| {
                dot_f32(wr, xi, 2, |b| {
                    f16::from_bits(u16::from_le_bytes([b[0], b[1]])).to_f32()
                })
            }),
            Weights::Int8 {
                q: wq,
                row_scale,
                input_scale,
            } => {
                let kernel = q.kernel;
                let n = n.min(q.values.len() / cols).min(q.scales.len());
                if q.row.len() < cols {
                    return;
                }
                let (qx, scales) = (&mut q.values[..n * cols], &mut q.scales[..n]);
                let blocks = x[..n * cols].chunks(block * cols);
                let codes = qx.chunks_mut(block * cols).zip(scales.chunks_mut(block));
                for (xb, (qb, sb)) in blocks.zip(codes) {
                    quantize(xb, cols, input_scale, qb, sb);
                }
                let wide = &mut q.row[..cols];
                self.int8_rows(kernel, wq, row_scale, qx, scales, wide, out);
            }
        }
    }

    /// The int8 path after quantisation: for each weight row and batch row an exact dot
    /// product with the codes, scaled back. For a batch of [`WIDEN_BATCH`] rows or more
    /// the weight row is first widened to 16 bits, once, so that every product of the
    /// batch pairs two 16-bit lanes (the M7's `SMLAD`, x86's `pmaddwd`); on the M7 a
    /// shorter batch (the predictor's one vector) reads the i8 weights directly, where
    /// widening would cost more than it saves.
    ///
    /// A target's `kernel`, if given, computes the dot products; the scaling is the same.
    #[inline(always)]
    #[allow(clippy::too_many_arguments)]
    fn int8_rows(
        &self,
        kernel: Option<&dyn DotKernel>,
        wq: &[u8],
        row_scale: F32s<'_>,
        qx: &[i16],
        scales: &[f32],
        wide: &mut [i16],
        out: &mut Out<'_>,
    ) {
        let cols = self.cols;
        let widen = scales.len() >= WIDEN_BATCH;
        if let (Some(k), false, Out::Store { y, rows }) = (kernel, widen, &mut *out) {
            return self.kernel_vectors(k, wq, row_scale, qx, scales, y, *rows);
        }
        for (r, wr) in wq.chunks_exact(cols).enumerate().take(self.rows) {
            let (sr, b) = (row_scale.get(r), self.bias.get(r));
            if widen {
                for (o, &w) in wide.iter_mut().zip(wr) {
                    *o = w as i8 as i16;
                }
                match kernel {
                    None => batch_dots(wide, qx, scales, sr, b, out.row(r), dot_i16),
                    Some(k) => kernel_dots(k, wide, qx, scales, sr, b, out.row(r)),
                }
            } else {
                match kernel {
                    None => batch_dots(wr, qx, scales, sr, b, out.row(r), dot_i8_i16),
                    Some(k) => batch_dots(wr, qx, scales, sr, b, out.row(r), |w, x| {
                        let mut dot = [0];
                        k.dots_i8(w, x, &mut dot);
                        dot[0]
                    }),
                }
            }
        }
    }

    /// [`Linear::int8_rows`] for a short batch into stored outputs (batch row `i`'s at
    /// `y[i * stride..]`), with a target's kernel: for each batch row, [`KERNEL_BATCH`]
    /// weight rows (i8, as stored) a call against its codes, each output scaled back as
    /// [`batch_dots`] does. The same values into the same places; only the loops are
    /// turned round, so that a kernel can share the codes' loads among weight rows.
    #[allow(clippy::too_many_arguments)]
    fn kernel_vectors(
        &self,
        kernel: &dyn DotKernel,
        wq: &[u8],
        row_scale: F32s<'_>,
        qx: &[i16],
        scales: &[f32],
        y: &mut [f32],
        stride: usize,
    ) {
        let (rows, cols) = (self.rows, self.cols);
        let Some(wq) = wq.get(..rows * cols) else {
            return;
        };
        let mut dots = [0i32; KERNEL_BATCH];
        let outs = y.chunks_mut(stride.max(1)).map(|yr| {
            let n = yr.len().min(rows);
            &mut yr[..n]
        });
        let batch = qx.chunks_exact(cols).zip(scales).zip(outs);
        for ((xr, &s), yr) in batch {
            let blocks = wq
                .chunks(KERNEL_BATCH * cols)
                .zip(yr.chunks_mut(KERNEL_BATCH));
            for (k, (wb, yb)) in blocks.enumerate() {
                let n = yb.len().min(wb.len() / cols);
                kernel.dots_i8(wb, xr, &mut dots[..n]);
                for (j, (o, &v)) in yb.iter_mut().zip(&dots[..n]).enumerate() {
                    let r = k * KERNEL_BATCH + j;
                    *o = rescale(v, row_scale.get(r), s, self.bias.get(r));
                }
            }
        }
    }

    /// The float paths: for each weight row (of `row_bytes` bytes) and batch row, a dot.
    #[inline(always)]
    fn rows_by(
        &self,
        w: &[u8],
        row_bytes: usize,
        x: &[f32],
        out: &mut Out<'_>,
        dot: impl Fn(&[u8], &[f32]) -> f32,
    ) {
        let cols = self.cols;
        for (r, wr) in w.chunks_exact(row_bytes).enumerate().take(self.rows) {
            let b = self.bias.get(r);
            out.row(r)
                .take(x.chunks_exact(cols).map(|xi| dot(wr, xi) + b));
        }
    }
}

/// Quantises the `cols`-wide rows of `x` (one batch: the codes' kind is decided over all of it) into
/// `qx`, with each row's scale into `scales`: the calibrated `input_scale` (signed codes),
/// or each row's own when it is 0 (unsigned codes if the whole batch is non-negative).
fn quantize(x: &[f32], cols: usize, input_scale: f32, qx: &mut [i16], scales: &mut [f32]) {
    let codes = if input_scale > 0.0 {
        Codes::Signed
    } else {
        Codes::of(x)
    };
    let rows_in = x.chunks_exact(cols).zip(qx.chunks_exact_mut(cols));
    for ((xr, qr), s) in rows_in.zip(scales.iter_mut()) {
        *s = if input_scale > 0.0 {
            input_scale
        } else {
            codes.scale_for(quant::max_abs(xr))
        };
        codes.quantize_slice(xr, *s, qr);
    }
}

/// Where a layer's outputs go.
enum Out<'y> {
    /// [`Linear::forward`]: output `r` of batch row `i` into `y[i * rows + r]`.
    Store { y: &'y mut [f32], rows: usize },
    /// [`Linear::relu_sum`]: the sum of weight row `r`'s rectified outputs into entry `r`.
    ReluSum(&'y mut [f32]),
}

impl Out<'_> {
    /// Where the outputs of weight row `r` go.
    fn row(&mut self, r: usize) -> RowOut<'_> {
        match self {
            Out::Store { y, rows } => RowOut::Store(y.get_mut(r..).unwrap_or_default(), *rows),
            Out::ReluSum(p) => RowOut::ReluSum(p.get_mut(r)),
        }
    }
}

/// Where one weight row's outputs go: every `stride`-th value of a slice, or a sum.
enum RowOut<'y> {
    Store(&'y mut [f32], usize),
    ReluSum(Option<&'y mut f32>),
}

impl RowOut<'_> {
    /// Takes the row's outputs over the batch, in batch order.
    #[inline(always)]
    fn take(self, values: impl Iterator<Item = f32>) {
        match self {
            RowOut::Store(y, stride) => {
                for (o, v) in y.iter_mut().step_by(stride).zip(values) {
                    *o = v;
                }
            }
            RowOut::ReluSum(Some(p)) => *p = rectified_sum(values),
            RowOut::ReluSum(None) => {}
        }
    }
}

/// Dot product of encoded weights (`width` bytes each, decoded by `dec`) with `x`, summed
/// in eight fixed lanes then pairwise, so the order (and the result) is the same on every
/// target.
#[inline(always)]
fn dot_f32(w: &[u8], x: &[f32], width: usize, dec: impl Fn(&[u8]) -> f32) -> f32 {
    const LANES: usize = 8;
    let mut acc = [0.0f32; LANES];
    let wc = w.chunks_exact(width * LANES);
    let xc = x.chunks_exact(LANES);
    let (wt, xt) = (wc.remainder(), xc.remainder());
    for (wb, xb) in wc.zip(xc) {
        for k in 0..LANES {
            acc[k] += dec(&wb[k * width..(k + 1) * width]) * xb[k];
        }
    }
    for (k, (wb, &xv)) in wt.chunks_exact(width).zip(xt).enumerate() {
        acc[k] += dec(wb) * xv;
    }
    let a = [
        acc[0] + acc[4],
        acc[1] + acc[5],
        acc[2] + acc[6],
        acc[3] + acc[7],
    ];
    (a[0] + a[2]) + (a[1] + a[3])
}

/// `sum of max(0, v)` over `values`, in order from 0.0. Elsewhere than on 32-bit Arm the
/// values are taken sixteen at a time and then summed: x86's vectoriser keeps the dot
/// products that yield them vectorised only when their loop is not also the sum (without
/// it, `Regressor::forward` of the compact int8 model took 2.0 ms instead of 1.5). On the
/// M7 the buffer costs instructions (14.4 M against 11.9 M for aggregation), so it sums
/// as it goes. Both add the same values in the same order (the QEMU board test, whose
/// poses must equal the host's bit for bit, runs the one against the other).
#[inline(always)]
fn rectified_sum(mut values: impl Iterator<Item = f32>) -> f32 {
    let relu_add = |acc: f32, v: f32| acc + v.max(0.0);
    if cfg!(target_arch = "arm") {
        return values.fold(0.0, relu_add);
    }
    let (mut acc, mut buf) = (0.0, [0.0f32; 16]);
    loop {
        let mut k = 0;
        for (b, v) in buf.iter_mut().zip(&mut values) {
            *b = v;
            k += 1;
        }
        acc = buf[..k].iter().fold(acc, |a, &v| relu_add(a, v));
        if k < buf.len() {
            return acc;
        }
    }
}

/// One weight row `w` against every batch row of codes `qx` (rows of `w.len()`), each
/// exact dot scaled back by `row_scale * scales[i]` plus `bias`, into `out`.
/// Out of line on 32-bit Arm: alone, the loop keeps its pointers in registers, which on
/// a Cortex-M7 saves a third of a short (32-wide) dot product's instructions; inlined
/// elsewhere, where the x86 vectoriser does better with the caller's context.
#[cfg_attr(target_arch = "arm", inline(never))]
#[cfg_attr(not(target_arch = "arm"), inline(always))]
fn batch_dots<W>(
    w: &[W],
    qx: &[i16],
    scales: &[f32],
    row_scale: f32,
    bias: f32,
    out: RowOut<'_>,
    dot: impl Fn(&[W], &[i16]) -> i32,
) {
    if w.is_empty() {
        return;
    }
    let batch = qx.chunks_exact(w.len()).zip(scales);
    out.take(batch.map(|(xr, &s)| rescale(dot(w, xr), row_scale, s, bias)));
}

/// An exact int8 dot product scaled back to the layer's output: every int8 path (the
/// core's and a kernel's, any loop order) scales with this one expression, so that
/// they give the same bits.
#[inline(always)]
fn rescale(dot: i32, row_scale: f32, input_scale: f32, bias: f32) -> f32 {
    dot as f32 * (row_scale * input_scale) + bias
}

/// Batch rows a [`DotKernel::dots`] call takes (the outputs wait on the stack).
pub const KERNEL_BATCH: usize = 16;

/// [`batch_dots`] with a target's kernel: the same exact dots, [`KERNEL_BATCH`] batch
/// rows a call, scaled back the same way and stored or summed in the same order (a
/// plain loop per call: through [`RowOut::take`]'s iterator the M7 spent about 16
/// instructions more on each stored output and 2 on each summed one).
fn kernel_dots(
    kernel: &dyn DotKernel,
    w: &[i16],
    qx: &[i16],
    scales: &[f32],
    row_scale: f32,
    bias: f32,
    out: RowOut<'_>,
) {
    let cols = w.len();
    if cols == 0 {
        return;
    }
    let mut dots = [0i32; KERNEL_BATCH];
    let batch = || {
        qx.chunks(KERNEL_BATCH * cols)
            .zip(scales.chunks(KERNEL_BATCH))
    };
    let fill = |xc: &[i16], sc: &[f32], dots: &mut [i32; KERNEL_BATCH]| {
        let n = sc.len().min(xc.len() / cols);
        kernel.dots(w, xc, &mut dots[..n]);
        n
    };
    let scaled = |v: i32, s: f32| rescale(v, row_scale, s, bias);
    match out {
        RowOut::Store(y, stride) => {
            let mut ys = y.iter_mut().step_by(stride);
            for (xc, sc) in batch() {
                let n = fill(xc, sc, &mut dots);
                // The outputs last: `zip` takes from its first iterator first.
                for ((&v, &s), o) in dots[..n].iter().zip(sc).zip(&mut ys) {
                    *o = scaled(v, s);
                }
            }
        }
        RowOut::ReluSum(Some(p)) => {
            let mut acc = 0.0f32;
            for (xc, sc) in batch() {
                let n = fill(xc, sc, &mut dots);
                for (&v, &s) in dots[..n].iter().zip(sc) {
                    acc += scaled(v, s).max(0.0);
                }
            }
            *p = acc;
        }
        RowOut::ReluSum(None) => {}
    }
}

/// Batch rows from which the int8 kernel widens each weight row to 16 bits first: four
/// on 32-bit Arm, where a widened row costs about three instructions a weight; one
/// elsewhere, where widening vectorises and the mixed-width dot product does not.
pub const WIDEN_BATCH: usize = if cfg!(target_arch = "arm") { 4 } else { 1 };

#[cfg(test)]
mod tests {
    use super::*;

    fn bytes_f32(v: &[f32], out: &mut [u8]) {
        for (c, x) in out.chunks_exact_mut(4).zip(v) {
            c.copy_from_slice(&x.to_le_bytes());
        }
    }

    #[test]
    fn f32_layer_matches_hand_arithmetic() {
        // W = [[1, 2, 3], [-1, 0, 0.5]], b = [0.5, -1]
        let mut buf = [0u8; 32];
        bytes_f32(&[1.0, 2.0, 3.0, -1.0, 0.0, 0.5, 0.5, -1.0], &mut buf);
        let (lin, rest) = Linear::parse(&buf, 2, 3, Precision::F32, 0).unwrap();
        assert!(rest.is_empty());
        let x = [1.0, 1.0, 1.0, 2.0, 0.0, -2.0];
        let mut y = [0.0; 4];
        lin.forward(&x, &mut y, &mut QuantBuf::default());
        assert_eq!(y, [6.5, -1.5, -3.5, -4.0]);
    }

    /// A `rows x cols` layer of precision `p` with varied weights, as blob bytes.
    fn layer_bytes(rows: usize, cols: usize, p: Precision, input_scale: f32) -> std::vec::Vec<u8> {
        let w = |i: usize| ((i * 37 + 11) % 23) as f32 / 11.0 - 1.0;
        let mut out = std::vec::Vec::new();
        for i in 0..rows * cols {
            match p {
                Precision::F32 => out.extend_from_slice(&w(i).to_le_bytes()),
                Precision::F16 => {
                    out.extend_from_slice(&f16::from_f32(w(i)).to_bits().to_le_bytes())
                }
                Precision::Int8 => out.push(((i * 53 + 7) % 255) as u8),
            }
        }
        for r in 0..rows {
            out.extend_from_slice(&(r as f32 * 0.25 - 0.5).to_le_bytes());
        }
        if p == Precision::Int8 {
            for r in 0..rows {
                out.extend_from_slice(&(0.01 + r as f32 * 0.003).to_le_bytes());
            }
            out.extend_from_slice(&input_scale.to_le_bytes());
        }
        out
    }

    #[test]
    fn relu_sum_is_forward_by_blocks_then_a_running_rectified_sum() {
        let (rows, cols, block) = (5, 11, 16);
        let n = 2 * block + 5;
        // The first block is all non-negative (unsigned codes when the scale is
        // dynamic), the others are not.
        let x: std::vec::Vec<f32> = (0..n * cols)
            .map(|i| {
                let v = (i as f32 * 0.37).sin() * 3.0;
                if i < block * cols { v.abs() } else { v }
            })
            .collect();
        let cases = [
            (Precision::F32, 0.0),
            (Precision::F16, 0.0),
            (Precision::Int8, 0.0),
            (Precision::Int8, 0.02),
        ];
        for (p, input_scale) in cases {
            let bytes = layer_bytes(rows, cols, p, input_scale);
            let (lin, _) = Linear::parse(&bytes, rows, cols, p, 0).unwrap();
            let (mut values, mut scales, mut row) = ([0i16; 64 * 11], [0f32; 64], [0i16; 11]);
            let mut q = QuantBuf {
                values: &mut values,
                scales: &mut scales,
                row: &mut row,
                kernel: None,
            };
            let mut want = [0.0f32; 5];
            for xb in x.chunks(block * cols) {
                let mut y = [0.0f32; 16 * 5];
                lin.forward(xb, &mut y, &mut q);
                for yr in y[..xb.len() / cols * rows].chunks_exact(rows) {
                    for (w, &v) in want.iter_mut().zip(yr) {
                        *w += v.max(0.0);
                    }
                }
            }
            let mut got = [f32::NAN; 5];
            lin.relu_sum(&x, block, &mut got, &mut q);
            assert!(want.iter().any(|&v| v > 0.0), "{p:?}");
            assert_eq!(
                got.map(f32::to_bits),
                want.map(f32::to_bits),
                "{p:?} {input_scale}"
            );
        }
    }

    /// The portable dot products, counting the outputs they give.
    #[derive(Debug, Default)]
    struct Counting(core::sync::atomic::AtomicUsize);
    impl Counting {
        fn add(&self, n: usize) {
            self.0.fetch_add(n, core::sync::atomic::Ordering::Relaxed);
        }
    }
    impl DotKernel for Counting {
        fn dots(&self, w: &[i16], x: &[i16], out: &mut [i32]) {
            self.add(out.len());
            crate::kernel::Portable.dots(w, x, out)
        }
        fn dots_i8(&self, w: &[u8], x: &[i16], out: &mut [i32]) {
            self.add(out.len());
            crate::kernel::Portable.dots_i8(w, x, out)
        }
    }

    #[test]
    fn a_kernel_gives_the_core_paths_bits() {
        let (rows, cols) = (5, 11);
        let x: std::vec::Vec<f32> = (0..37 * cols)
            .map(|i| ((i * 37 % 23) as f32 - 11.0) * 0.13)
            .collect();
        for input_scale in [0.0, 0.02] {
            let bytes = layer_bytes(rows, cols, Precision::Int8, input_scale);
            let (lin, _) = Linear::parse(&bytes, rows, cols, Precision::Int8, 0).unwrap();
            let (mut values, mut scales, mut row) = ([0i16; 37 * 11], [0f32; 37], [0i16; 11]);
            let counting = Counting::default();
            let mut run = |kernel: Option<&dyn DotKernel>, n: usize| {
                let mut q = QuantBuf {
                    values: &mut values,
                    scales: &mut scales,
                    row: &mut row,
                    kernel,
                };
                let mut y = [0f32; 37 * 5];
                lin.forward(&x[..n * cols], &mut y[..n * rows], &mut q);
                let mut pooled = [0f32; 5];
                lin.relu_sum(&x[..n * cols], 16, &mut pooled, &mut q);
                (y.map(f32::to_bits), pooled.map(f32::to_bits))
            };
            for n in [1, 3, 16, 37] {
                assert_eq!(run(None, n), run(Some(&counting), n), "{n} {input_scale}");
            }
            // Every output of every call came from the kernel: 5 weight rows over batches
            // of 1 + 3 + 16 + 37 rows, twice (forward and relu_sum).
            assert_eq!(counting.0.into_inner(), 2 * 5 * (1 + 3 + 16 + 37));
        }
    }

    #[test]
    fn kernel_vectors_are_the_row_by_row_outputs() {
        // More weight rows than two kernel calls take, and not a multiple of them.
        let (rows, cols) = (2 * KERNEL_BATCH + 5, 11);
        let bytes = layer_bytes(rows, cols, Precision::Int8, 0.0);
        let (lin, _) = Linear::parse(&bytes, rows, cols, Precision::Int8, 0).unwrap();
        let Weights::Int8 { q, row_scale, .. } = *lin.weights() else {
            unreachable!()
        };
        let qx: std::vec::Vec<i16> = (0..3 * cols).map(|i| (i * 37 % 511) as i16 - 255).collect();
        let scales = [0.011, 0.023, 0.037];
        for n in 1..=3 {
            let mut want = std::vec![0f32; n * rows];
            for (r, wr) in q.chunks_exact(cols).enumerate() {
                let (sr, b) = (row_scale.get(r), lin.bias.get(r));
                let out = RowOut::Store(&mut want[r..], rows);
                batch_dots(wr, &qx[..n * cols], &scales[..n], sr, b, out, dot_i8_i16);
            }
            let mut got = std::vec![f32::NAN; n * rows];
            let k = Counting::default();
            let (qn, sn) = (&qx[..n * cols], &scales[..n]);
            lin.kernel_vectors(&k, q, row_scale, qn, sn, &mut got, rows);
            let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<std::vec::Vec<_>>();
            assert_eq!(bits(&got), bits(&want), "{n}");
            assert_eq!(k.0.into_inner(), n * rows);
        }
    }

    #[test]
    fn short_bytes_do_not_parse() {
        // f32 2x3: 24 + 8 bytes; int8: 6 + 8 + 8 + 4 bytes.
        assert!(Linear::parse(&[0u8; 31], 2, 3, Precision::F32, 0).is_none());
        assert!(Linear::parse(&[0u8; 32], 2, 3, Precision::F32, 0).is_some());
        assert!(Linear::parse(&[0u8; 25], 2, 3, Precision::Int8, 0).is_none());
        assert!(Linear::parse(&[0u8; 26], 2, 3, Precision::Int8, 0).is_some());
        assert!(Linear::parse(&[0u8; 26], 0, 3, Precision::Int8, 0).is_none());
        assert!(Linear::parse(&[0u8; 26], 2, 0, Precision::F32, 0).is_none());
    }

    #[test]
    fn both_int8_dots_are_the_exact_sum() {
        for len in [0usize, 1, 7, 8, 9, 31, 32, 33, 257] {
            let w: std::vec::Vec<u8> = (0..len).map(|i| ((i * 37 + 11) % 256) as u8).collect();
            let x: std::vec::Vec<i16> = (0..len).map(|i| ((i * 53) % 511) as i16 - 255).collect();
            let exact: i64 = w
                .iter()
                .zip(&x)
                .map(|(&a, &b)| a as i8 as i64 * b as i64)
                .sum();
            let wide: std::vec::Vec<i16> = w.iter().map(|&a| a as i8 as i16).collect();
            assert_eq!(dot_i8_i16(&w, &x) as i64, exact, "{len}");
            assert_eq!(dot_i16(&wide, &x) as i64, exact, "{len}");
        }
        // The extremes: -127 weights against 255 codes.
        let (w, x) = ([0x81u8; 40], [255i16; 40]);
        assert_eq!(dot_i8_i16(&w, &x), -127 * 255 * 40);
        assert_eq!(dot_i16(&[-127; 40], &x), -127 * 255 * 40);
    }

    #[test]
    fn long_dot_products_use_every_lane_and_the_tail() {
        let w: [f32; 19] = core::array::from_fn(|i| i as f32);
        let mut buf = [0u8; 76];
        bytes_f32(&w, &mut buf);
        let x = [1.0f32; 19];
        let d = dot_f32(&buf, &x, 4, |b| {
            f32::from_le_bytes([b[0], b[1], b[2], b[3]])
        });
        assert_eq!(d, 171.0);
    }
}
