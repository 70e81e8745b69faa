//! Evaluation of exported blobs on a test buffer: poses of every scan, the reference's
//! error measures per model and per sequence, int8 against f32, trajectory pictures,
//! and the typed report `flashmix eval` and `flashmix demo` write as JSON.

use crate::buffer::Buffer;
use crate::model::{F32_BLOB, INT8_BLOB, INT8_CALIBRATED_BLOB, ModelFile};
use anyhow::{Result, bail};
use flashmix_core::pose::Quat;
use flashmix_train::eval::{Metrics, PoseDiff, Poses, evaluate};
use flashmix_train::trainer::Samples;
use serde::Serialize;
use std::collections::BTreeMap;
use std::path::Path;

/// Predicted and true poses of every scan of `buf` by the blob at `model_path`.
pub fn predict(model_path: &Path, buf: &Buffer) -> Result<(Poses, Poses)> {
    let file = ModelFile::open(model_path)?;
    file.require_buffer(buf)?;
    let model = file.regressor()?;
    if buf.is_empty() {
        bail!("{}: the buffer holds no scans", buf.path().display());
    }
    let mut scratch = vec![0.0; file.config().forward_scratch_len()];
    let (mut pred, mut truth) = (Vec::new(), Vec::new());
    for i in 0..buf.len() {
        let raw = buf.descriptors(i)?;
        let e = model.forward(&raw, &mut scratch, &mut ()).map_err(|e| {
            anyhow::anyhow!(
                "{}: scan {i} of {}: {e}",
                model_path.display(),
                buf.path().display()
            )
        })?;
        pred.push((e.pose.translation.map(|v| v as f64), e.pose.rotation));
        truth.push(recorded_pose(buf, i));
    }
    Ok((pred, truth))
}

/// The pose record `i` of `buf` holds, as the error measures take it.
pub fn recorded_pose(buf: &Buffer, i: usize) -> ([f64; 3], Quat) {
    let (t, q) = buf.pose(i);
    (
        t,
        Quat::new(q[0] as f32, q[1] as f32, q[2] as f32, q[3] as f32),
    )
}

/// The poses of the dynamic int8 blob in `model_dir` against its f32 blob's, on every
/// scan of the buffer at `test`.
pub fn int8_vs_f32(model_dir: &Path, test: &Path) -> Result<PoseDiff> {
    let buf = Buffer::open(test)?;
    let (pf, _) = predict(&model_dir.join(F32_BLOB), &buf)?;
    let (pq, _) = predict(&model_dir.join(INT8_BLOB), &buf)?;
    Ok(PoseDiff::between(&pf, &pq))
}

/// One model's errors, with the relocalisation rate at the reference's two thresholds
/// besides the configured one.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ModelMetrics {
    /// Mean translation error (m).
    pub t_mean_m: f64,
    /// Median translation error (m).
    pub t_median_m: f64,
    /// Mean rotation error (deg).
    pub r_mean_deg: f64,
    /// Median rotation error (deg).
    pub r_median_deg: f64,
    /// Share within the configured thresholds.
    pub reloc_rate: f64,
    /// Scans evaluated.
    pub scans: usize,
    /// Share within 5 m and 5 degrees.
    pub reloc_rate_5m_5deg: f64,
    /// Share within 0.25 m and 5 degrees.
    #[serde(rename = "reloc_rate_0.25m_5deg")]
    pub reloc_rate_025m_5deg: f64,
}

impl ModelMetrics {
    fn of(pred: &Poses, truth: &Poses, th: (f64, f64)) -> (ModelMetrics, Metrics) {
        let m = evaluate(pred, truth, th.0, th.1);
        let at = |t, r| evaluate(pred, truth, t, r).reloc_rate;
        let mm = ModelMetrics {
            t_mean_m: m.t_mean_m,
            t_median_m: m.t_median_m,
            r_mean_deg: m.r_mean_deg,
            r_median_deg: m.r_median_deg,
            reloc_rate: m.reloc_rate,
            scans: m.count,
            reloc_rate_5m_5deg: at(5.0, 5.0),
            reloc_rate_025m_5deg: at(0.25, 5.0),
        };
        (mm, m)
    }
}

/// f32 and int8 errors side by side.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct PairMetrics {
    /// The f32 blob.
    pub float: ModelMetrics,
    /// The int8 blob (input scales per row).
    pub int8: ModelMetrics,
}

/// Relocalisation thresholds.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Thresholds {
    /// Metres.
    pub t_m: f64,
    /// Degrees.
    pub r_deg: f64,
}

