//! Localisation with a model blob, one scan at a time.
//!
//! [`Localizer`] is opened from a checked model blob (and, for refinement, the refine
//! file beside it): [`Localizer::regress`] runs the core regressor on one scan's
//! descriptors, [`Localizer::refine`] registers a regressed pose to the stored points.
//! [`ScanLocalizer`] puts the front end the model was trained with in front of it (the
//! model's backbone and preprocessing, checked against what the blob records) and takes
//! a raw scan: [`ScanLocalizer::localize`] gives the pose, what refinement did, and the
//! time of every stage. Nothing about a scan depends on the scans after it, so the same
//! object serves recorded scans ([`localize`], which runs batches of [`BATCH`] scans in
//! parallel and keeps their order), `flashmix eval` (regression and refinement of a test
//! buffer's records) and a live sensor ([`live`]).

pub mod confidence;
pub mod live;

pub use confidence::{Confidence, confidence_path};

use crate::io::poses::from_core;
use crate::io::read::ScanIter;
use crate::io::scan::PosedScan;
use crate::stages::frontend::{FrontEnd, FrontEndError, check_source, distinct};
use crate::stages::model::ModelFile;
use crate::stages::refine::{Outcome, Refinement, Refiner};
use anyhow::{Context, Result};
use flashmix_core::Regressor;
use flashmix_core::infer::{InferError, PoseEstimate};
use indicatif::ProgressBar;
use nalgebra::Isometry3;
use rayon::prelude::*;
use std::collections::BTreeMap;
use std::path::Path;
use std::time::Instant;

/// Scans read before a parallel pass over them.
pub const BATCH: usize = 64;

/// How `localize` writes poses.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PoseFormat {
    /// `t x y z qx qy qz qw` (TUM; evo and Foxglove read it).
    Tum,
    /// The top 3x4 of each pose matrix, row-major (KITTI).
    Kitti,
}

impl PoseFormat {
    /// The pose line (no newline) of `pose` at `time`.
    pub fn line(self, time: f64, pose: &Isometry3<f64>) -> String {
        match self {
            PoseFormat::Tum => crate::io::poses::write_tum_line(time, pose),
            PoseFormat::Kitti => crate::io::poses::write_kitti_line(pose),
        }
    }
}

/// A model blob ready to localise: its regressor and, where asked for, its refiner.
pub struct Localizer<'m> {
    file: &'m ModelFile,
    model: Regressor<'m>,
    refiner: Option<Refiner>,
}

impl<'m> Localizer<'m> {
    /// The regressor of `file` and, with `refine`, the refine file beside it (refused if
    /// missing, damaged or written for another blob).
    pub fn new(file: &'m ModelFile, refine: bool) -> Result<Localizer<'m>> {
        let model = file.regressor()?;
        let refiner = if refine { Some(file.refiner()?) } else { None };
        Ok(Localizer {
            file,
            model,
            refiner,
        })
    }

    /// The blob.
    pub fn file(&self) -> &'m ModelFile {
        self.file
    }

    /// The refiner, where refinement was asked for.
    pub fn refiner(&self) -> Option<&Refiner> {
        self.refiner.as_ref()
    }

    /// A scratch buffer for [`Localizer::regress`] (one per thread).
    pub fn scratch(&self) -> Vec<f32> {
        vec![0.0; self.file.config().forward_scratch_len()]
    }

    /// The regressor's estimate from one scan's M x d descriptors.
    pub fn regress(
        &self,
        descriptors: &[f32],
        scratch: &mut [f32],
    ) -> Result<PoseEstimate, InferError> {
        self.model.forward(descriptors, scratch, &mut ())
    }

    /// `prior` registered to the stored points from the scan's sampled `points`, where
    /// refinement was asked for.
    pub fn refine(&self, points: &[[f32; 3]], prior: &Isometry3<f64>) -> Option<Refinement> {
        self.refiner.as_ref().map(|r| r.refine(points, prior))
    }

    /// This localiser behind `front`, with the model's M; refused if the model was
    /// trained on another backbone or preprocessing.
    pub fn with_front<'b>(self, front: &FrontEnd<'b>) -> Result<ScanLocalizer<'m, 'b>> {
        check_source(
            self.file.path(),
            self.file.source(),
            &front.source(),
            "this front end",
        )?;
        let front = FrontEnd {
            points: self.file.config().m(),
            ..*front
        };
        Ok(ScanLocalizer { loc: self, front })
    }
}

