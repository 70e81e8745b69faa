//! The stages composed: train a regressor on a buffer, export it as core blobs, evaluate
//! blobs on a buffer, and the demo that runs everything on the built-in world. This
//! module holds no maths of its own; the CLI only parses arguments and calls it.

use crate::backbone::Geometric;
use crate::buffer::{self, Buffer, BuildConfig};
use crate::config::Config;
use crate::dataset::{self, Format};
use crate::sim;
use anyhow::{Context, Result, bail};
use flashmix_core::infer::InputRanges;
use flashmix_core::model::{ModelConfig, Precision};
use flashmix_core::pose::Quat;
use flashmix_core::{Blob, Regressor, blob};
use flashmix_train::checkpoint::Checkpoint;
use flashmix_train::eval::{Metrics, evaluate};
use flashmix_train::network::Network;
use flashmix_train::trainer::{Samples, TrainConfig, train_resumable};
use indicatif::ProgressBar;
use serde_json::json;
use std::path::{Path, PathBuf};

/// Positions (f64, metres) and rotations of a set of scans.
pub type Poses = Vec<([f64; 3], Quat)>;

/// File names inside a model folder.
pub const F32_BLOB: &str = "model.f32.fmx";
/// The int8 blob (input scales per row, computed at run time).
pub const INT8_BLOB: &str = "model.int8.fmx";
/// The int8 blob with input scales calibrated on the training buffer (fully static
/// arithmetic, for targets that want no per-row maximum).
pub const INT8_CALIBRATED_BLOB: &str = "model.int8-calibrated.fmx";
/// Training scans used for calibration (evenly spaced through the buffer).
pub const CALIBRATION_SCANS: usize = 256;

/// Int8 input scales from the f32 model's activation ranges on up to
/// [`CALIBRATION_SCANS`] scans of `buf`.
fn calibrate(f32_blob: &[u8], buf: &Buffer) -> Result<Vec<f32>> {
    let b = Blob::new_checked(f32_blob).map_err(|e| anyhow::anyhow!("{e:?}"))?;
    let model = Regressor::new(&b).map_err(|e| anyhow::anyhow!("{e:?}"))?;
    let mut scratch = vec![0.0; b.config.forward_scratch_len()];
    let mut ranges = vec![0.0; b.config.linear_count()];
    let step = (buf.len() / CALIBRATION_SCANS).max(1);
    for i in (0..buf.len()).step_by(step) {
        let raw = buf.descriptors(i)?;
        model
            .forward(&raw, &mut scratch, &mut InputRanges(&mut ranges))
            .map_err(|e| anyhow::anyhow!("calibration scan {i}: {e:?}"))?;
    }
    Ok(ranges
        .iter()
        .map(|&m| flashmix_core::quant::scale_for(m))
        .collect())
}

/// Fails unless `buf` holds the `M x d` descriptors `model` reads; `who` names the
/// model in the message.
fn require_shape(buf: &Buffer, model: &ModelConfig, who: &dyn std::fmt::Display) -> Result<()> {
    let f = buf.footer();
    if f.points as usize != model.m() || f.channels as usize != model.d() {
        bail!(
            "{}: buffer has M={} d={}, {who} wants M={} d={}",
            buf.path().display(),
            f.points,
            f.channels,
            model.m(),
            model.d()
        );
    }
    Ok(())
}

/// What `train` did.
#[derive(Debug, Clone)]
pub struct Trained {
    /// Wall-clock training time.
    pub train_seconds: f64,
    /// Mean loss per epoch.
    pub epoch_loss: Vec<f32>,
    /// Model folder.
    pub dir: PathBuf,
}

/// Checkpoint file inside a model folder.
pub const CHECKPOINT: &str = "checkpoint.fmc";

