//! Evaluation of exported blobs on a test buffer, through [`Localizer`]: poses of every
//! scan, the reference's error measures per model and per sequence, int8 against f32,
//! trajectory pictures, and the typed report `flashmix eval` and `flashmix demo` write
//! as JSON.

use crate::io::poses::from_core;
use crate::runs::localize::Confidence;
use crate::runs::localize::Localizer;
use crate::stages::buffer::Buffer;
use crate::stages::model::{F32_BLOB, INT8_BLOB, INT8_CALIBRATED_BLOB, ModelFile, Variant};
use crate::stages::refine::{Outcome, Refinement};
use anyhow::{Result, bail};
use flashmix_core::PoseEstimate;
use flashmix_train::eval::{Metrics, PoseDiff, Poses, Ranking, Sparsification, evaluate};
use serde::Serialize;
use std::collections::BTreeMap;
use std::path::Path;

/// Predicted and true poses of every scan of `buf` by the blob at `model_path`.
pub fn predict(model_path: &Path, buf: &Buffer) -> Result<(Poses, Poses)> {
    let (estimates, truth) = predict_estimates(model_path, buf)?;
    Ok((poses_of(&estimates), truth))
}

/// The poses of the core's estimates, as the host holds them ([`from_core`]).
pub fn poses_of(estimates: &[PoseEstimate]) -> Poses {
    estimates.iter().map(|e| from_core(&e.pose)).collect()
}

/// Each scan's translation error (m) and rotation error (degrees) of `pred` against
/// `truth`.
pub fn scan_errors(pred: &Poses, truth: &Poses) -> (Vec<f64>, Vec<f64>) {
    pred.iter()
        .zip(truth)
        .map(|(p, t)| {
            (
                flashmix_train::eval::translation_error(p, t),
                flashmix_train::eval::rotation_error_deg(p, t),
            )
        })
        .unzip()
}

/// [`predict`] with the core's whole estimates (region certainty included): one per
/// scan ([`Buffer::scans`]), the medoid of its records' where it has several
/// ([`flashmix_core::starts::combine`]).
pub fn predict_estimates(model_path: &Path, buf: &Buffer) -> Result<(Vec<PoseEstimate>, Poses)> {
    let file = ModelFile::open(model_path)?;
    file.require_buffer(buf)?;
    let loc = Localizer::new(&file, false)?;
    if buf.is_empty() {
        bail!("{}: the buffer holds no scans", buf.path().display());
    }
    let mut scratch = loc.scratch();
    let (mut pred, mut truth) = (Vec::new(), Vec::new());
    let mut starts = Vec::new();
    for scan in buf.scans() {
        starts.clear();
        for i in scan.clone() {
            let raw = buf.descriptors(i)?;
            starts.push(loc.regress(&raw, &mut scratch).map_err(|e| {
                anyhow::anyhow!(
                    "{}: record {i} of {}: {e}",
                    model_path.display(),
                    buf.path().display()
                )
            })?);
        }
        pred.extend(flashmix_core::starts::combine(&starts));
        truth.push(buf.pose_of(scan.start));
    }
    Ok((pred, truth))
}

/// `prior` (one pose per scan of `buf`, as [`predict`] gives them) refined against the
/// refine file beside the blob at `model_path`, with the sampled points of all of each
/// scan's records (its sampling starts; [`crate::stages::frontend::distinct`]), as
/// `localize` registers them; the refined poses, each scan's refinement, the seconds
/// refinement took (one thread) and the stored points it registered against.
pub fn refine_poses(model_path: &Path, buf: &Buffer, prior: &Poses) -> Result<Refined> {
    let scans = buf.scans();
    if prior.len() != scans.len() {
        bail!(
            "{}: {} poses to refine for {} scans",
            buf.path().display(),
            prior.len(),
            scans.len()
        );
    }
    let file = ModelFile::open(model_path)?;
    file.require_buffer(buf)?;
    let loc = Localizer::new(&file, true)?;
    let t0 = std::time::Instant::now();
    let mut done = Vec::with_capacity(scans.len());
    for (scan, p) in scans.iter().zip(prior) {
        let mut points = Vec::new();
        for i in scan.clone() {
            points.extend(buf.record(i)?.xyz);
        }
        let points = crate::stages::frontend::distinct(points);
        done.extend(loc.refine(&points, p));
    }
    let secs = t0.elapsed().as_secs_f64();
    let poses = done.iter().map(|r| r.pose).collect();
    Ok(Refined {
        poses,
        done,
        secs,
        stored_points: loc.refiner().map_or(0, |r| r.map().points.len()),
    })
}