/// Seconds each stage of one scan took.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct StageTimes {
    /// Range filter, ground cut, voxel grid.
    pub preprocess: f64,
    /// Farthest point sampling.
    pub sample: f64,
    /// The backbone's descriptors.
    pub describe: f64,
    /// The regressor.
    pub regress: f64,
    /// Registration to the stored points (0 without refinement).
    pub refine: f64,
}

impl StageTimes {
    /// All stages.
    pub fn total(&self) -> f64 {
        self.preprocess + self.sample + self.describe + self.regress + self.refine
    }

    /// Adds `other`'s times to these.
    pub fn add(&mut self, other: &StageTimes) {
        self.preprocess += other.preprocess;
        self.sample += other.sample;
        self.describe += other.describe;
        self.regress += other.regress;
        self.refine += other.refine;
    }

    /// Each stage's mean over `n` scans in milliseconds, as `stage=ms` words.
    pub fn per_scan_ms(&self, n: usize) -> String {
        let ms = |s: f64| 1e3 * s / n.max(1) as f64;
        format!(
            "preprocess={:.2} sample={:.2} describe={:.2} regress={:.2} refine={:.2}",
            ms(self.preprocess),
            ms(self.sample),
            ms(self.describe),
            ms(self.regress),
            ms(self.refine)
        )
    }
}

/// One scan localised.
#[derive(Clone, Debug)]
pub struct Estimate {
    /// The pose to use: the refined one where refinement kept it, else the regressed one.
    pub pose: Isometry3<f64>,
    /// The regressor's estimate.
    pub regressed: PoseEstimate,
    /// What refinement did, where it ran.
    pub refinement: Option<Refinement>,
    /// Voxel points the scan kept after preprocessing.
    pub voxel_points: usize,
    /// Each stage's time.
    pub times: StageTimes,
}

impl Estimate {
    /// Why the pose is what it is, with refinement: `refined`, or why the regressed pose
    /// was kept.
    pub fn outcome(&self) -> Option<Outcome> {
        self.refinement.as_ref().map(|r| r.outcome)
    }

    /// The share of the scan's sampled points within reach of a stored point at the
    /// final pose (the registration's fitness, 0-1), with refinement.
    pub fn fitness(&self) -> Option<f64> {
        self.refinement.as_ref().map(|r| r.fitness)
    }

    /// How far the pose can be trusted ([`Confidence`]).
    pub fn confidence(&self) -> Confidence {
        Confidence::of(&self.regressed, self.refinement.as_ref())
    }
}

/// Why a scan could not be localised.
#[derive(Debug, thiserror::Error)]
pub enum LocalizeError {
    /// The front end refused the scan (nothing left after preprocessing, sampling).
    #[error(transparent)]
    FrontEnd(#[from] FrontEndError),
    /// The regressor refused its input.
    #[error("{source_name}: {error}")]
    Regressor {
        /// The scan.
        source_name: String,
        /// Why.
        error: InferError,
    },
}

/// A [`Localizer`] behind the front end its model was trained with: raw scans in.
pub struct ScanLocalizer<'m, 'b> {
    loc: Localizer<'m>,
    front: FrontEnd<'b>,
}

impl<'m, 'b> ScanLocalizer<'m, 'b> {
    /// The localiser behind the front end.
    pub fn localizer(&self) -> &Localizer<'m> {
        &self.loc
    }