/// Trains `model` on the buffer at `buffer_path`, writing a checkpoint to
/// `dir/checkpoint.fmc` after every epoch, then [`export`]s the blobs into `dir`. With
/// `resume` an existing checkpoint is continued (to the same result as an uninterrupted
/// run), otherwise training starts over.
pub fn train(
    buffer_path: &Path,
    model: ModelConfig,
    tc: &TrainConfig,
    dir: &Path,
    resume: bool,
    progress: &ProgressBar,
) -> Result<Trained> {
    let buf = Buffer::open(buffer_path)?;
    require_shape(&buf, &model, &"the model")?;
    if buf.len() < 2 {
        bail!(
            "{}: {} scans is too few to train on",
            buffer_path.display(),
            buf.len()
        );
    }
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let mut net = Network::new(model, tc.seed);
    progress.set_length(tc.epochs as u64);
    let t0 = std::time::Instant::now();
    let ck = dir.join(CHECKPOINT);
    if !resume && ck.exists() {
        std::fs::remove_file(&ck).with_context(|| format!("removing {}", ck.display()))?;
    }
    let report = train_resumable(&mut net, &buf, tc, Some(&ck), None, |e, loss| {
        progress.set_position(e as u64 + 1);
        progress.set_message(format!("loss {loss:.3}"));
    })?;
    let train_seconds = t0.elapsed().as_secs_f64();
    progress.finish_and_clear();
    export_checkpoint(dir, Checkpoint::load(&ck)?, &buf)?;
    Ok(Trained {
        train_seconds,
        epoch_loss: report.epoch_loss,
        dir: dir.to_path_buf(),
    })
}

/// What `export` wrote.
#[derive(Debug, Clone)]
pub struct Exported {
    /// Epochs the exported weights were trained for.
    pub epochs: u32,
    /// The blobs written, with their sizes in bytes.
    pub blobs: Vec<(PathBuf, usize)>,
}

/// Exports the checkpoint in `dir` as core blobs: BatchNorm folded into the predictor
/// linears, the buffer's standardisation and the training translation mean built in,
/// then `model.f32.fmx`, `model.int8.fmx` (input scales per row at run time) and
/// `model.int8-calibrated.fmx` (input scales from the f32 model's activation ranges on
/// [`CALIBRATION_SCANS`] scans of the training buffer at `calibration`). Each blob is
/// written atomically.
pub fn export(dir: &Path, calibration: &Path) -> Result<Exported> {
    let ck = Checkpoint::load(&dir.join(CHECKPOINT))?;
    export_checkpoint(dir, ck, &Buffer::open(calibration)?)
}

/// [`export`] of a loaded checkpoint with the training buffer already open.
fn export_checkpoint(dir: &Path, ck: Checkpoint, buf: &Buffer) -> Result<Exported> {
    let ck_path = dir.join(CHECKPOINT);
    let model = ck.config;
    let net = ck.network().with_context(|| {
        format!(
            "{}: parameter count does not match its model shape",
            ck_path.display()
        )
    })?;
    require_shape(
        buf,
        &model,
        &format_args!("the checkpoint {}", ck_path.display()),
    )?;
    let f = buf.footer();
    let m = ck.translation_mean;
    let params = net.export_params(
        &f.mean,
        &f.std,
        [m[0] as f32, m[1] as f32, m[2] as f32],
        1.0,
    );
    let encode = |p: Precision, scales: &[f32]| -> Result<Vec<u8>> {
        let mut bytes =
            vec![0u8; blob::encoded_len(&model, p).map_err(|e| anyhow::anyhow!("{e:?}"))?];
        blob::encode(&model, p, &params, scales, &mut bytes)
            .map_err(|e| anyhow::anyhow!("encoding the model: {e:?}"))?;
        Ok(bytes)
    };
    let dynamic = vec![0.0; model.linear_count()];
    let f32_bytes = encode(Precision::F32, &[])?;
    let calibrated = calibrate(&f32_bytes, buf)?;
    let mut blobs = Vec::new();
    for (name, bytes) in [
        (F32_BLOB, f32_bytes.clone()),
        (INT8_BLOB, encode(Precision::Int8, &dynamic)?),
        (INT8_CALIBRATED_BLOB, encode(Precision::Int8, &calibrated)?),
    ] {
        let path = dir.join(name);
        crate::atomic::write(&path, &bytes)
            .with_context(|| format!("writing {}", path.display()))?;
        blobs.push((path, bytes.len()));
    }
    Ok(Exported {
        epochs: ck.epochs_done,
        blobs,
    })
}

/// A model blob read from its file and checked once.
pub struct ModelFile {
    path: PathBuf,
    bytes: Vec<u8>,
    config: ModelConfig,
}

impl ModelFile {
    /// Reads and checks the blob at `path` (magic, version, checksum, dimensions).
    pub fn open(path: &Path) -> Result<ModelFile> {
        let bytes = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
        let b = Blob::new_checked(&bytes)
            .map_err(|e| anyhow::anyhow!("{}: not a valid model blob: {e:?}", path.display()))?;
        Regressor::new(&b).map_err(|e| anyhow::anyhow!("{}: {e:?}", path.display()))?;
        let config = b.config;
        Ok(ModelFile {
            path: path.to_path_buf(),
            bytes,
            config,
        })
    }