/// What [`refine_poses`] gives.
#[derive(Clone, Debug)]
pub struct Refined {
    /// The refined poses.
    pub poses: Poses,
    /// Each scan's refinement.
    pub done: Vec<Refinement>,
    /// Seconds refinement took in all (one thread).
    pub secs: f64,
    /// Points of the refine file.
    pub stored_points: usize,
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
    /// The int8 poses refined, when refinement ran.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub int8_refine: Option<ModelMetrics>,
}

/// How well a variant's confidence ([`Confidence`]) ranks its errors, a failure being an
/// estimate outside the report's relocalisation thresholds.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ConfidenceReport {
    /// The variant.
    pub model: &'static str,
    /// Estimates outside the thresholds.
    pub failures: usize,
    /// The chance that a failed estimate is less confident than a good one (`null`
    /// where there are no failures, no successes or no confidence).
    pub auroc: Option<f64>,
    /// Median translation error (m) of the 90 % most confident estimates.
    pub t_median_top90_m: Option<f64>,
    /// The same chance for the position uncertainty (`sigma_m`, the covariance's size;
    /// an unknown one counted as the largest).
    pub sigma_auroc: Option<f64>,
    /// The median of each estimate's position error over its `sigma_m`: 1.54 for a
    /// calibrated isotropic Gaussian, more where the covariance is too small.
    pub error_over_sigma_median: Option<f64>,
    /// How well `sigma_m` orders the position errors (AUSE of the sparsification
    /// curves, each divided by the mean error; 0: in the errors' order).
    pub sigma_ause: Option<f64>,
    /// The same area for an order that knows nothing, to read `sigma_ause` against.
    pub random_ause: Option<f64>,
    /// How well the rotation uncertainty (`sigma_rad`) orders the rotation errors, in
    /// the same way.
    pub sigma_rot_ause: Option<f64>,
    /// The random order's area for the rotation errors.
    pub random_rot_ause: Option<f64>,
}

/// How well the confidences `c` rank the translation errors `te` (m) and rotation errors
/// `re` of estimates of which `failed` failed: the confidence's and the position
/// uncertainty's measures ([`Ranking`]), and the rotation errors' sparsification by the
/// rotation uncertainty. What the accuracy protocol and the report both give.
pub fn rank_confidences(
    te: &[f64],
    re: &[f64],
    failed: &[bool],
    c: &[Confidence],
) -> (Ranking, Sparsification) {
    let value: Vec<f64> = c.iter().map(|c| c.value).collect();
    let sigma: Vec<f64> = c.iter().map(|c| c.sigma_m).collect();
    let sigma_rad: Vec<f64> = c.iter().map(Confidence::sigma_rad).collect();
    (
        Ranking::of(te, failed, &value, &sigma),
        Sparsification::of(re, &sigma_rad),
    )
}

impl ConfidenceReport {
    fn of(v: Variant, pred: &Poses, truth: &Poses, c: &[Confidence], th: (f64, f64)) -> Self {
        let (te, re) = scan_errors(pred, truth);
        let failed: Vec<bool> = te
            .iter()
            .zip(&re)
            .map(|(t, r)| *t >= th.0 || *r >= th.1)
            .collect();
        let (rank, rot) = rank_confidences(&te, &re, &failed, c);
        let finite = |x: f64| x.is_finite().then_some(x);
        ConfidenceReport {
            model: v.name(),
            failures: rank.failures,
            auroc: finite(rank.auroc),
            t_median_top90_m: finite(rank.t_median_top90_m),
            sigma_auroc: finite(rank.sigma_auroc),
            error_over_sigma_median: finite(rank.error_over_sigma_median),
            sigma_ause: finite(rank.sparsification.ause),
            random_ause: finite(rank.sparsification.random),
            sigma_rot_ause: finite(rot.ause),
            random_rot_ause: finite(rot.random),
        }
    }
}

/// The variants that ran and their poses.
fn models_of<'a>(
    pf: &'a Poses,
    pq: &'a Poses,
    r: Option<&'a Refined>,
) -> Vec<(Variant, &'a Poses)> {
    let mut v = vec![(Variant::F32, pf), (Variant::Int8, pq)];
    if let Some(r) = r {
        v.push((Variant::Int8Refine, &r.poses));
    }
    v
}

/// What refinement of the int8 poses did.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct RefineReport {
    /// Errors of the refined poses.
    pub metrics: ModelMetrics,
    /// Scans per [`Outcome`] (`refined`, or why the regressed pose was kept).
    pub outcomes: BTreeMap<&'static str, usize>,
    /// Median share of a scan's points on stored points, at the regressed and at the
    /// registered pose.
    pub fitness_median: [f64; 2],
    /// Refinement time per scan (ms, one thread).
    pub refine_ms_per_scan: f64,
    /// Regression (int8, one thread) time per scan (ms), for comparison.
    pub regress_ms_per_scan: f64,
    /// Points in the refine file.
    pub stored_points: usize,
}

