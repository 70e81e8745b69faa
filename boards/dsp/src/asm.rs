//! [`Smlad`]'s dot products: the checks and tails in Rust, the loops in assembly.

use crate::{BLOCK, Smlad};
use flashmix_core::DotKernel;
use flashmix_core::kernel::Portable;

/// One step of [`pair_i8`]'s loop, four values of each row (a turn is two steps): the
/// codes paired as (x0, x2) and (x1, x3) by PKHBT/PKHTB once for both rows, a word of
/// four weights widened into (w0, w2) and, rotated, (w1, w3) by SXTB16, two SMLAD a row.
macro_rules! i8_step {
    () => {
        concat!(
            "ldrd {xa}, {xb}, [{px}], #8\n",
            "ldr {wa}, [{p0}], #4\n",
            "ldr {wb}, [{p1}], #4\n",
            "pkhbt {t1}, {xa}, {xb}, lsl #16\n",
            "pkhtb {xb}, {xb}, {xa}, asr #16\n",
            "sxtb16 {t0}, {wa}\n",
            "sxtb16 {wa}, {wa}, ror #8\n",
            "smlad {sa}, {t0}, {t1}, {sa}\n",
            "smlad {sa}, {wa}, {xb}, {sa}\n",
            "sxtb16 {t0}, {wb}\n",
            "sxtb16 {wb}, {wb}, ror #8\n",
            "smlad {sb}, {t0}, {t1}, {sb}\n",
            "smlad {sb}, {wb}, {xb}, {sb}\n",
        )
    };
}

/// One step of [`smlad_pairs`]'s loop, four values of each row (a turn is two steps):
/// the weights once, each row's codes, two SMLAD a row.
macro_rules! i16_step {
    () => {
        concat!(
            "ldrd {w0}, {w1}, [{pw}], #8\n",
            "ldrd {x0}, {x1}, [{pa}], #8\n",
            "smlad {sa}, {w0}, {x0}, {sa}\n",
            "smlad {sa}, {w1}, {x1}, {sa}\n",
            "ldrd {x0}, {x1}, [{pb}], #8\n",
            "smlad {sb}, {w0}, {x0}, {sb}\n",
            "smlad {sb}, {w1}, {x1}, {sb}\n",
        )
    };
}

impl DotKernel for Smlad {
    fn dots(&self, w: &[i16], x: &[i16], out: &mut [i32]) {
        let n = w.len();
        if n < BLOCK || n % 2 != 0 || !aligned(w.as_ptr()) || !aligned(x.as_ptr()) {
            return Portable.dots(w, x, out);
        }
        let rows = out.len().min(x.len() / n);
        let (out, x) = (&mut out[..rows], &x[..rows * n]);
        let body = n - n % BLOCK;
        if body == n {
            // Whole rows, stored one after the other: every pair in one pass of the
            // assembly, an odd last row as both rows of one more.
            let pairs = rows / 2;
            let (x2, xl) = x.split_at(2 * pairs * n);
            let (o2, ol) = out.split_at_mut(2 * pairs);
            pair_rows(w, x2, o2);
            if let Some(o) = ol.first_mut() {
                *o = pair(w, xl, xl).0;
            }
            return;
        }
        let (wb, wt) = w.split_at(body);
        let tail = |xr: &[i16]| -> i32 {
            wt.iter()
                .zip(&xr[body..])
                .map(|(&a, &b)| a as i32 * b as i32)
                .sum()
        };
        let pair_body = |x0: &[i16], x1: &[i16]| pair(wb, &x0[..body], &x1[..body]);
        by_pairs(x.chunks_exact(n), out, pair_body, tail);
    }

