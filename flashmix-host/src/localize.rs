//! Localisation of recorded scans with a model blob: every scan through the one front
//! end (the model's backbone and preprocessing, checked against what the blob records),
//! then the regressor, and with refinement the regressed pose registered to the stored
//! points of the refine file beside the model ([`crate::refine`]); one pose line per
//! scan. Scans are read in batches of [`BATCH`] and each batch is localised in parallel
//! (rayon); the lines keep the input order.

use crate::evaluate::to_isometry;
use crate::frontend::{FrontEnd, check_source};
use crate::model::ModelFile;
use crate::read::ScanIter;
use crate::refine::Outcome;
use crate::scan::PosedScan;
use anyhow::{Context, Result};
use indicatif::ProgressBar;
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
}

impl Localized {
    /// Scans localised per second of wall time.
    pub fn scans_per_s(&self) -> f64 {
        self.scans as f64 / self.seconds.max(1e-9)
    }
}

/// Localises every scan of `inputs` with the blob at `model_path` through `front`
/// (sampling the model's M, whatever `front.points` says), with `refine` each pose
/// refined from the scan's sampled points. Writes one pose line per scan to `out`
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
    check_source(model_path, file.source(), &front.source(), "this front end")?;
    let model = file.regressor()?;
    let refiner = if refine { Some(file.refiner()?) } else { None };
    let mut outcomes = BTreeMap::new();
    let front = FrontEnd {
        points: file.config().m(),
        ..*front
    };
    let scratch_len = file.config().forward_scratch_len();
    // One scan: its pose line and, with refinement, what refinement did.
    let one = |scratch: &mut Vec<f32>, scan: &PosedScan, n: u64| -> Result<_> {
        let s = front.process(scan, n)?;
        let e = model
            .forward(&s.descriptors, scratch, &mut ())
            .map_err(|e| anyhow::anyhow!("{}: {e}", scan.source))?;
        let mut iso = to_isometry(&(e.pose.translation.map(f64::from), e.pose.rotation));
        let mut outcome = None;
        if let Some(r) = &refiner {
            let done = r.refine(&s.points(), &iso);
            outcome = Some(done.outcome);
            iso = done.pose;
        }
        let line = match format {
            PoseFormat::Tum => crate::poses::write_tum_line(scan.scan.timestamp, &iso),
            PoseFormat::Kitti => crate::poses::write_kitti_line(&iso),
        };
        Ok((line, outcome))
    };
    let t = Instant::now();
    let mut text = String::new();
    let mut n = 0u64;
    let mut batch: Vec<PosedScan> = Vec::with_capacity(BATCH);
    let mut scans = inputs.into_iter().flat_map(|(_, scans)| scans).peekable();
    while scans.peek().is_some() {
        batch.clear();
        for scan in scans.by_ref().take(BATCH) {
            batch.push(scan?);
        }
        let done: Vec<Result<_>> = batch
            .par_iter()
            .enumerate()
            .map_init(
                || vec![0.0; scratch_len],
                |scratch, (k, scan)| one(scratch, scan, n + k as u64),
            )
            .collect();
        for r in done {
            let (line, outcome) = r?;
            if let Some(o) = outcome {
                *outcomes.entry(o).or_insert(0) += 1;
            }
            text.push_str(&line);
            text.push('\n');
            n += 1;
            progress.inc(1);
        }
    }
    progress.finish_and_clear();
    crate::atomic::write(out, text.as_bytes())
        .with_context(|| format!("writing {}", out.display()))?;
    Ok(Localized {
        scans: n as usize,
        outcomes,
        seconds: t.elapsed().as_secs_f64(),
    })
}
