//! Building a buffer: each scan through the [`crate::stages::frontend`] (preprocess, farthest
//! point sampling to M from a seeded start, the backbone on the M sampled points with
//! neighbourhoods from all voxel points), f16 descriptors; per-channel statistics over
//! the whole buffer at the end.
//!
//! Scans are processed in parallel in batches and their records streamed, in order, to
//! `<out>.partial`, so memory stays bounded by one batch. An interrupted build (killed,
//! or stopped with [`BuildConfig::stop_after`]) resumes from the records already on disk
//! when run again with the same inputs and settings: the finished buffer is
//! bit-identical to one built in a single run.

use super::BufferError;
use super::format::{self, FORMAT, Footer, Record, crc_ok, record_size};
use crate::io::checksum::hash64;
use crate::io::dataset::InputFiles;
use crate::io::error::ReadError;
use crate::io::read::ScanIter;
use crate::io::scan::PosedScan;
use crate::stages::backbone::Backbone;
use crate::stages::frontend::{FrontEnd, PointAugment, Sampled, preprocess_hash, restart_index};
use crate::stages::preprocess::PreprocessConfig;
use half::vec::HalfFloatVecExt;
use indicatif::ProgressBar;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::fs::{File, OpenOptions};
use std::io::{BufReader, Read, Write};
use std::path::{Path, PathBuf};

/// Encoded records of one batch with what each scan lost on the way, or the first error.
type BatchResult = Vec<Result<(Vec<u8>, ScanCounts), BufferError>>;

/// What the scans of a build held and lost, summed over the scans this run processed
/// (not those a resumed build found done).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct ScanCounts {
    /// Scans.
    pub scans: usize,
    /// Points read (finite ones).
    pub read: usize,
    /// Points the reader dropped as non-finite.
    pub non_finite: usize,
    /// Points outside the range band.
    pub range: usize,
    /// Points cut as ground.
    pub ground: usize,
    /// Voxel points kept.
    pub voxels: usize,
    /// Scans that kept fewer voxel points than M (their samples repeat points).
    pub sparse: usize,
}

impl ScanCounts {
    fn add(&mut self, o: &ScanCounts) {
        self.scans += o.scans;
        self.read += o.read;
        self.non_finite += o.non_finite;
        self.range += o.range;
        self.ground += o.ground;
        self.voxels += o.voxels;
        self.sparse += o.sparse;
    }
}

/// Settings of a build.
#[derive(Clone, Debug, PartialEq)]
pub struct BuildConfig {
    /// Scan cleaning.
    pub preprocess: PreprocessConfig,
    /// M, points kept per scan (1024 outdoor, 512 indoor in the reference).
    pub points: usize,
    /// Seed of each scan's sampling start point.
    pub seed: u64,
    /// Records per scan: the first as recorded, each other one with its own sampling
    /// start and the scan changed by `augment` (a training buffer's extra passes; a test
    /// buffer keeps 1).
    pub passes: usize,
    /// The change of the extra passes.
    pub augment: PointAugment,
    /// Scans closer than this (metres) to the previous kept scan of their sequence are
    /// skipped ([`crate::io::dataset::thin`]; 0: every scan).
    pub min_spacing_m: f64,
    /// Scans processed in parallel between writes (bounds memory).
    pub batch: usize,
    /// Stop (as if interrupted) once this many records are on disk: for tests and for
    /// building in steps.
    pub stop_after: Option<usize>,
    /// The input files ([`crate::io::dataset::fingerprint`]): a partial build resumes only
    /// on the same files, or on files that differ only in the one whose read stopped it.
    /// Empty: not known (the name of each sequence is still checked).
    pub inputs: InputFiles,
}

impl Default for BuildConfig {
    fn default() -> Self {
        BuildConfig {
            preprocess: PreprocessConfig::default(),
            points: 1024,
            seed: 0,
            passes: 1,
            augment: PointAugment::default(),
            min_spacing_m: 0.0,
            batch: 64,
            stop_after: None,
            inputs: InputFiles::default(),
        }
    }
}