    /// The blob's bytes, as read and checked.
    pub fn bytes(&self) -> &[u8] {
        &self.bytes
    }

    /// The model's shape.
    pub fn config(&self) -> &ModelConfig {
        &self.config
    }

    /// The regressor, borrowing the blob's bytes.
    pub fn regressor(&self) -> Result<Regressor<'_>> {
        let b = Blob::new_checked(&self.bytes)
            .map_err(|e| anyhow::anyhow!("{}: {e:?}", self.path.display()))?;
        Regressor::new(&b).map_err(|e| anyhow::anyhow!("{}: {e:?}", self.path.display()))
    }
}

/// Predicted and true poses of every scan of `buf` by the blob at `model_path`.
pub fn predict(model_path: &Path, buf: &Buffer) -> Result<(Poses, Poses)> {
    let file = ModelFile::open(model_path)?;
    let model = file.regressor()?;
    require_shape(
        buf,
        file.config(),
        &format_args!("the model {}", model_path.display()),
    )?;
    let mut scratch = vec![0.0; file.config().forward_scratch_len()];
    let (mut pred, mut truth) = (Vec::new(), Vec::new());
    for i in 0..buf.len() {
        let raw = buf.descriptors(i)?;
        let e = model
            .forward(&raw, &mut scratch, &mut ())
            .map_err(|e| anyhow::anyhow!("scan {i}: {e:?}"))?;
        pred.push((e.pose.translation.map(|v| v as f64), e.pose.rotation));
        let (t, q) = buf.pose(i);
        truth.push((
            t,
            Quat::new(q[0] as f32, q[1] as f32, q[2] as f32, q[3] as f32),
        ));
    }
    Ok((pred, truth))
}

/// How far one model's poses are from another's on the same scans.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PoseDiff {
    /// Scans compared.
    pub scans: usize,
    /// Mean translation difference (m).
    pub t_mean_m: f64,
    /// Largest translation difference (m).
    pub t_max_m: f64,
    /// Mean rotation difference (deg).
    pub r_mean_deg: f64,
    /// Largest rotation difference (deg).
    pub r_max_deg: f64,
}

impl PoseDiff {
    /// Compares `a` and `b` scan by scan.
    pub fn between(a: &Poses, b: &Poses) -> PoseDiff {
        let n = a.len().min(b.len());
        let mut d = PoseDiff {
            scans: n,
            t_mean_m: 0.0,
            t_max_m: 0.0,
            r_mean_deg: 0.0,
            r_max_deg: 0.0,
        };
        for (x, y) in a.iter().zip(b) {
            let t = (0..3)
                .map(|k| (x.0[k] - y.0[k]).powi(2))
                .sum::<f64>()
                .sqrt();
            let r = x.1.angle_deg(&y.1) as f64;
            d.t_mean_m += t / n as f64;
            d.r_mean_deg += r / n as f64;
            d.t_max_m = d.t_max_m.max(t);
            d.r_max_deg = d.r_max_deg.max(r);
        }
        d
    }
}

/// The poses of the dynamic int8 blob in `model_dir` against its f32 blob's, on every
/// scan of the buffer at `test`.
pub fn int8_vs_f32(model_dir: &Path, test: &Path) -> Result<PoseDiff> {
    let buf = Buffer::open(test)?;
    let (pf, _) = predict(&model_dir.join(F32_BLOB), &buf)?;
    let (pq, _) = predict(&model_dir.join(INT8_BLOB), &buf)?;
    Ok(PoseDiff::between(&pf, &pq))
}

/// Metrics as JSON, with the relocalisation rate at the reference's two thresholds
/// besides the configured one.
fn metrics_json(m: &Metrics, pred: &Poses, truth: &Poses) -> serde_json::Value {
    let at = |t, r| evaluate(pred, truth, t, r).reloc_rate;
    json!({
        "t_mean_m": m.t_mean_m, "t_median_m": m.t_median_m, "r_mean_deg": m.r_mean_deg,
        "r_median_deg": m.r_median_deg, "reloc_rate": m.reloc_rate, "scans": m.count,
        "reloc_rate_5m_5deg": at(5.0, 5.0), "reloc_rate_0.25m_5deg": at(0.25, 5.0),
    })
}