impl RefineReport {
    fn of(
        done: &[Refinement],
        metrics: ModelMetrics,
        refine_secs: f64,
        regress_secs: f64,
        stored_points: usize,
    ) -> RefineReport {
        let n = done.len().max(1) as f64;
        let mut outcomes: BTreeMap<&'static str, usize> =
            Outcome::ALL.iter().map(|o| (o.name(), 0)).collect();
        for r in done {
            *outcomes.entry(r.outcome.name()).or_default() += 1;
        }
        let med = |f: fn(&Refinement) -> f64| {
            let mut v: Vec<f64> = done.iter().map(f).collect();
            flashmix_train::eval::median(&mut v)
        };
        RefineReport {
            metrics,
            outcomes,
            fitness_median: [med(|r| r.fitness_prior), med(|r| r.fitness)],
            refine_ms_per_scan: 1e3 * refine_secs / n,
            regress_ms_per_scan: 1e3 * regress_secs / n,
            stored_points,
        }
    }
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
    /// The int8 poses refined against the model folder's refine file, when asked for.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub int8_refine: Option<RefineReport>,
    /// How well each variant's confidence ranks its errors.
    pub confidence: Vec<ConfidenceReport>,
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
    /// The metrics of each variant that ran, in [`Variant::ALL`]'s order.
    pub fn variants(&self) -> Vec<(Variant, &ModelMetrics)> {
        let mut rows = vec![(Variant::F32, &self.float), (Variant::Int8, &self.int8)];
        if let Some(r) = &self.int8_refine {
            rows.push((Variant::Int8Refine, &r.metrics));
        }
        rows
    }

    /// The report as pretty JSON.
    pub fn to_json(&self) -> String {
        serde_json::to_string_pretty(self).unwrap_or_default()
    }
}