impl BuildConfig {
    /// The front end this build runs on every scan: FPS starts seeded per scan.
    pub fn front_end<'b>(&self, backbone: &'b dyn Backbone) -> FrontEnd<'b> {
        FrontEnd::seeded(self.preprocess, self.points, self.seed, backbone)
    }

    /// Hash of everything in the pipeline that changes a record (not `batch` or
    /// `stop_after`).
    pub fn pipeline_hash(&self) -> u64 {
        let mut key = format!(
            "v2 {:016x} {} {} {} {:?}",
            preprocess_hash(&self.preprocess),
            self.points,
            self.seed,
            self.passes,
            self.augment
        );
        // Appended only when set, so builds without thinning keep their hash (and a
        // partial build of an earlier release still resumes).
        if self.min_spacing_m > 0.0 {
            key.push_str(&format!(" spacing {}", self.min_spacing_m));
        }
        hash64(key.as_bytes())
    }
}

/// What a build did.
#[derive(Clone, Debug, PartialEq)]
pub struct BuildSummary {
    /// Records in the finished buffer (scans times passes).
    pub scans: usize,
    /// Scans found already done in a partial build.
    pub resumed_from: usize,
    /// The finished buffer.
    pub path: PathBuf,
    /// What the scans processed in this run held and lost.
    pub counts: ScanCounts,
}

/// What a partial build was started with; resuming requires a match
/// ([`BuildMeta::resumes`]).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
struct BuildMeta {
    version: u16,
    points: u32,
    channels: u32,
    backbone_id: String,
    backbone_hash: u64,
    pipeline_hash: u64,
    preprocess_hash: u64,
    sequences: Vec<String>,
    inputs: InputFiles,
    /// The name hash ([`InputFiles::name_hash`]) of the file whose read stopped the
    /// build, if one did: the rerun may find it fixed, removed or replaced.
    failed: Option<u64>,
}

impl BuildMeta {
    /// Whether a partial build begun as `self` may be continued as `now`: the same in
    /// everything, or, after a failed read, differing only in the file that failed.
    fn resumes(&self, now: &BuildMeta) -> bool {
        let same_but_files = BuildMeta {
            inputs: now.inputs.clone(),
            failed: now.failed,
            ..self.clone()
        } == *now;
        same_but_files
            && (self.inputs == now.inputs
                || self
                    .failed
                    .is_some_and(|f| self.inputs.differ_only_in(&now.inputs, f)))
    }
}

fn partial_paths(out: &Path) -> (PathBuf, PathBuf) {
    let mut p = out.as_os_str().to_owned();
    p.push(".partial");
    let mut m = p.clone();
    m.push(".meta");
    (PathBuf::from(p), PathBuf::from(m))
}

/// Takes `file`'s exclusive lock (`fs4`: `flock` on Unix, `LockFileEx` on Windows),
/// waiting up to 2 s for it: a lock another build holds for minutes is refused, one a
/// just-finished build's forked child still shares for a moment is not.
fn lock(file: &File) -> Result<(), fs4::TryLockError> {
    for _ in 0..40 {
        match fs4::FileExt::try_lock(file) {
            Err(fs4::TryLockError::WouldBlock) => {
                std::thread::sleep(std::time::Duration::from_millis(50))
            }
            other => return other,
        }
    }
    fs4::FileExt::try_lock(file)
}