/// Evaluates the f32 and int8 blobs in `model_dir` on the buffer at `test`; returns the
/// JSON report (`{"float": {...}, "int8": {...}, ...}`) and both metrics.
pub fn evaluate_dir(
    model_dir: &Path,
    test: &Path,
    thresholds: (f64, f64),
) -> Result<(serde_json::Value, Metrics, Metrics)> {
    let buf = Buffer::open(test)?;
    let (pf, truth) = predict(&model_dir.join(F32_BLOB), &buf)?;
    let (pq, _) = predict(&model_dir.join(INT8_BLOB), &buf)?;
    let (mf, mq) = (
        evaluate(&pf, &truth, thresholds.0, thresholds.1),
        evaluate(&pq, &truth, thresholds.0, thresholds.1),
    );
    // One trajectory picture per test sequence and precision, beside the model.
    let f = buf.footer();
    let mut pngs = Vec::new();
    let mut per_sequence = serde_json::Map::new();
    for (s, name) in f.sequences.iter().enumerate() {
        let rows: Vec<usize> = (0..buf.len())
            .filter(|&i| {
                buf.record(i)
                    .map(|r| r.sequence as usize == s)
                    .unwrap_or(false)
            })
            .collect();
        let xy = |v: &Poses| {
            rows.iter()
                .map(|&i| [v[i].0[0], v[i].0[1]])
                .collect::<Vec<_>>()
        };
        let pick = |v: &Poses| rows.iter().map(|&i| v[i]).collect::<Poses>();
        let t = pick(&truth);
        let m = |pred: &Poses| {
            let p = pick(pred);
            metrics_json(&evaluate(&p, &t, thresholds.0, thresholds.1), &p, &t)
        };
        per_sequence.insert(name.clone(), json!({ "float": m(&pf), "int8": m(&pq) }));
        for (tag, pred) in [("f32", &pf), ("int8", &pq)] {
            let path = model_dir.join(format!("trajectory-{name}-{tag}.png"));
            crate::plot::trajectory_png(&path, &xy(&truth), &xy(pred), 800)
                .map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
            pngs.push(path.display().to_string());
        }
    }
    let diff = PoseDiff::between(&pf, &pq);
    let blob_len = |n: &str| {
        std::fs::metadata(model_dir.join(n))
            .map(|m| m.len())
            .unwrap_or(0)
    };
    let cfg = *ModelFile::open(&model_dir.join(F32_BLOB))?.config();
    let calibrated = match predict(&model_dir.join(INT8_CALIBRATED_BLOB), &buf) {
        Ok((pc, _)) => metrics_json(
            &evaluate(&pc, &truth, thresholds.0, thresholds.1),
            &pc,
            &truth,
        ),
        Err(_) => serde_json::Value::Null,
    };
    let report = json!({
        "float": metrics_json(&mf, &pf, &truth),
        "int8": metrics_json(&mq, &pq, &truth),
        "per_sequence": per_sequence,
        "int8_calibrated": calibrated,
        "int8_vs_float": { "t_mean_m": diff.t_mean_m, "t_max_m": diff.t_max_m, "r_mean_deg": diff.r_mean_deg, "r_max_deg": diff.r_max_deg },
        "reloc_thresholds": { "t_m": thresholds.0, "r_deg": thresholds.1 },
        "parameters": cfg.param_count(),
        "blob_bytes": { "f32": blob_len(F32_BLOB), "int8": blob_len(INT8_BLOB) },
        "test_buffer": test.display().to_string(),
        "trajectory_png": pngs,
    });
    Ok((report, mf, mq))
}

