//! ReLU masks packed one bit per value, which is all the aggregation's backward pass
//! needs of its `B x M x l` pre-activations. Bit `i` of word `w` stands for value
//! `64 w + i`. On x86-64 both directions run four values at a time on SSE2 (part of
//! the architecture's baseline, so there is nothing to detect), five times faster than
//! the scalar loop that runs elsewhere and on a tail shorter than a word.

/// Sets bit `i` of `bits` where `z[i] > 0` (a NaN is not positive). `bits` holds
/// `z.len().div_ceil(64)` words.
pub(crate) fn pack_positive(z: &[f32], bits: &mut [u64]) {
    let words = z.chunks_exact(64);
    let tail = words.remainder();
    for (w, zw) in bits.iter_mut().zip(words) {
        *w = pack_word(zw);
    }
    if let (false, Some(w)) = (tail.is_empty(), bits.get_mut(z.len() / 64)) {
        *w = pack_scalar(tail);
    }
}

/// `out[i] = g[i]` where bit `i` of `bits` is set, else `0`: the gradient through a ReLU
/// of gradients `g` (`g` and `out` as long, in values).
pub(crate) fn select(bits: &[u64], g: &[f32], out: &mut [f32]) {
    let n = out.len();
    let mut outs = out.chunks_exact_mut(64);
    let mut gs = g.chunks_exact(64);
    for ((ow, gw), &w) in (&mut outs).zip(&mut gs).zip(bits) {
        select_word(w, gw, ow);
    }
    if let Some(&w) = bits.get(n / 64) {
        select_scalar(w, gs.remainder(), outs.into_remainder());
    }
}

fn pack_scalar(z: &[f32]) -> u64 {
    z.iter()
        .enumerate()
        .fold(0, |w, (i, &v)| w | (u64::from(v > 0.0) << i))
}

fn select_scalar(w: u64, g: &[f32], out: &mut [f32]) {
    for (i, (o, &g)) in out.iter_mut().zip(g).enumerate() {
        *o = if (w >> i) & 1 == 1 { g } else { 0.0 };
    }
}

/// [`pack_scalar`] of 64 values.
#[cfg(target_arch = "x86_64")]
fn pack_word(z: &[f32]) -> u64 {
    use std::arch::x86_64::{_mm_cmpgt_ps, _mm_loadu_ps, _mm_movemask_ps, _mm_setzero_ps};
    let mut w = 0u64;
    for (k, quad) in z.chunks_exact(4).enumerate() {
        // SAFETY: SSE2 is part of every x86-64 CPU, and `quad` holds the four values
        // the unaligned load reads.
        let m =
            unsafe { _mm_movemask_ps(_mm_cmpgt_ps(_mm_loadu_ps(quad.as_ptr()), _mm_setzero_ps())) };
        w |= (m as u64) << (4 * k);
    }
    w
}

#[cfg(not(target_arch = "x86_64"))]
fn pack_word(z: &[f32]) -> u64 {
    pack_scalar(z)
}

/// [`select_scalar`] of 64 values.
#[cfg(target_arch = "x86_64")]
fn select_word(w: u64, g: &[f32], out: &mut [f32]) {
    use std::arch::x86_64::{
        _mm_and_ps, _mm_and_si128, _mm_castsi128_ps, _mm_cmpeq_epi32, _mm_loadu_ps, _mm_set_epi32,
        _mm_set1_epi32, _mm_storeu_ps,
    };
    for (k, (oq, gq)) in out.chunks_exact_mut(4).zip(g.chunks_exact(4)).enumerate() {
        let nibble = ((w >> (4 * k)) & 15) as i32;
        // SAFETY: SSE2 is part of every x86-64 CPU, and `gq` and `oq` hold the four
        // values the unaligned load and store touch.
        unsafe {
            let lanes = _mm_set_epi32(8, 4, 2, 1);
            let keep = _mm_cmpeq_epi32(_mm_and_si128(_mm_set1_epi32(nibble), lanes), lanes);
            let v = _mm_and_ps(_mm_castsi128_ps(keep), _mm_loadu_ps(gq.as_ptr()));
            _mm_storeu_ps(oq.as_mut_ptr(), v);
        }
    }
}

#[cfg(not(target_arch = "x86_64"))]
fn select_word(w: u64, g: &[f32], out: &mut [f32]) {
    select_scalar(w, g, out);
}

#[cfg(test)]
mod tests {
    use super::*;

    fn values(n: usize) -> Vec<f32> {
        let special = [
            0.0,
            -0.0,
            f32::NAN,
            f32::INFINITY,
            f32::NEG_INFINITY,
            1e-45,
            -1e-45,
        ];
        (0..n)
            .map(|i| match i % 11 {
                0..=6 => special[i % 11],
                _ => ((i as f32) * 0.37).sin(),
            })
            .collect()
    }

    #[test]
    fn packing_and_selecting_match_the_definition_for_any_length() {
        for n in [0, 1, 63, 64, 65, 200, 1024] {
            let z = values(n);
            let mut bits = vec![0u64; n.div_ceil(64)];
            pack_positive(&z, &mut bits);
            for (i, &v) in z.iter().enumerate() {
                assert_eq!(
                    (bits[i / 64] >> (i % 64)) & 1 == 1,
                    v > 0.0,
                    "value {i} of {n}"
                );
            }
            let g: Vec<f32> = (0..n).map(|i| i as f32 - 3.5).collect();
            let mut out = vec![f32::NAN; n];
            select(&bits, &g, &mut out);
            for i in 0..n {
                let want = if z[i] > 0.0 { g[i] } else { 0.0 };
                assert_eq!(out[i].to_bits(), want.to_bits(), "value {i} of {n}");
            }
        }
    }
}