/// One scan to the bytes of its records (one per pass), through the one front end.
fn process(
    scan: &PosedScan,
    sequence: u32,
    index: u64,
    front: &FrontEnd<'_>,
    cfg: &BuildConfig,
) -> Result<(Vec<u8>, ScanCounts), BufferError> {
    let (m, d) = (front.points, front.backbone.channels());
    let passes = cfg.passes.max(1) as u64;
    let mut out = Vec::with_capacity(passes as usize * record_size(m, d));
    let counts_of = |s: &Sampled| ScanCounts {
        scans: 1,
        read: s.stats.input,
        non_finite: scan.scan.dropped_non_finite,
        range: s.stats.range,
        ground: s.stats.ground,
        voxels: s.voxels.len(),
        sparse: usize::from(s.voxels.len() < m),
    };
    // A record of `pass`, the scan as that pass saw it (its pose turned with its points).
    let record = |pass: &PosedScan,
                  voxels: &[[f32; 3]],
                  idx: &[u32],
                  descriptors: &[f32],
                  out: &mut Vec<u8>| {
        Record {
            sequence,
            voxel_points: voxels.len() as u32,
            timestamp: pass.scan.timestamp,
            pose: pass.pose,
            xyz: idx.iter().map(|&i| voxels[i as usize]).collect(),
            descriptors: Vec::from_f32_slice(descriptors),
        }
        .encode(out);
    };
    if cfg.augment.is_identity() {
        // Every pass is the same points from another start (a test buffer's): one
        // preprocessing, one kd-tree and one backbone call for all of them.
        let (s, others, _) = front.process_starts(scan, index, passes)?;
        record(scan, &s.voxels, &s.idx, &s.descriptors, &mut out);
        for (idx, descriptors) in &others {
            record(scan, &s.voxels, idx, descriptors, &mut out);
        }
        return Ok((out, counts_of(&s)));
    }
    let mut counts = ScanCounts::default();
    for pass in 0..passes {
        let changed;
        let scan = if pass == 0 {
            scan
        } else {
            changed = cfg.augment.apply(scan, cfg.seed, index, pass);
            &changed
        };
        // Pass 0 samples as a one-pass build does; the others from starts of their own.
        let s = front.process(scan, restart_index(index, pass))?;
        if pass == 0 {
            counts = counts_of(&s);
        }
        record(scan, &s.voxels, &s.idx, &s.descriptors, &mut out);
    }
    Ok((out, counts))
}

/// Scans already complete in a partial file (`per_scan` records of `rs` bytes each);
/// the file is cut back to them.
fn resume_point(partial: &Path, rs: usize, per_scan: usize) -> Result<usize, BufferError> {
    let mut f = OpenOptions::new()
        .read(true)
        .write(true)
        .open(partial)
        .map_err(|e| BufferError::io(partial, e))?;
    let len = f.metadata().map_err(|e| BufferError::io(partial, e))?.len() as usize;
    let mut done = 0;
    let mut buf = vec![0u8; rs];
    let mut r = BufReader::new(&mut f);
    while (done + 1) * rs <= len {
        r.read_exact(&mut buf)
            .map_err(|e| BufferError::io(partial, e))?;
        if !crc_ok(&buf) {
            break;
        }
        done += 1;
    }
    drop(r);
    let scans = done / per_scan;
    f.set_len((scans * per_scan * rs) as u64)
        .map_err(|e| BufferError::io(partial, e))?;
    Ok(scans)
}

/// Builds the buffer of `inputs` (named sequences, in order) at `out`.
pub fn build(
    inputs: Vec<(String, ScanIter)>,
    backbone: &dyn Backbone,
    cfg: &BuildConfig,
    out: &Path,
    progress: &ProgressBar,
) -> Result<BuildSummary, BufferError> {
    let (m, d) = (cfg.points, backbone.channels());
    let meta = BuildMeta {
        version: FORMAT.version,
        points: m as u32,
        channels: d as u32,
        backbone_id: backbone.id().to_string(),
        backbone_hash: backbone.config_hash(),
        pipeline_hash: cfg.pipeline_hash(),
        preprocess_hash: preprocess_hash(&cfg.preprocess),
        sequences: inputs.iter().map(|(n, _)| n.clone()).collect(),
        inputs: cfg.inputs.clone(),
        failed: None,
    };
    // A symbolic link as `out` is written through; the partial file lives beside the
    // target.
    let out = &crate::io::atomic::write_target(out).map_err(|e| BufferError::io(out, e))?;
    crate::io::atomic::make_parent(out).map_err(|e| BufferError::io(out, e))?;
    let mut part = Partial::open(out, &meta, record_size(m, d), cfg.passes.max(1))?;
    let inputs: Vec<(String, ScanIter)> = inputs
        .into_iter()
        .map(|(n, it)| (n, crate::io::dataset::thin(it, cfg.min_spacing_m)))
        .collect();
    if let Some(t) = crate::io::dataset::known_scans(&inputs) {
        progress.set_length(t as u64);
    }
    progress.set_position(part.resumed_from as u64);
    let front = cfg.front_end(backbone);
    let (written, counts, unread) = part.stream(inputs, &front, cfg, progress)?;
    if let Some(e) = unread {
        part.write_meta(&BuildMeta {
            failed: Some(InputFiles::name_hash(e.path())),
            ..meta
        })?;
        return Err(e.into());
    }
    if cfg.stop_after.is_some_and(|s| written >= s) {
        return Err(BufferError::Interrupted {
            path: part.path,
            done: written,
        });
    }
    let records = written * cfg.passes.max(1);
    let resumed_from = part.resumed_from;
    part.finish(meta, records, out)?;
    progress.finish_and_clear();
    Ok(BuildSummary {
        scans: records,
        resumed_from,
        path: out.to_path_buf(),
        counts,
    })
}