/// Simulates the configured world (at least three traversals), builds the train (all
/// but the last) and test (the last) buffers, trains, exports, evaluates f32 and int8,
/// and writes `report.json` into `out`. `cfg` is the `demo` preset unless the user
/// gave another.
pub fn demo(
    out: &Path,
    cfg: &Config,
    bar: impl Fn(&str) -> ProgressBar,
) -> Result<(serde_json::Value, Metrics, Metrics)> {
    use crate::backbone::Backbone;
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let world = out.join("world");
    let sim = sim::simulate(&cfg.sim_config(), &world, &bar("simulate"))?;
    let Some((test_seq, train_seqs)) = sim.sequences.split_last().filter(|(_, t)| !t.is_empty())
    else {
        bail!(
            "the demo needs at least two traversals (simulate.traversals = {})",
            cfg.simulate.traversals
        );
    };
    let bcfg = BuildConfig {
        preprocess: cfg.preprocess,
        points: cfg.buffer.points,
        seed: cfg.buffer.seed,
        ..BuildConfig::default()
    };
    let mut train_in = Vec::new();
    for seq in train_seqs {
        train_in.extend(dataset::open(seq, &Format::Auto)?);
    }
    let (train_path, test_path) = (out.join("train.fmb"), out.join("test.fmb"));
    let gb = Geometric::default();
    buffer::build(train_in, &gb, &bcfg, &train_path, &bar("buffer (train)"))?;
    buffer::build(
        dataset::open(test_seq, &Format::Auto)?,
        &gb,
        &bcfg,
        &test_path,
        &bar("buffer (test)"),
    )?;
    let model = cfg.model_config(cfg.buffer.points as u16, gb.channels() as u16);
    let trained = train(
        &train_path,
        model,
        &cfg.train_config(),
        &out.join("model"),
        false,
        &bar("train"),
    )?;
    let (mut report, mf, mq) = evaluate_dir(
        &trained.dir,
        &test_path,
        (cfg.eval.reloc_m, cfg.eval.reloc_deg),
    )?;
    report["train_seconds"] = json!(trained.train_seconds);
    report["train_scans"] = json!(Buffer::open(&train_path)?.len());
    report["final_loss"] = json!(trained.epoch_loss.last());
    let path = out.join("report.json");
    crate::atomic::write(&path, serde_json::to_string_pretty(&report)?.as_bytes())
        .with_context(|| format!("writing {}", path.display()))?;
    Ok((report, mf, mq))
}

/// How `localize` writes poses.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PoseFormat {
    /// `t x y z qx qy qz qw` (TUM; evo and Foxglove read it).
    Tum,
    /// The top 3x4 of each pose matrix, row-major (KITTI).
    Kitti,
}

/// Localises every scan of `inputs` with the blob at `model_path`: preprocess, FPS to M
/// (from the first point, as `Regressor::localize` does on a board), the geometric
/// backbone on the sampled points, the regressor. Writes one pose line per scan to
/// `out` (atomically) and returns the number of scans.
pub fn localize(
    model_path: &Path,
    inputs: Vec<(String, crate::read::ScanIter)>,
    preprocess: &crate::preprocess::PreprocessConfig,
    out: &Path,
    format: PoseFormat,
    progress: &ProgressBar,
) -> Result<usize> {
    use crate::backbone::Backbone;
    let file = ModelFile::open(model_path)?;
    let model = file.regressor()?;
    let bb = Geometric::default();
    if bb.channels() != file.config().d() {
        bail!(
            "{}: model wants d={} descriptors, the geometric backbone gives {}",
            model_path.display(),
            file.config().d(),
            bb.channels()
        );
    }
    let (m, d) = (file.config().m(), file.config().d());
    let mut scratch = vec![0.0; file.config().forward_scratch_len()];
    let mut text = String::new();
    let mut n = 0;
    for (_, scans) in inputs {
        for scan in scans {
            let scan = scan?;
            let (pts, _) = crate::preprocess::preprocess(&scan.scan.points, preprocess);
            if pts.is_empty() {
                bail!("{}: no points left after preprocessing", scan.source);
            }
            let mut idx = vec![0u32; m];
            let mut md = vec![0f32; pts.len()];
            flashmix_core::fps::farthest_point_sample(&pts, 0, &mut idx, &mut md)
                .map_err(|e| anyhow::anyhow!("{}: {e:?}", scan.source))?;
            let mut desc = vec![0f32; m * d];
            bb.describe(&pts, &idx, &mut desc);
            let e = model
                .forward(&desc, &mut scratch, &mut ())
                .map_err(|e| anyhow::anyhow!("{}: {e:?}", scan.source))?;
            let t = e.pose.translation;
            let q = e.pose.rotation;
            let iso = nalgebra::Isometry3::from_parts(
                nalgebra::Translation3::new(t[0] as f64, t[1] as f64, t[2] as f64),
                nalgebra::UnitQuaternion::new_normalize(nalgebra::Quaternion::new(
                    q.w as f64, q.x as f64, q.y as f64, q.z as f64,
                )),
            );
            text.push_str(&match format {
                PoseFormat::Tum => crate::poses::write_tum_line(scan.scan.timestamp, &iso),
                PoseFormat::Kitti => crate::poses::write_kitti_line(&iso),
            });
            text.push('\n');
            n += 1;
            progress.inc(1);
        }
    }
    progress.finish_and_clear();
    crate::atomic::write(out, text.as_bytes())
        .with_context(|| format!("writing {}", out.display()))?;
    Ok(n)
}
