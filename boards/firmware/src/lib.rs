//! # flashmix-firmware
//!
//! What every board's firmware does, written once: check the model blob and the scan set
//! that were linked into flash (both read in place, nothing is copied into RAM), then
//! localise each scan with `flashmix-core` and hand each pose to the board's reporter
//! with the clock reading around it. A scan is sampled from `starts` start points
//! spaced through its points (`flashmix_core::starts::spaced_start`: one start is point
//! 0), each sampling regressed, and the medoid of the answers kept, with their scatter
//! in its confidence (`flashmix_core::starts::combine`), as the host's
//! `flashmix board-data --starts` does.
//!
//! A board supplies the bytes (embedded with [`Aligned`] so that the scan set can be
//! borrowed as `f32`s), the regressor's scratch and the sampler's [`FpsBuffers`], both
//! sized by `board-build` at compile time, a clock and a way to report. Sampling is the
//! core's bucketed farthest point sampling (the same picks as the plain loop the host's
//! `localize` runs, in a fraction of the distance updates). The int8 dot products are
//! `flashmix-dsp`'s `SMLAD` kernel, checked against the core's own with
//! `flashmix_core::kernel::self_test` before the first scan. `#![no_std]`, no
//! allocator, no `unsafe` (the kernel's assembly is in `flashmix-dsp`).
#![no_std]
#![forbid(unsafe_code)]
#![warn(missing_docs)]

use flashmix_core::fps::{BucketScratch, BucketTree, Node};
use flashmix_core::infer::{Observer, Stage};
use flashmix_core::kernel::{self, KernelMismatch};
use flashmix_core::scans::{ScanSet, ScanSetError};
use flashmix_core::starts::{self, spaced_start};
use flashmix_core::{Blob, BlobError, InferError, PoseEstimate, Regressor};
use heapless::Vec;

/// Bytes aligned to 16, for `include_bytes!` data that must be read as `f32`s in place:
/// `static SCANS: &Aligned<[u8]> = &Aligned(*include_bytes!(...));`
#[repr(C, align(16))]
pub struct Aligned<B: ?Sized>(pub B);

/// Declares, in a board crate whose build script runs `board_build::build_script`, the
/// embedded data: `MODEL` and `SCANS` (the blob and the scan set, aligned, in flash) and
/// the module `sizes` (`SCRATCH_LEN`, `MAX_POINTS`, `TREE_LEN`, `SAMPLES`, `SCANS`,
/// `STARTS`, `MULTIPLY_ADDS`), and the type `Sampler`, the [`FpsBuffers`] those sizes
/// need.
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
        /// The sampler's buffers, sized for the embedded scans and model.
        type Sampler =
            $crate::FpsBuffers<{ sizes::MAX_POINTS }, { sizes::TREE_LEN }, { sizes::SAMPLES }>;
    };
}

/// The sampler's working memory for scans of up to `N` points: a tree of `T` nodes
/// (`flashmix_core::fps::tree_len(N)`) and `M` picks.
pub struct FpsBuffers<const N: usize, const T: usize, const M: usize> {
    points: [[f32; 3]; N],
    order: [u64; N],
    min_dist: [f32; N],
    nodes: [Node<[f32; 3]>; T],
    picks: [u32; M],
}

impl<const N: usize, const T: usize, const M: usize> FpsBuffers<N, T, M> {
    /// Zeroed buffers (place them in a static: `cortex_m::singleton!`).
    pub fn new() -> Self {
        FpsBuffers {
            points: [[0.0; 3]; N],
            order: [0; N],
            min_dist: [0.0; N],
            nodes: [Node::default(); T],
            picks: [0; M],
        }
    }
}

impl<const N: usize, const T: usize, const M: usize> Default for FpsBuffers<N, T, M> {
    fn default() -> Self {
        Self::new()
    }
}

/// Why the firmware stopped.
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum FirmwareError {
    /// The model blob is damaged or of another version.
    Model(BlobError),
    /// The scan set is damaged, misaligned or of another version.
    Scans(ScanSetError),
    /// The dot-product kernel disagrees with the core's (a miscompiled or wrong build).
    Kernel(KernelMismatch),
    /// The scan set's descriptors have another width than the model reads.
    Channels {
        /// The model's d.
        model: usize,
        /// The scan set's d.
        scans: usize,
    },
    /// The board data asks for no sampling starts, or more than the firmware holds.
    Starts {
        /// Starts asked for.
        starts: usize,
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
            FirmwareError::Kernel(e) => write!(f, "{e}"),
            FirmwareError::Channels { model, scans } => write!(
                f,
                "the scan set's descriptors have {scans} channels, the model reads {model}"
            ),
            FirmwareError::Starts { starts } => write!(
                f,
                "the board data asks for {starts} sampling starts a scan, the firmware combines 1 to {}",
                starts::MAX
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
    /// Sampling starts combined.
    pub starts: usize,
    /// The pose: the medoid of the starts' (`estimate.confidence()` has their scatter).
    pub estimate: PoseEstimate,
    /// Clock ticks the localisation took (every start's FPS, gather and regressor, and
    /// their combination).
    pub ticks: u64,
    /// Clock ticks of the farthest point sampling, every start's.
    pub fps_ticks: u64,
    /// Clock ticks of each stage of the localisation, every start's, in its order.
    pub stages: StageTicks,
}

/// Where a localisation's ticks went, stage by stage (each includes the clock reads at
/// its end, a few instructions).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct StageTicks {
    /// Sampling, gathering and standardising the descriptors.
    pub sample: u64,
    /// Token-mixing MLPs, all Mixer layers.
    pub token_mixing: u64,
    /// Channel-mixing MLPs, all Mixer layers.
    pub channel_mixing: u64,
    /// LayerNorm, Linear, ReLU and pooling into the global descriptor.
    pub aggregation: u64,
    /// The pose predictor's layers.
    pub predictor: u64,
    /// The head, and decoding its output into a pose.
    pub head: u64,
}

/// An [`Observer`] that reads the clock at the end of every stage.
struct StageClock<'c, C: FnMut() -> u64> {
    clock: &'c mut C,
    last: u64,
    ticks: StageTicks,
}