/// The `.partial` file a build appends its records to, locked, with the build's
/// settings beside it (`.partial.meta`) so that a rerun resumes only the same build.
struct Partial {
    file: std::fs::File,
    path: PathBuf,
    meta_path: PathBuf,
    /// Scans already in the file when this build started.
    resumed_from: usize,
}

impl Partial {
    /// Opens and locks the partial file of `out`, then resumes it where its settings
    /// are `meta`'s, or empties it.
    fn open(
        out: &Path,
        meta: &BuildMeta,
        record_size: usize,
        passes: usize,
    ) -> Result<Partial, BufferError> {
        let (path, meta_path) = partial_paths(out);
        // The partial file is locked before anything is decided about it, so that a second
        // build of the same `out` neither truncates nor appends to a running one's.
        let file = OpenOptions::new()
            .create(true)
            .append(true)
            .open(&path)
            .map_err(|e| BufferError::io(&path, e))?;
        lock(&file).map_err(|_| BufferError::Busy { path: path.clone() })?;
        let old = std::fs::read(&meta_path)
            .ok()
            .and_then(|b| postcard::from_bytes::<BuildMeta>(&b).ok());
        let mut part = Partial {
            file,
            path,
            meta_path,
            resumed_from: 0,
        };
        match old {
            Some(old) if old.resumes(meta) => {
                if old != *meta {
                    part.write_meta(meta)?;
                }
                part.resumed_from = resume_point(&part.path, record_size, passes)?;
            }
            _ => {
                part.file
                    .set_len(0)
                    .map_err(|e| BufferError::io(&part.path, e))?;
                part.write_meta(meta)?;
            }
        }
        Ok(part)
    }

    /// Records the build's settings beside the partial file.
    fn write_meta(&self, meta: &BuildMeta) -> Result<(), BufferError> {
        let bytes = postcard::to_stdvec(meta).map_err(|e| BufferError::Damaged {
            path: self.meta_path.clone(),
            what: e.to_string(),
        })?;
        crate::io::atomic::write(&self.meta_path, &bytes)
            .map_err(|e| BufferError::io(&self.meta_path, e))
    }