    /// The front end (sampling the model's M).
    pub fn front(&self) -> &FrontEnd<'b> {
        &self.front
    }

    /// Localises `scan`, the `index`-th of its stream (which picks the sampling starts,
    /// as in a test buffer's build), with `scratch` from [`Localizer::scratch`]: the
    /// medoid of the regressor's answers from the front end's [`FrontEnd::starts`] starts.
    pub fn localize(
        &self,
        scan: &PosedScan,
        index: u64,
        scratch: &mut [f32],
    ) -> Result<Estimate, LocalizeError> {
        let k = self.front.starts.max(1) as u64;
        let (s, others, front) = self.front.process_starts(scan, index, k)?;
        let mut regress = 0.0;
        let mut run = |descriptors: &[f32]| {
            let clock = Instant::now();
            let e = self.loc.regress(descriptors, scratch);
            regress += clock.elapsed().as_secs_f64();
            e.map_err(|error| LocalizeError::Regressor {
                source_name: scan.source.clone(),
                error,
            })
        };
        let first = run(&s.descriptors)?;
        let mut starts = vec![first];
        let mut sampled = s.idx.clone();
        for (idx, d) in others {
            starts.push(run(&d)?);
            sampled.extend(idx);
        }
        let regressed = flashmix_core::starts::combine(&starts).unwrap_or(first);
        let mut times = StageTimes {
            preprocess: front.preprocess,
            sample: front.sample,
            describe: front.describe,
            regress,
            ..StageTimes::default()
        };
        let clock = Instant::now();
        let prior = from_core(&regressed.pose);
        let refinement = self.loc.refiner().map(|r| {
            // Every start's points: the more the registration has, the surer it is.
            let points = sampled.iter().map(|&i| s.voxels[i as usize]).collect();
            r.refine(&distinct(points), &prior)
        });
        times.refine = clock.elapsed().as_secs_f64();
        Ok(Estimate {
            pose: refinement.as_ref().map_or(prior, |r| r.pose),
            regressed,
            refinement,
            voxel_points: s.voxels.len(),
            times,
        })
    }
}

/// What [`localize`] did.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Localized {
    /// Scans localised.
    pub scans: usize,
    /// With refinement: scans per [`Outcome`] (`refined`, or why the regressed pose was
    /// kept).
    pub outcomes: BTreeMap<Outcome, usize>,
    /// Wall time from the first scan read to the last pose, in seconds.
    pub seconds: f64,
    /// The scans' stage times, summed (over all threads).
    pub busy: StageTimes,
}

impl Localized {
    /// Scans localised per second of wall time.
    pub fn scans_per_s(&self) -> f64 {
        self.scans as f64 / self.seconds.max(1e-9)
    }
}

/// Localises every scan of `inputs` with the blob at `model_path` through `front`
/// (sampling the model's M, whatever `front.points` says), with `refine` each pose
/// refined from the points of all the scan's sampling starts. Writes one pose line per scan to `out`
/// (atomically). A model trained on another backbone or preprocessing, or a missing or
/// mismatched refine file, is refused before any scan is read.
pub fn localize(
    model_path: &Path,
    inputs: Vec<(String, ScanIter)>,
    front: &FrontEnd<'_>,
    out: &Path,
    format: PoseFormat,
    refine: bool,
    progress: &ProgressBar,
) -> Result<Localized> {
    let file = ModelFile::open(model_path)?;
    let loc = Localizer::new(&file, refine)?.with_front(front)?;
    let mut outcomes = BTreeMap::new();
    let mut busy = StageTimes::default();
    let t = Instant::now();
    let mut text = String::new();
    let mut confidence = String::new();
    let mut n = 0u64;
    let mut batch: Vec<PosedScan> = Vec::with_capacity(BATCH);
    let mut scans = inputs.into_iter().flat_map(|(_, scans)| scans).peekable();
    while scans.peek().is_some() {
        batch.clear();
        for scan in scans.by_ref().take(BATCH) {
            batch.push(scan?);
        }
        let done: Vec<Result<Estimate, LocalizeError>> = batch
            .par_iter()
            .enumerate()
            .map_init(
                || loc.localizer().scratch(),
                |scratch, (k, scan)| loc.localize(scan, n + k as u64, scratch),
            )
            .collect();
        for (r, scan) in done.into_iter().zip(&batch) {
            let e = r?;
            if let Some(o) = e.outcome() {
                *outcomes.entry(o).or_insert(0) += 1;
            }
            busy.add(&e.times);
            text.push_str(&format.line(scan.scan.timestamp, &e.pose));
            text.push('\n');
            confidence.push_str(&format!(
                "{:.6} {}\n",
                scan.scan.timestamp,
                e.confidence().columns()
            ));
            n += 1;
            progress.inc(1);
        }
    }
    progress.finish_and_clear();
    crate::io::atomic::write(out, text.as_bytes())
        .with_context(|| format!("writing {}", out.display()))?;
    let side = confidence_path(out);
    crate::io::atomic::write(&side, confidence.as_bytes())
        .with_context(|| format!("writing {}", side.display()))?;
    Ok(Localized {
        scans: n as usize,
        outcomes,
        seconds: t.elapsed().as_secs_f64(),
        busy,
    })
}