    fn dots_i8(&self, w: &[u8], x: &[i16], out: &mut [i32]) {
        let n = x.len();
        if n < BLOCK || !aligned(x.as_ptr()) {
            return Portable.dots_i8(w, x, out);
        }
        let rows = out.len().min(w.len() / n);
        let body = n - n % BLOCK;
        let tail = |wr: &[u8]| -> i32 {
            wr[body..]
                .iter()
                .zip(&x[body..])
                .map(|(&a, &b)| a as i8 as i32 * b as i32)
                .sum()
        };
        let pair_body = |w0: &[u8], w1: &[u8]| pair_i8(&w0[..body], &w1[..body], &x[..body]);
        by_pairs(
            w[..rows * n].chunks_exact(n),
            &mut out[..rows],
            pair_body,
            tail,
        );
    }
}

/// `out[i]` for each row `i` of `rows`: `pair` on the rows two at a time (an odd last row
/// as both rows of one more), plus each row's `tail`.
fn by_pairs<'r, T: 'r>(
    mut rows: impl Iterator<Item = &'r [T]>,
    out: &mut [i32],
    pair: impl Fn(&[T], &[T]) -> (i32, i32),
    tail: impl Fn(&[T]) -> i32,
) {
    for o in out.chunks_mut(2) {
        let Some(r0) = rows.next() else {
            return;
        };
        let r1 = if o.len() == 2 { rows.next() } else { None };
        let (a, b) = pair(r0, r1.unwrap_or(r0));
        o[0] = a + tail(r0);
        if let (Some(o1), Some(r1)) = (o.get_mut(1), r1) {
            *o1 = b + tail(r1);
        }
    }
}

/// `(w0 . x, w1 . x)` for two rows of i8 weights (as stored) and one row of 16-bit codes,
/// all of one length, a positive multiple of [`BLOCK`], the codes 4-byte aligned; (0, 0)
/// for anything else (the caller sees to it). The weights may start at any byte: a
/// blob's i8 rows need not be word aligned, and the M7 loads an unaligned word with
/// `LDR` (as it does after reset; not with `CCR.UNALIGN_TRP` set).
fn pair_i8(w0: &[u8], w1: &[u8], x: &[i16]) -> (i32, i32) {
    let turns = x.len() / BLOCK;
    let fits = turns > 0 && x.len() % BLOCK == 0 && aligned(x.as_ptr());
    if !fits || w0.len() != x.len() || w1.len() != x.len() {
        return (0, 0);
    }
    let (mut a, mut b) = (0i32, 0i32);
    // SAFETY: each turn reads BLOCK weights (8 bytes) of each weight row and BLOCK codes
    // (16 bytes), inside the slices, which hold `turns * BLOCK` each; the codes are
    // 4-byte aligned, as LDRD needs; the weights are read by LDR, which takes any
    // address on Armv7-M unless unaligned accesses are set to trap. Registers and flags
    // only, no stack.
    unsafe {
        core::arch::asm!(
            "2:",
            i8_step!(),
            i8_step!(),
            "subs {n}, {n}, #1",
            "bne 2b",
            px = inout(reg) x.as_ptr() => _,
            p0 = inout(reg) w0.as_ptr() => _,
            p1 = inout(reg) w1.as_ptr() => _,
            n = inout(reg) turns => _,
            sa = inout(reg) a,
            sb = inout(reg) b,
            xa = out(reg) _,
            xb = out(reg) _,
            wa = out(reg) _,
            wb = out(reg) _,
            t0 = out(reg) _,
            t1 = out(reg) _,
            options(pure, readonly, nostack),
        );
    }
    (a, b)
}

/// Whether `p` is 4-byte aligned, as `LDRD` needs.
fn aligned<T>(p: *const T) -> bool {
    p as usize % 4 == 0
}

/// Whether `w` is a whole, positive number of turns of the assembly loop, aligned.
fn whole_turns(w: &[i16]) -> bool {
    !w.is_empty() && w.len() % BLOCK == 0 && aligned(w.as_ptr())
}