    /// Streams the scans past the resume point through the front end into the file, a
    /// batch at a time (reading, on this thread, overlaps with processing the previous
    /// batch on rayon's), until the inputs end, `cfg.stop_after` scans are written, or a
    /// scan cannot be read: that ends the build, but only after every scan before it is
    /// on disk, so that the rerun resumes there. The scans written in all, what the
    /// preprocessing dropped, and the read error if one ended it.
    fn stream(
        &mut self,
        inputs: Vec<(String, ScanIter)>,
        front: &FrontEnd<'_>,
        cfg: &BuildConfig,
        progress: &ProgressBar,
    ) -> Result<(usize, ScanCounts, Option<ReadError>), BufferError> {
        let resumed_from = self.resumed_from;
        let (file, partial) = (&mut self.file, &self.path);
        let mut counts = ScanCounts::default();
        let (written, unread) =
            std::thread::scope(|scope| -> Result<(usize, Option<ReadError>), BufferError> {
                let mut written = resumed_from;
                let counts = &mut counts;
                let mut pending: Option<std::thread::ScopedJoinHandle<'_, BatchResult>> = None;
                let mut write = |handle: std::thread::ScopedJoinHandle<'_, BatchResult>,
                                 written: &mut usize| {
                    let recs = handle.join().map_err(|_| BufferError::Damaged {
                        path: partial.clone(),
                        what: "a worker thread panicked".into(),
                    })?;
                    for r in recs {
                        let (bytes, c) = r?;
                        counts.add(&c);
                        file.write_all(&bytes)
                            .map_err(|e| BufferError::io(partial, e))?;
                        *written += 1;
                        progress.inc(1);
                    }
                    Ok::<(), BufferError>(())
                };
                let mut scans = inputs
                    .into_iter()
                    .enumerate()
                    .flat_map(|(q, (_, it))| it.map(move |s| (q as u32, s)))
                    .enumerate();
                let target = cfg.stop_after.unwrap_or(usize::MAX);
                let mut queued = resumed_from;
                let mut unread = None;
                while unread.is_none() {
                    let mut batch: Vec<(PosedScan, u32, u64)> =
                        Vec::with_capacity(cfg.batch.max(1));
                    while batch.len() < cfg.batch.max(1) && queued < target {
                        let Some((g, (q, scan))) = scans.next() else {
                            break;
                        };
                        if g < resumed_from {
                            continue;
                        }
                        match scan {
                            Ok(s) => batch.push((s, q, g as u64)),
                            Err(e) => {
                                unread = Some(e);
                                break;
                            }
                        }
                        queued += 1;
                    }
                    if let Some(h) = pending.take() {
                        write(h, &mut written)?;
                    }
                    if batch.is_empty() {
                        break;
                    }
                    pending = Some(scope.spawn(move || {
                        batch
                            .par_iter()
                            .map(|(s, q, g)| process(s, *q, *g, front, cfg))
                            .collect()
                    }));
                }
                if let Some(h) = pending.take() {
                    write(h, &mut written)?;
                }
                Ok((written, unread))
            })?;
        file.sync_all().map_err(|e| BufferError::io(partial, e))?;
        Ok((written, counts, unread))
    }

    /// Appends the footer (the records' statistics, the inputs' identity) and renames
    /// the file to `out`.
    fn finish(mut self, meta: BuildMeta, records: usize, out: &Path) -> Result<(), BufferError> {
        let (m, d) = (meta.points as usize, meta.channels as usize);
        let (mean, std) = statistics(&self.path, records, m, d)?;
        let footer = Footer {
            points: meta.points,
            channels: meta.channels,
            count: records as u64,
            backbone_id: meta.backbone_id,
            backbone_hash: meta.backbone_hash,
            preprocess_hash: meta.preprocess_hash,
            sequences: meta.sequences,
            mean,
            std,
        };
        let tail = format::encode_footer(&footer).map_err(|e| BufferError::Damaged {
            path: self.path.clone(),
            what: e.to_string(),
        })?;
        self.file
            .write_all(&tail)
            .map_err(|e| BufferError::io(&self.path, e))?;
        self.file
            .sync_all()
            .map_err(|e| BufferError::io(&self.path, e))?;
        std::fs::rename(&self.path, out).map_err(|e| BufferError::io(out, e))?;
        let _ = std::fs::remove_file(&self.meta_path);
        Ok(())
    }
}

/// Per-channel mean and (population) standard deviation over all records, streamed.
fn statistics(
    partial: &Path,
    count: usize,
    m: usize,
    d: usize,
) -> Result<(Vec<f32>, Vec<f32>), BufferError> {
    let rs = record_size(m, d);
    let f = File::open(partial).map_err(|e| BufferError::io(partial, e))?;
    let mut r = BufReader::with_capacity(1 << 20, f);
    let (mut sum, mut sq) = (vec![0f64; d], vec![0f64; d]);
    let mut buf = vec![0u8; rs];
    for _ in 0..count {
        r.read_exact(&mut buf)
            .map_err(|e| BufferError::io(partial, e))?;
        let mut values = format::descriptor_values(&buf, m, d);
        // A row's d values at a time: channel k is the k-th of each.
        for _ in 0..m {
            for ((s, q), v) in sum.iter_mut().zip(sq.iter_mut()).zip(values.by_ref()) {
                let v = v.to_f64();
                *s += v;
                *q += v * v;
            }
        }
    }
    let n = (count * m).max(1) as f64;
    let mean: Vec<f32> = sum.iter().map(|s| (s / n) as f32).collect();
    let std = sum
        .iter()
        .zip(&sq)
        .map(|(s, q)| ((q / n - (s / n).powi(2)).max(0.0)).sqrt() as f32)
        .collect();
    Ok((mean, std))
}