/// Evaluates the f32 and int8 blobs in `model_dir` on the buffer at `test` with the
/// relocalisation thresholds `th` (metres, degrees), with `refine` also the int8 poses
/// refined against the folder's refine file, writing one trajectory picture and one TUM
/// pose file per test sequence and model beside the model, and the recorded poses as
/// `poses-<sequence>-truth.tum`.
pub fn evaluate_dir(model_dir: &Path, test: &Path, th: (f64, f64), refine: bool) -> Result<Report> {
    let buf = Buffer::open(test)?;
    let p = Predictions::of(model_dir, &buf, refine)?;
    let mut pngs = Vec::new();
    let mut per_sequence = BTreeMap::new();
    // Each scan's sequence and timestamp, from its first record.
    let mut heads = Vec::new();
    for scan in buf.scans() {
        let r = buf.record(scan.start)?;
        heads.push((r.sequence as usize, r.timestamp));
    }
    for (s, name) in buf.footer().sequences.iter().enumerate() {
        let rows: Vec<usize> = (0..heads.len()).filter(|&j| heads[j].0 == s).collect();
        let times: Vec<f64> = rows.iter().map(|&j| heads[j].1).collect();
        let metrics = p.write_sequence(model_dir, name, &rows, &times, th, &mut pngs)?;
        per_sequence.insert(
            name.clone(),
            PairMetrics {
                float: metrics[0].clone(),
                int8: metrics[1].clone(),
                int8_refine: metrics.get(2).cloned(),
            },
        );
    }
    let blob_len = |n: &str| {
        std::fs::metadata(model_dir.join(n))
            .map(|m| m.len())
            .unwrap_or(0)
    };
    let parameters = ModelFile::open(&model_dir.join(F32_BLOB))?
        .config()
        .param_count();
    let truth = &p.truth;
    let calibrated = predict(&model_dir.join(INT8_CALIBRATED_BLOB), &buf)
        .ok()
        .map(|(pc, _)| ModelMetrics::of(&pc, truth, th).0);
    let confidence = p
        .variants()
        .into_iter()
        .zip(&p.confidences)
        .map(|((v, pred), c)| ConfidenceReport::of(v, pred, truth, c, th))
        .collect();
    Ok(Report {
        float: ModelMetrics::of(&p.f32, truth, th).0,
        int8: ModelMetrics::of(&p.int8, truth, th).0,
        per_sequence,
        int8_calibrated: calibrated,
        int8_refine: p.refined.as_ref().map(|r| {
            RefineReport::of(
                &r.done,
                ModelMetrics::of(&r.poses, truth, th).0,
                r.secs,
                p.regress_secs,
                r.stored_points,
            )
        }),
        confidence,
        int8_vs_float: PoseDiff::between(&p.f32, &p.int8),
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

/// Every variant's poses of a test buffer, with their confidences: what
/// [`evaluate_dir`] reports and writes.
struct Predictions {
    f32: Poses,
    int8: Poses,
    /// The int8 poses refined, where asked for.
    refined: Option<Refined>,
    /// The recorded poses.
    truth: Poses,
    /// Each variant's confidences, in [`Variant::ALL`]'s order.
    confidences: Vec<Vec<Confidence>>,
    /// Seconds the int8 regression took.
    regress_secs: f64,
}

impl Predictions {
    /// The f32 and int8 blobs of `model_dir` on every scan of `buf`, and the int8
    /// poses refined where `refine` asks for it.
    fn of(model_dir: &Path, buf: &Buffer, refine: bool) -> Result<Predictions> {
        let (ef, truth) = predict_estimates(&model_dir.join(F32_BLOB), buf)?;
        let t0 = std::time::Instant::now();
        let (eq, _) = predict_estimates(&model_dir.join(INT8_BLOB), buf)?;
        let regress_secs = t0.elapsed().as_secs_f64();
        let int8 = poses_of(&eq);
        let refined = if refine {
            Some(refine_poses(&model_dir.join(INT8_BLOB), buf, &int8)?)
        } else {
            None
        };
        let mut confidences = vec![Confidence::all(&ef, None), Confidence::all(&eq, None)];
        if let Some(r) = &refined {
            confidences.push(Confidence::all(&eq, Some(&r.done)));
        }
        Ok(Predictions {
            f32: poses_of(&ef),
            int8,
            refined,
            truth,
            confidences,
            regress_secs,
        })
    }

    /// The variants that ran and their poses.
    fn variants(&self) -> Vec<(Variant, &Poses)> {
        models_of(&self.f32, &self.int8, self.refined.as_ref())
    }

    /// The metrics of each variant on the scans `rows` (one sequence, `name`, recorded at
    /// `times`), and beside the model: each variant's trajectory picture (its path pushed
    /// to `pngs`), its poses as TUM lines and their confidences, and the recorded poses.
    fn write_sequence(
        &self,
        model_dir: &Path,
        name: &str,
        rows: &[usize],
        times: &[f64],
        th: (f64, f64),
        pngs: &mut Vec<String>,
    ) -> Result<Vec<ModelMetrics>> {
        let truth = &self.truth;
        let pick = |v: &Poses| rows.iter().map(|&i| v[i]).collect::<Poses>();
        let xy = |v: &Poses| {
            rows.iter()
                .map(|&i| [v[i].translation.x, v[i].translation.y])
                .collect::<Vec<_>>()
        };
        let t = pick(truth);
        let models = self.variants();
        let metrics: Vec<ModelMetrics> = models
            .iter()
            .map(|(_, pred)| ModelMetrics::of(&pick(pred), &t, th).0)
            .collect();
        // The poses as TUM lines, the recorded ones too, for evo and Foxglove.
        let write_tum = |tag: &str, pred: &Poses| -> Result<()> {
            let tum = model_dir.join(format!("poses-{name}-{tag}.tum"));
            let text: String = rows
                .iter()
                .zip(times)
                .map(|(&i, &t)| crate::io::poses::write_tum_line(t, &pred[i]) + "\n")
                .collect();
            crate::io::atomic::write(&tum, text.as_bytes())
                .map_err(|e| anyhow::anyhow!("writing {}: {e}", tum.display()))
        };
        // Beside each variant's poses, their confidences (as `localize` writes them).
        let write_confidence = |tag: &str, c: &[Confidence]| -> Result<()> {
            let path = model_dir.join(format!("poses-{name}-{tag}.confidence"));
            let text: String = rows
                .iter()
                .zip(times)
                .map(|(&i, &t)| format!("{t:.6} {}\n", c[i].columns()))
                .collect();
            crate::io::atomic::write(&path, text.as_bytes())
                .map_err(|e| anyhow::anyhow!("writing {}: {e}", path.display()))
        };
        for (((tag, pred), m), conf) in models.iter().zip(&metrics).zip(&self.confidences) {
            let path = model_dir.join(format!("trajectory-{name}-{tag}.png"));
            let (t_err, r_err) = scan_errors(&pick(pred), &t);
            let title = format!(
                "{name}, {tag}: median {:.3} m / {:.2} deg",
                m.t_median_m, m.r_median_deg
            );
            let plot = crate::io::plot::TrajectoryPlot {
                title: &title,
                model: tag.name(),
                truth: &xy(truth),
                predicted: &xy(pred),
                t_err: &t_err,
                r_err: &r_err,
            };
            crate::io::plot::trajectory_png(&path, &plot, 800)
                .map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
            pngs.push(path.display().to_string());
            write_tum(tag.name(), pred)?;
            write_confidence(tag.name(), conf)?;
        }
        write_tum("truth", truth)?;
        Ok(metrics)
    }
}
