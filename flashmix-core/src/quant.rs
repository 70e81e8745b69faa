//! Symmetric int8 quantisation, shared by the exporter (weights, offline) and the int8
//! kernel (layer inputs, at run time).
//!
//! A value `v` with scale `s` is stored as `q = clamp(round(v / s), -127, 127)` and read as
//! `q * s`; rounding is half away from zero, computed the same way on every target so a
//! board reproduces the host's int8 output bit for bit.
//!
//! A layer input with no negative value (the output of a ReLU, or of the pooling of one)
//! wastes the negative half of that range, so a dynamically scaled input that is all
//! non-negative takes [`Codes::Unsigned`]: `q = clamp(round(v / s), 0, 255)`, which
//! halves the step for the same largest value.
//!
//! Input codes are kept in `i16` lanes (either kind fits), so that the kernel's dot
//! product is a plain sum of 16-bit products: what a Cortex-M7 does two at a time with
//! `SMLAD` and x86 eight or more at a time with `pmaddwd`, both emitted by the compiler
//! from safe Rust.
//!
//! Error bound of one int8 linear layer (checked by the property tests): with per-row
//! weight scale `s_r`, input scale `s_x` and no input clipping,
//! `|y_int8 - y_f32| <= s_x/2 * sum|w| + s_r/2 * sum|x| + cols * s_r * s_x / 4`
//! per output, plus float rounding of the f32 reference.

/// Largest stored magnitude (the range is symmetric, -128 is never used).
pub const QMAX: f32 = 127.0;
/// Largest stored value of [`Codes::Unsigned`].
pub const QMAX_UNSIGNED: f32 = 255.0;

/// Rounds `v` half away from zero and clamps to `[-127, 127]`; NaN becomes 0.
#[inline(always)]
pub fn quantize(v: f32, inv_scale: f32) -> i8 {
    let r = v * inv_scale;
    let r = r + if r >= 0.0 { 0.5 } else { -0.5 };
    (r as i32).clamp(-127, 127) as i8
}

/// The scale that maps `max_abs` to 127; 0 when `max_abs` is 0 or not finite.
pub fn scale_for(max_abs: f32) -> f32 {
    if max_abs > 0.0 && max_abs.is_finite() {
        max_abs / QMAX
    } else {
        0.0
    }
}

/// `1 / scale`, or 0 for a zero scale (everything quantises to 0).
#[inline]
pub fn inverse(scale: f32) -> f32 {
    if scale > 0.0 { 1.0 / scale } else { 0.0 }
}

/// Largest absolute value of `v` (NaN ignored).
pub fn max_abs(v: &[f32]) -> f32 {
    v.iter().fold(0.0f32, |m, x| m.max(x.abs()))
}

/// How a layer's inputs are coded in i8.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Codes {
    /// `q = round(v / s)` in `[-127, 127]`.
    Signed,
    /// For inputs that are all `>= 0`: `q = round(v / s)` in `[0, 255]`.
    Unsigned,
}

impl Codes {
    /// [`Codes::Unsigned`] if no value of `x` is negative (or NaN), else signed.
    pub fn of(x: &[f32]) -> Codes {
        if x.iter().all(|v| *v >= 0.0) {
            Codes::Unsigned
        } else {
            Codes::Signed
        }
    }

    /// The scale that maps `max_abs` to the largest code; 0 when `max_abs` is 0 or not
    /// finite.
    pub fn scale_for(self, max_abs: f32) -> f32 {
        match self {
            Codes::Signed => scale_for(max_abs),
            Codes::Unsigned => scale_for(max_abs) * (QMAX / QMAX_UNSIGNED),
        }
    }

    /// Quantises `x` with `scale` into `out` (same length), each code as its value in
    /// steps of the scale.
    pub fn quantize_slice(self, x: &[f32], scale: f32, out: &mut [i16]) {
        let inv = inverse(scale);
        for (o, &v) in out.iter_mut().zip(x) {
            *o = match self {
                Codes::Signed => quantize(v, inv) as i16,
                Codes::Unsigned => {
                    let r = (v * inv + 0.5) as i32; // v >= 0: half away from zero
                    r.clamp(0, 255) as i16
                }
            };
        }
    }
}

/// Quantises one weight row to its own scale, writing the bytes of the `i8` values;
/// returns the scale.
pub fn quantize_row(row: &[f32], out: &mut [u8]) -> f32 {
    let s = scale_for(max_abs(row));
    let inv = inverse(s);
    for (o, &v) in out.iter_mut().zip(row) {
        *o = quantize(v, inv) as u8;
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rounding_is_half_away_from_zero_and_saturates() {
        assert_eq!(quantize(0.5, 1.0), 1);
        assert_eq!(quantize(-0.5, 1.0), -1);
        assert_eq!(quantize(0.49, 1.0), 0);
        assert_eq!(quantize(1e9, 1.0), 127);
        assert_eq!(quantize(-1e9, 1.0), -127);
        assert_eq!(quantize(f32::NAN, 1.0), 0);
    }

    #[test]
    fn a_row_reconstructs_within_half_a_step() {
        let row = [0.3f32, -1.2, 0.0, 0.77, 1.19];
        let mut q = [0u8; 5];
        let s = quantize_row(&row, &mut q);
        assert_eq!(q[1] as i8, -127);
        for (&v, &b) in row.iter().zip(&q) {
            assert!(((b as i8) as f32 * s - v).abs() <= s / 2.0 + 1e-7);
        }
    }

    #[test]
    fn unsigned_codes_use_the_whole_byte() {
        let x = [0.0f32, 1.0, 2.55, 0.004, 0.006, 9.0];
        let c = Codes::of(&x[..5]);
        assert_eq!(c, Codes::Unsigned);
        assert_eq!(Codes::of(&[1.0, -0.0, -1e-9]), Codes::Signed);
        assert_eq!(Codes::of(&[1.0, f32::NAN]), Codes::Signed);
        let s = c.scale_for(2.55);
        assert!((s - 0.01).abs() < 1e-8);
        let mut q = [0i16; 6];
        c.quantize_slice(&x, s, &mut q);
        assert_eq!(q, [0, 100, 255, 0, 1, 255]);
        Codes::Signed.quantize_slice(&[-2.0, 0.5, 9.0], 0.01, &mut q[..3]);
        assert_eq!(q[..3], [-127, 50, 127]);
    }

    #[test]
    fn zero_rows_get_zero_scale() {
        let mut q = [1u8; 3];
        assert_eq!(quantize_row(&[0.0; 3], &mut q), 0.0);
        assert_eq!(q, [0; 3]);
    }
}
