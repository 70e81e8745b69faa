//! # flashmix-firmware
//!
//! What every board's firmware does, written once: check the model blob and the scan set
//! that were linked into flash (both read in place, nothing is copied into RAM), then
//! localise each scan with `flashmix-core`, farthest point sampling from point 0 as the
//! host's `flashmix board-data` does, and hand each pose to the board's reporter with
//! the clock reading around it.
//!
//! A board supplies the bytes (embedded with [`Aligned`] so that the scan set can be
//! borrowed as `f32`s), one scratch buffer sized by `board-build` at compile time, a clock
//! and a way to report. `#![no_std]`, no allocator, no `unsafe`.
#![no_std]
#![forbid(unsafe_code)]
#![warn(missing_docs)]

use flashmix_core::fps;
use flashmix_core::scans::{ScanSet, ScanSetError};
use flashmix_core::{Blob, BlobError, InferError, PoseEstimate, Regressor};

/// Bytes aligned to 16, for `include_bytes!` data that must be read as `f32`s in place:
/// `static SCANS: &Aligned<[u8]> = &Aligned(*include_bytes!(...));`
#[repr(C, align(16))]
pub struct Aligned<B: ?Sized>(pub B);

/// Declares, in a board crate whose build script runs `board_build::build_script`, the
/// embedded data: `MODEL` and `SCANS` (the blob and the scan set, aligned, in flash) and
/// the module `sizes` (`SCRATCH_LEN`, `SCANS`, `MULTIPLY_ADDS`).
#[macro_export]
macro_rules! embed_board_data {
    () => {
        mod sizes {
            include!(concat!(env!("OUT_DIR"), "/sizes.rs"));
        }
        static MODEL: &$crate::Aligned<[u8]> =
            &$crate::Aligned(*include_bytes!(concat!(env!("OUT_DIR"), "/model.fmx")));
        static SCANS: &$crate::Aligned<[u8]> =
            &$crate::Aligned(*include_bytes!(concat!(env!("OUT_DIR"), "/scans.fms")));
    };
}

/// Why the firmware stopped.
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum FirmwareError {
    /// The model blob is damaged or of another version.
    Model(BlobError),
    /// The scan set is damaged, misaligned or of another version.
    Scans(ScanSetError),
    /// The scan set's descriptors have another width than the model reads.
    Channels {
        /// The model's d.
        model: usize,
        /// The scan set's d.
        scans: usize,
    },
    /// Localising a scan failed (too little scratch, non-finite input).
    Infer {
        /// Scan index.
        scan: usize,
        /// What went wrong.
        error: InferError,
    },
}

impl core::fmt::Display for FirmwareError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            FirmwareError::Model(e) => write!(f, "model.fmx: {e}"),
            FirmwareError::Scans(e) => write!(f, "scans.fms: {e}"),
            FirmwareError::Channels { model, scans } => write!(
                f,
                "the scan set's descriptors have {scans} channels, the model reads {model}"
            ),
            FirmwareError::Infer { scan, error } => write!(f, "scan {scan}: {error}"),
        }
    }
}

/// One localised scan, as a board reports it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Localized {
    /// Scan index in the set.
    pub scan: usize,
    /// Its voxel points.
    pub points: usize,
    /// The pose.
    pub estimate: PoseEstimate,
    /// Clock ticks the localisation took (FPS, gather, regressor).
    pub ticks: u64,
    /// Clock ticks of the farthest point sampling alone (measured in a separate pass).
    pub fps_ticks: u64,
}

/// Checks `model` and `scans`, then localises every scan; `clock` is read before and
/// after each, `report` gets each result. Returns the number of scans.
pub fn run(
    model: &[u8],
    scans: &[u8],
    scratch: &mut [f32],
    mut clock: impl FnMut() -> u64,
    mut report: impl FnMut(&Localized),
) -> Result<usize, FirmwareError> {
    let blob = Blob::new_checked(model).map_err(FirmwareError::Model)?;
    let reg = Regressor::new(&blob).map_err(FirmwareError::Model)?;
    let set = ScanSet::new_checked(scans).map_err(FirmwareError::Scans)?;
    if set.channels != blob.config.d() {
        return Err(FirmwareError::Channels {
            model: blob.config.d(),
            scans: set.channels,
        });
    }
    let m = blob.config.m();
    for (i, s) in set.iter().enumerate() {
        let infer = |error| FirmwareError::Infer { scan: i, error };
        // FPS alone first, in the scratch that localisation then reuses, for the
        // breakdown (skipped when the scratch is short: localisation reports that).
        let n = s.points.len();
        let mut fps_ticks = 0;
        if scratch.len() >= n + m {
            let (min_dist, rest) = scratch.split_at_mut(n);
            let idx: &mut [u32] = bytemuck::cast_slice_mut(&mut rest[..m]);
            let t = clock();
            fps::farthest_point_sample(s.points, 0, idx, min_dist)
                .map_err(|e| infer(InferError::from(e)))?;
            fps_ticks = clock().wrapping_sub(t);
        }
        let t0 = clock();
        let estimate = reg
            .localize(s.points, s.descriptors, 0, scratch, &mut ())
            .map_err(infer)?;
        let ticks = clock().wrapping_sub(t0);
        report(&Localized {
            scan: i,
            points: s.points.len(),
            estimate,
            ticks,
            fps_ticks,
        });
    }
    Ok(set.count)
}
