//! Symmetric int8 quantisation, shared by the exporter (weights, offline) and the int8
//! kernel (layer inputs, at run time).
//!
//! A value `v` with scale `s` is stored as `q = clamp(round(v / s), -127, 127)` and read as
//! `q * s`; rounding is half away from zero, computed the same way on every target so a
//! board reproduces the host's int8 output bit for bit.
//!
//! Error bound of one int8 linear layer (checked by the property tests): with per-row
//! weight scale `s_r`, input scale `s_x` and no input clipping,
//! `|y_int8 - y_f32| <= s_x/2 * sum|w| + s_r/2 * sum|x| + cols * s_r * s_x / 4`
//! per output, plus float rounding of the f32 reference.

/// Largest stored magnitude (the range is symmetric, -128 is never used).
pub const QMAX: f32 = 127.0;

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

/// Quantises `x` with `scale` into `out` (same length).
pub fn quantize_slice(x: &[f32], scale: f32, out: &mut [i8]) {
    let inv = inverse(scale);
    for (o, &v) in out.iter_mut().zip(x) {
        *o = quantize(v, inv);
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
    fn zero_rows_get_zero_scale() {
        let mut q = [1u8; 3];
        assert_eq!(quantize_row(&[0.0; 3], &mut q), 0.0);
        assert_eq!(q, [0; 3]);
    }
}