impl<C: FnMut() -> u64> StageClock<'_, C> {
    /// Ticks since the previous reading.
    fn lap(&mut self) -> u64 {
        let now = (self.clock)();
        let d = now.wrapping_sub(self.last);
        self.last = now;
        d
    }
}

impl<C: FnMut() -> u64> Observer for StageClock<'_, C> {
    fn stage(&mut self, stage: Stage, _values: &[f32]) {
        let d = self.lap();
        let t = &mut self.ticks;
        *match stage {
            Stage::Standardized => &mut t.sample,
            Stage::TokenMixed(_) => &mut t.token_mixing,
            Stage::ChannelMixed(_) => &mut t.channel_mixing,
            Stage::Pooled => &mut t.aggregation,
            Stage::Predictor(_) => &mut t.predictor,
            Stage::Head => &mut t.head,
        } += d;
    }
}

/// Checks `model` and `scans`, then localises every scan from `starts` sampling starts
/// (1 to [`starts::MAX`]); `clock` is read before and after each stage, `report` gets
/// each result. Returns the number of scans.
pub fn run<const N: usize, const T: usize, const M: usize>(
    model: &[u8],
    scans: &[u8],
    starts: usize,
    scratch: &mut [f32],
    fps_buffers: &mut FpsBuffers<N, T, M>,
    mut clock: impl FnMut() -> u64,
    mut report: impl FnMut(&Localized),
) -> Result<usize, FirmwareError> {
    let blob = Blob::new_checked(model).map_err(FirmwareError::Model)?;
    kernel::self_test(&flashmix_dsp::Smlad).map_err(FirmwareError::Kernel)?;
    let reg = Regressor::new(&blob)
        .map_err(FirmwareError::Model)?
        .with_kernel(&flashmix_dsp::Smlad);
    let set = ScanSet::new_checked(scans).map_err(FirmwareError::Scans)?;
    if set.channels != blob.config.d() {
        return Err(FirmwareError::Channels {
            model: blob.config.d(),
            scans: set.channels,
        });
    }
    if !(1..=starts::MAX).contains(&starts) {
        return Err(FirmwareError::Starts { starts });
    }
    let m = blob.config.m();
    let b = fps_buffers;
    let mut estimates: Vec<PoseEstimate, { starts::MAX }> = Vec::new();
    for (i, s) in set.iter().enumerate() {
        let infer = |error| FirmwareError::Infer { scan: i, error };
        let picks = b
            .picks
            .get_mut(..m)
            .ok_or(infer(InferError::ScratchTooSmall {
                needed: m,
                given: M,
            }))?;
        let t0 = clock();
        let mut obs = StageClock {
            clock: &mut clock,
            last: t0,
            ticks: StageTicks::default(),
        };
        // The sampler's kd-tree is the scan's, not a start's: built once, sampled K times.
        let sampler = BucketScratch {
            points: &mut b.points,
            order: &mut b.order,
            min_dist: &mut b.min_dist,
            nodes: &mut b.nodes,
        };
        let mut tree =
            BucketTree::build(s.points, sampler).map_err(|e| infer(InferError::from(e)))?;
        let mut fps_ticks = 0;
        estimates.clear();
        for k in 0..starts {
            let start = spaced_start(k, starts, s.points.len());
            tree.sample(start, picks)
                .map_err(|e| infer(InferError::from(e)))?;
            fps_ticks += obs.lap();
            let estimate = reg
                .localize_sampled(s.points, s.descriptors, picks, &mut *scratch, &mut obs)
                .map_err(infer)?;
            // The decoding after the head's stage, with the head.
            obs.ticks.head += obs.lap();
            estimates
                .push(estimate)
                .map_err(|_| FirmwareError::Starts { starts })?;
        }
        let estimate = starts::combine(&estimates).ok_or(FirmwareError::Starts { starts })?;
        let mut stages = obs.ticks;
        stages.head += obs.lap();
        stages.sample += fps_ticks;
        report(&Localized {
            scan: i,
            points: s.points.len(),
            starts,
            estimate,
            ticks: obs.last.wrapping_sub(t0),
            fps_ticks,
            stages,
        });
    }
    Ok(set.count)
}
