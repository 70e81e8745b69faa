//! # flashmix-dsp
//!
//! The int8 regressor's dot products on the Armv7E-M DSP extension (Cortex-M4, M7):
//! [`Smlad`], a [`flashmix_core::DotKernel`] for `Regressor::with_kernel`.
//!
//! The core's own dot product is safe Rust that LLVM turns into `SMLAD` (two 16-bit
//! multiply-adds an instruction) one batch row at a time, a 32-bit load for each pair
//! of weights and each pair of codes. Here one pass over a weight row serves two batch
//! rows and `LDRD` loads four 16-bit values at once: per sixteen multiply-adds, six
//! loads, eight `SMLAD` and the loop's two instructions, where the core's loop spends
//! about thirty-two; and one call runs every pair of rows of a batch, so the set-up of
//! a short (32-wide) dot product is a handful of instructions. Against a single vector
//! (the pose predictor) two rows of i8 weights are widened four at a time with
//! `SXTB16`, the codes paired to match with `PKHBT`/`PKHTB` once for both rows. None
//! of this can be had from safe Rust on stable (the DSP intrinsics are unstable, and
//! LLVM pairs only single-accumulator sums), so the loops are inline assembly: two
//! `asm!` blocks, reached only through safe functions that check the lengths and
//! alignment they rely on. The core and the firmware crate stay free of `unsafe`.
//!
//! The sums are exact integers, so the poses equal the core kernel's bit for bit
//! (`tests/tests/board_qemu.rs` runs the firmware with this kernel against the host),
//! and the firmware runs `flashmix_core::kernel::self_test` on it at start-up, which
//! covers every row length up to 67, batches of up to five rows and both alignments.
//!
//! Built for another architecture (a host's `cargo clippy`), [`Smlad`] is the core's
//! portable kernel. On 32-bit Arm it needs the DSP extension: `thumbv7em-none-eabi` or
//! `-eabihf`, not `thumbv7m`.
#![no_std]
#![deny(unsafe_op_in_unsafe_fn)]
#![warn(missing_docs)]

#[cfg(not(target_arch = "arm"))]
use flashmix_core::{DotKernel, kernel::Portable};

#[cfg(target_arch = "arm")]
mod asm;

/// The dot products of an int8 model with `SMLAD`, two batch rows per pass over the
/// weight row. Rows a multiple of [`BLOCK`] long (every row of the `compact` and
/// `paper` presets) run whole in assembly; other lengths run their last, shorter block
/// in Rust; rows shorter than a block, and codes or 16-bit weights not 4-byte aligned
/// (`LDRD` needs word alignment), go to the portable kernel.
#[derive(Clone, Copy, Debug, Default)]
pub struct Smlad;

/// 16-bit values one turn of the assembly loop reads from each row.
pub const BLOCK: usize = 8;

/// Elsewhere than on 32-bit Arm (a host's `cargo clippy`), the core's portable kernel.
#[cfg(not(target_arch = "arm"))]
impl DotKernel for Smlad {
    fn dots(&self, w: &[i16], x: &[i16], out: &mut [i32]) {
        Portable.dots(w, x, out)
    }
    fn dots_i8(&self, w: &[u8], x: &[i16], out: &mut [i32]) {
        Portable.dots_i8(w, x, out)
    }
}
