//! What a board is flashed with besides its firmware: a model blob, a scan set of
//! recorded scans (the voxel points of each and the frozen backbone's descriptor of every
//! point, [`flashmix_core::scans`]), and the host's own poses of those scans with the
//! same blob, as bit patterns, to check the board's output against.
//!
//! A board runs farthest point sampling and the regressor itself, so a scan set holds
//! every voxel point of a scan (or an even subsample of at most `max_points`, to fit a
//! microcontroller's flash); descriptors are computed on the host from the whole scan.
//! It samples each scan from [`STARTS`]' number of start points spaced through the scan
//! (`flashmix_core::starts::spaced_start`) and keeps the medoid of the answers.

use crate::io::read::ScanIter;
use crate::stages::frontend::{FrontEnd, check_source};
use crate::stages::model::ModelFile;
use anyhow::{Context, Result, bail};
use flashmix_core::scans::{self, ScanView};
use std::path::{Path, PathBuf};

/// The model blob inside a board data folder.
pub const MODEL: &str = "model.fmx";
/// The scan set.
pub const SCANS: &str = "scans.fms";
/// The host's poses, one line per scan: `pose <i> <seven 8-digit hex f32 bit patterns>
/// <the confidence's>` ([`pose_line`]).
pub const EXPECTED: &str = "expected.txt";
/// The sampling starts of each scan, one number (the boards' build reads it; see
/// `boards/board-build`).
pub const STARTS: &str = "starts.txt";

/// One scan as a board receives it.
#[derive(Clone, Debug, PartialEq)]
pub struct BoardScan {
    /// Where it came from.
    pub source: String,
    /// Voxel points (sensor frame).
    pub points: Vec<[f32; 3]>,
    /// Their descriptors, `points.len() x d`.
    pub descriptors: Vec<f32>,
}

/// The first `count` scans of `inputs` through `front`'s preprocessing, cut to at most
/// `max_points` evenly spaced voxel points, with the backbone's descriptors of those
/// points. The board samples them itself, from the first point
/// ([`crate::stages::frontend::StartRule::First`]).
pub fn prepare(
    inputs: Vec<(String, ScanIter)>,
    front: &FrontEnd<'_>,
    count: usize,
    max_points: usize,
) -> Result<Vec<BoardScan>> {
    if max_points == 0 {
        bail!("--max-points must be at least 1");
    }
    let mut out = Vec::new();
    for scan in inputs.into_iter().flat_map(|(_, it)| it).take(count) {
        let scan = scan?;
        let pts = front.voxels(&scan)?;
        let n = pts.len().min(max_points);
        let idx: Vec<u32> = (0..n).map(|i| (i * pts.len() / n) as u32).collect();
        let descriptors = front.describe(&pts, &idx);
        out.push(BoardScan {
            source: scan.source,
            points: idx.iter().map(|&i| pts[i as usize]).collect(),
            descriptors,
        });
    }
    if out.len() < count {
        bail!("asked for {count} scans, the input has {}", out.len());
    }
    Ok(out)
}

/// What [`fn@write`] produced.
#[derive(Clone, Debug)]
pub struct BoardData {
    /// The folder.
    pub dir: PathBuf,
    /// Bytes of the model blob and the scan set.
    pub model_bytes: usize,
    /// Bytes of the scan set.
    pub scan_bytes: usize,
    /// The expected lines, one per scan.
    pub expected: Vec<String>,
}

/// The line a board prints for scan `i` (and [`EXPECTED`] holds): the pose's seven f32
/// bit patterns and the confidence's.
pub fn pose_line(i: usize, e: &flashmix_core::PoseEstimate) -> String {
    format!("pose {i} {} {:08x}", e.bits(), e.confidence_bits())
}

/// Writes `dir/model.fmx` (a copy of the blob at `model`), `dir/scans.fms`,
/// `dir/starts.txt` and `dir/expected.txt`: the host's poses of the scans with that
/// blob, each the medoid of `starts` samplings from the start points the firmware takes
/// (1 to `flashmix_core::starts::MAX`). A model trained on another backbone or
/// preprocessing than `front`'s is refused. Files are written atomically.
pub fn write(
    dir: &Path,
    model: &Path,
    front: &FrontEnd<'_>,
    scans_in: &[BoardScan],
    starts: usize,
) -> Result<BoardData> {
    if !(1..=flashmix_core::starts::MAX).contains(&starts) {
        bail!(
            "--starts {starts}: a board combines 1 to {} sampling starts a scan",
            flashmix_core::starts::MAX
        );
    }
    let file = ModelFile::open(model)?;
    check_source(model, file.source(), &front.source(), "this front end")?;
    let cfg = *file.config();
    let d = cfg.d();
    let reg = file.regressor()?;
    let mut expected = Vec::new();
    for (i, s) in scans_in.iter().enumerate() {
        if s.descriptors.len() != s.points.len() * d {
            bail!(
                "{}: {} descriptor values for {} points, the model {} wants d={d}",
                s.source,
                s.descriptors.len(),
                s.points.len(),
                model.display()
            );
        }
        let mut scratch = vec![0f32; cfg.scratch_len(s.points.len())];
        let each = (0..starts)
            .map(|k| {
                let start = flashmix_core::starts::spaced_start(k, starts, s.points.len());
                reg.localize(&s.points, &s.descriptors, start, &mut scratch, &mut ())
                    .map_err(|e| anyhow::anyhow!("{}: {e}", s.source))
            })
            .collect::<Result<Vec<_>>>()?;
        let e = flashmix_core::starts::combine(&each).context("no sampling start")?;
        expected.push(pose_line(i, &e));
    }
    let views = scans_in.iter().map(|s| ScanView {
        points: &s.points,
        descriptors: &s.descriptors,
    });
    let len = scans::encoded_len(scans_in.iter().map(|s| s.points.len()), d)
        .context("scan set too large")?;
    let mut bytes = vec![0u8; len];
    scans::encode(d as u16, views, &mut bytes)
        .map_err(|e| anyhow::anyhow!("{}: {e}", dir.join(SCANS).display()))?;
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let blob = file.bytes();
    let mut text = expected.join("\n");
    text.push('\n');
    let starts_text = format!("{starts}\n");
    for (name, content) in [
        (MODEL, blob),
        (SCANS, &bytes[..]),
        (STARTS, starts_text.as_bytes()),
        (EXPECTED, text.as_bytes()),
    ] {
        let path = dir.join(name);
        crate::io::atomic::write(&path, content)
            .with_context(|| format!("writing {}", path.display()))?;
    }
    Ok(BoardData {
        dir: dir.to_path_buf(),
        model_bytes: blob.len(),
        scan_bytes: bytes.len(),
        expected,
    })
}