/// Blob sizes in bytes.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct BlobBytes {
    /// `model.f32.fmx`.
    pub f32: u64,
    /// `model.int8.fmx`.
    pub int8: u64,
}

/// What a training run adds to the report (the demo's).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct TrainInfo {
    /// Wall-clock training time.
    pub train_seconds: f64,
    /// Scans in the training buffer.
    pub train_scans: usize,
    /// Mean loss of the last epoch.
    pub final_loss: Option<f64>,
}

/// The evaluation report.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Report {
    /// The f32 blob on all test scans.
    pub float: ModelMetrics,
    /// The int8 blob on all test scans.
    pub int8: ModelMetrics,
    /// Both per test sequence.
    pub per_sequence: BTreeMap<String, PairMetrics>,
    /// The calibrated int8 blob, when the folder has one.
    pub int8_calibrated: Option<ModelMetrics>,
    /// int8 poses against f32 poses.
    pub int8_vs_float: PoseDiff,
    /// The configured relocalisation thresholds.
    pub reloc_thresholds: Thresholds,
    /// Parameters of the exported model.
    pub parameters: usize,
    /// Blob sizes.
    pub blob_bytes: BlobBytes,
    /// The test buffer.
    pub test_buffer: String,
    /// Trajectory pictures written.
    pub trajectory_png: Vec<String>,
    /// Training figures, when the report comes from a run that trained.
    #[serde(flatten, skip_serializing_if = "Option::is_none")]
    pub train: Option<TrainInfo>,
}

impl Report {
    /// The report as pretty JSON.
    pub fn to_json(&self) -> String {
        serde_json::to_string_pretty(self).unwrap_or_default()
    }
}

/// Evaluates the f32 and int8 blobs in `model_dir` on the buffer at `test` with the
/// relocalisation thresholds `th` (metres, degrees), writing one trajectory picture per
/// test sequence and precision beside the model.
pub fn evaluate_dir(model_dir: &Path, test: &Path, th: (f64, f64)) -> Result<Report> {
    let buf = Buffer::open(test)?;
    let (pf, truth) = predict(&model_dir.join(F32_BLOB), &buf)?;
    let (pq, _) = predict(&model_dir.join(INT8_BLOB), &buf)?;
    let f = buf.footer();
    let mut pngs = Vec::new();
    let mut per_sequence = BTreeMap::new();
    for (s, name) in f.sequences.iter().enumerate() {
        let rows: Vec<usize> = (0..buf.len())
            .filter(|&i| buf.record(i).is_ok_and(|r| r.sequence as usize == s))
            .collect();
        let pick = |v: &Poses| rows.iter().map(|&i| v[i]).collect::<Poses>();
        let xy = |v: &Poses| {
            rows.iter()
                .map(|&i| [v[i].0[0], v[i].0[1]])
                .collect::<Vec<_>>()
        };
        let t = pick(&truth);
        per_sequence.insert(
            name.clone(),
            PairMetrics {
                float: ModelMetrics::of(&pick(&pf), &t, th).0,
                int8: ModelMetrics::of(&pick(&pq), &t, th).0,
            },
        );
        for (tag, pred) in [("f32", &pf), ("int8", &pq)] {
            let path = model_dir.join(format!("trajectory-{name}-{tag}.png"));
            crate::plot::trajectory_png(&path, &xy(&truth), &xy(pred), 800)
                .map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
            pngs.push(path.display().to_string());
        }
    }
    let blob_len = |n: &str| {
        std::fs::metadata(model_dir.join(n))
            .map(|m| m.len())
            .unwrap_or(0)
    };
    let parameters = ModelFile::open(&model_dir.join(F32_BLOB))?
        .config()
        .param_count();
    let calibrated = predict(&model_dir.join(INT8_CALIBRATED_BLOB), &buf)
        .ok()
        .map(|(pc, _)| ModelMetrics::of(&pc, &truth, th).0);
    Ok(Report {
        float: ModelMetrics::of(&pf, &truth, th).0,
        int8: ModelMetrics::of(&pq, &truth, th).0,
        per_sequence,
        int8_calibrated: calibrated,
        int8_vs_float: PoseDiff::between(&pf, &pq),
        reloc_thresholds: Thresholds {
            t_m: th.0,
            r_deg: th.1,
        },
        parameters,
        blob_bytes: BlobBytes {
            f32: blob_len(F32_BLOB),
            int8: blob_len(INT8_BLOB),
        },
        test_buffer: test.display().to_string(),
        trajectory_png: pngs,
        train: None,
    })
}