/// `(w . x0, w . x1)` for rows of equal length, a positive multiple of [`BLOCK`],
/// 4-byte aligned; (0, 0) for anything else (the caller sees to it).
fn pair(w: &[i16], x0: &[i16], x1: &[i16]) -> (i32, i32) {
    let mut o = [0i32; 2];
    let rows_fit = x0.len() == w.len() && x1.len() == w.len();
    if whole_turns(w) && rows_fit && aligned(x0.as_ptr()) && aligned(x1.as_ptr()) {
        // SAFETY: one pair of rows, each as long as `w`, a whole number of turns.
        unsafe { smlad_pairs(w, x0.as_ptr(), x1.as_ptr(), 1, &mut o) };
    }
    (o[0], o[1])
}

/// `out[i] = w . x_i` for the `out.len()` (even) rows `x_i` of `x`, each `w.len()` long,
/// a positive multiple of [`BLOCK`], 4-byte aligned; nothing for anything else (the
/// caller sees to it).
fn pair_rows(w: &[i16], x: &[i16], out: &mut [i32]) {
    let pairs = out.len() / 2;
    let rows_fit = pairs > 0 && x.len() == 2 * pairs * w.len() && aligned(x.as_ptr());
    if !whole_turns(w) || !rows_fit {
        return;
    }
    // SAFETY: `x` holds the 2 * pairs rows, one after the other, the second row of
    // each pair right after the first.
    unsafe { smlad_pairs(w, x.as_ptr(), x[w.len()..].as_ptr(), pairs, out) };
}

/// For `pairs` pairs of rows: `out[2k] = w . a_k`, `out[2k + 1] = w . b_k`, where the first
/// pair is at `a` and `b` and each later pair starts right after the previous `b` row.
///
/// # Safety
///
/// `w` is a positive multiple of [`BLOCK`] long and 4-byte aligned; `a` and `b` are
/// 4-byte aligned and each starts a row of `w.len()` readable values; if `pairs > 1`,
/// `b` is `a + w.len()` and the `2 * pairs` rows from `a` are readable; `out` holds
/// `2 * pairs` values and is 4-byte aligned (as any `[i32]` is).
unsafe fn smlad_pairs(w: &[i16], a: *const i16, b: *const i16, pairs: usize, out: &mut [i32]) {
    let turns = w.len() / BLOCK;
    debug_assert!(turns > 0 && pairs > 0 && out.len() >= 2 * pairs);
    // SAFETY: each turn reads BLOCK values (16 bytes) of `w` and of the pair's two rows,
    // `turns` turns a pair, all inside what the caller guarantees readable; LDRD and
    // STRD get the 4-byte alignment they need. Between pairs the weights pointer goes
    // back by the row's 16 * turns bytes and the next pair starts where `b` ended. The
    // turn count is kept in the one stack word the block pushes and pops.
    unsafe {
        core::arch::asm!(
            "push {{{n}}}",
            "3:",
            "movs {sa}, #0",
            "movs {sb}, #0",
            "2:",
            i16_step!(),
            i16_step!(),
            "subs {n}, {n}, #1",
            "bne 2b",
            "strd {sa}, {sb}, [{po}], #8",
            "ldr {n}, [sp]",
            "sub {pw}, {pw}, {n}, lsl #4",
            "mov {pa}, {pb}",
            "add {pb}, {pb}, {n}, lsl #4",
            "subs {pairs}, {pairs}, #1",
            "bne 3b",
            "add sp, sp, #4",
            pw = inout(reg) w.as_ptr() => _,
            pa = inout(reg) a => _,
            pb = inout(reg) b => _,
            n = inout(reg) turns => _,
            pairs = inout(reg) pairs => _,
            po = inout(reg) out.as_mut_ptr() => _,
            sa = out(reg) _,
            sb = out(reg) _,
            w0 = out(reg) _,
            w1 = out(reg) _,
            x0 = out(reg) _,
            x1 = out(reg) _,
        );
    }
}
