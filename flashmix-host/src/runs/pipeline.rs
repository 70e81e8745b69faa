//! The stages composed: train a regressor on a buffer and export it, and the demo that
//! runs everything on the built-in world. This module holds no maths of its own; the
//! CLI only parses arguments and calls it.

use crate::config::Config;
use crate::io::checksum::hash64;
use crate::io::dataset::{self, Format, InputFiles};
use crate::io::sim;
use crate::runs::evaluate::{Report, TrainInfo, evaluate_dir};
use crate::stages::backbone::Backbone;
use crate::stages::buffer::{self, Buffer};
use crate::stages::model::{CHECKPOINT, export_checkpoint, require_shape};
use crate::stages::refine::{MapSettings, REFINE_FILE};
use anyhow::{Context, Result, bail};
use flashmix_core::model::ModelConfig;
use flashmix_train::checkpoint::Checkpoint;
use flashmix_train::network::Network;
use flashmix_train::region::regions_for;
use flashmix_train::trainer::{TrainConfig, train_resumable};
use indicatif::ProgressBar;
use std::path::{Path, PathBuf};

pub use crate::runs::evaluate::int8_vs_f32;
pub use crate::runs::localize::{PoseFormat, localize};
pub use crate::stages::model::{F32_BLOB, INT8_BLOB, INT8_CALIBRATED_BLOB, ModelFile, export};

/// What `train` did.
#[derive(Debug, Clone)]
pub struct Trained {
    /// Wall-clock training time.
    pub train_seconds: f64,
    /// Mean loss per epoch.
    pub epoch_loss: Vec<f32>,
    /// Records of the training buffer.
    pub scans: usize,
    /// Model folder.
    pub dir: PathBuf,
}

/// Trains `model` on the buffer at `buffer_path`, writing a checkpoint to
/// `dir/checkpoint.fmc` (at most every `tc.checkpoint_every`, and after the last epoch),
/// then [`export`]s the blobs and the refine file into `dir`. With
/// `resume` an existing checkpoint is continued (to the same result as an uninterrupted
/// run), otherwise training starts over.
pub fn train(
    buffer_path: &Path,
    model: ModelConfig,
    tc: &TrainConfig,
    dir: &Path,
    resume: bool,
    refine: &MapSettings,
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
    let model = ModelConfig {
        regions: regions_for(model.regions, &buf),
        ..model
    };
    let mut net = Network::new(model, tc.seed);
    progress.set_length(tc.schedule(buf.len()).epochs as u64);
    let t0 = std::time::Instant::now();
    let ck = dir.join(CHECKPOINT);
    if !resume && crate::io::files::present(&ck) {
        std::fs::remove_file(&ck).with_context(|| format!("removing {}", ck.display()))?;
    }
    // A previous run's blobs go before this one trains, so that a run killed before its
    // export does not leave them to be evaluated as if they were its own.
    for blob in [F32_BLOB, INT8_BLOB, INT8_CALIBRATED_BLOB, REFINE_FILE] {
        let path = dir.join(blob);
        if crate::io::files::present(&path) {
            std::fs::remove_file(&path)
                .with_context(|| format!("removing the previous model {}", path.display()))?;
        }
    }
    let report = train_resumable(&mut net, &buf, tc, Some(&ck), None, |e, loss| {
        progress.set_position(e as u64 + 1);
        progress.set_message(format!("loss {loss:.3}"));
    })?;
    let train_seconds = t0.elapsed().as_secs_f64();
    progress.finish_and_clear();
    export_checkpoint(dir, Checkpoint::load(&ck)?, &buf, refine)?;
    Ok(Trained {
        train_seconds,
        epoch_loss: report.epoch_loss,
        scans: buf.len(),
        dir: dir.to_path_buf(),
    })
}

/// Named scan sequences to build a buffer from.
pub type Inputs = Vec<(String, crate::io::read::ScanIter)>;

/// A train / test split of scan sequences.
pub struct Split {
    /// The sequences to train on.
    pub train: Inputs,
    /// The sequences to test on.
    pub test: Inputs,
    /// What they were read from ([`dataset::fingerprint`]; a simulated world: its
    /// settings, [`simulated_files`]): a partial build resumes only on the same.
    pub files: InputFiles,
}

/// The identity of a world the simulator writes: its settings and this release (the
/// simulator is deterministic, but rewrites every file, new modification times
/// included, each time it runs).
pub fn simulated_files(cfg: &sim::SimConfig) -> InputFiles {
    let key = format!("{cfg:?} {}", env!("CARGO_PKG_VERSION"));
    InputFiles(vec![[hash64(b"simulated world"), hash64(key.as_bytes())]])
}

/// The configured world simulated into `dir/world`: all traversals but the last to train
/// on, the last to test on.
pub fn sim_split(cfg: &Config, dir: &Path, bar: &impl Fn(&str) -> ProgressBar) -> Result<Split> {
    let world = dir.join("world");
    let sim_cfg = cfg.sim_config();
    let sim = sim::simulate(&sim_cfg, &world, &bar("simulate"))?;
    let Some((test_seq, train_seqs)) = sim.sequences.split_last().filter(|(_, t)| !t.is_empty())
    else {
        bail!(
            "a train / test split needs at least two traversals (simulate.traversals = {})",
            cfg.simulate.traversals
        );
    };
    let mut train = Vec::new();
    for seq in train_seqs {
        train.extend(dataset::open(seq, &Format::Auto)?);
    }
    Ok(Split {
        train,
        test: dataset::open(test_seq, &Format::Auto)?,
        files: simulated_files(&sim_cfg),
    })
}

/// The two buffers of a train / test split.
#[derive(Clone, Debug, PartialEq)]
pub struct SplitBuffers {
    /// The training buffer (with the configured extra passes).
    pub train: PathBuf,
    /// The test buffer (one record per scan).
    pub test: PathBuf,
    /// d, the backbone's descriptor channels.
    pub channels: usize,
}

/// The build settings of one half of a split read from `files`.
fn split_build(cfg: &Config, training: bool, files: &InputFiles) -> buffer::BuildConfig {
    buffer::BuildConfig {
        inputs: files.clone(),
        ..cfg.build_config(training)
    }
}

/// Builds `dir/train.fmb` (with the configured extra passes) and `dir/test.fmb` with
/// `backbone`.
pub fn build_split(
    cfg: &Config,
    split: Split,
    dir: &Path,
    gb: &dyn Backbone,
    bar: &impl Fn(&str) -> ProgressBar,
) -> Result<SplitBuffers> {
    let (train_path, test_path) = (dir.join("train.fmb"), dir.join("test.fmb"));
    let halves = [
        (split.train, &train_path, true),
        (split.test, &test_path, false),
    ];
    for (inputs, path, training) in halves {
        let what = if training {
            "buffer (train)"
        } else {
            "buffer (test)"
        };
        let build = split_build(cfg, training, &split.files);
        buffer::build(inputs, gb, &build, path, &bar(what))
            .with_context(|| format!("building {}", path.display()))?;
    }
    Ok(SplitBuffers {
        train: train_path,
        test: test_path,
        channels: gb.channels(),
    })
}

/// Simulates the configured world (at least two traversals), builds the train (all
/// but the last) and test (the last) buffers, trains, exports, evaluates f32 and int8,
/// and writes `report.json` into `out`. `cfg` is the `demo` preset unless the user
/// gave another.
pub fn demo(
    out: &Path,
    cfg: &Config,
    backbone: &dyn Backbone,
    bar: impl Fn(&str) -> ProgressBar,
) -> Result<Report> {
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let split = sim_split(cfg, out, &bar)?;
    let bufs = build_split(cfg, split, out, backbone, &bar)?;
    let model = cfg.model_config(cfg.buffer.points as u16, bufs.channels as u16);
    let trained = train(
        &bufs.train,
        model,
        &cfg.train_config(),
        &out.join("model"),
        false,
        &cfg.map_settings(),
        &bar("train"),
    )?;
    let mut report = evaluate_dir(
        &trained.dir,
        &bufs.test,
        (cfg.eval.reloc_m, cfg.eval.reloc_deg),
        true,
    )?;
    report.train = Some(TrainInfo {
        train_seconds: trained.train_seconds,
        train_scans: trained.scans,
        final_loss: trained.epoch_loss.last().map(|&v| v as f64),
    });
    let path = out.join("report.json");
    crate::io::atomic::write(&path, report.to_json().as_bytes())
        .with_context(|| format!("writing {}", path.display()))?;
    Ok(report)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::stages::backbone::Geometric;

    fn tiny(seed: u64) -> Config {
        let mut c = Config::preset("demo-quick").unwrap().unwrap();
        c.simulate.world = crate::config::World::Indoor;
        c.simulate.seed = seed;
        c.simulate.traversals = 2;
        c.simulate.max_scans = Some(6);
        c.buffer.points = 32;
        c
    }

    #[test]
    fn a_partial_build_of_another_simulated_world_starts_over() {
        let hidden = |_: &str| ProgressBar::hidden();
        assert_eq!(
            simulated_files(&tiny(1).sim_config()),
            simulated_files(&tiny(1).sim_config())
        );
        // World 1 interrupted in `dir`, then world 2 simulated into the same folders:
        // its buffers are those of a clean build of world 2, not world 1's records with
        // world 2's after them.
        let d = tempfile::tempdir().unwrap();
        let split = sim_split(&tiny(1), d.path(), &hidden).unwrap();
        let stopped = buffer::BuildConfig {
            stop_after: Some(3),
            ..split_build(&tiny(1), true, &split.files)
        };
        let path = d.path().join("train.fmb");
        let e = buffer::build(
            split.train,
            &Geometric::default(),
            &stopped,
            &path,
            &hidden("b"),
        );
        assert!(matches!(e, Err(buffer::BufferError::Interrupted { .. })));
        let split = sim_split(&tiny(2), d.path(), &hidden).unwrap();
        assert_ne!(split.files, simulated_files(&tiny(1).sim_config()));
        build_split(&tiny(2), split, d.path(), &Geometric::default(), &hidden).unwrap();
        let clean = tempfile::tempdir().unwrap();
        let split = sim_split(&tiny(2), clean.path(), &hidden).unwrap();
        build_split(
            &tiny(2),
            split,
            clean.path(),
            &Geometric::default(),
            &hidden,
        )
        .unwrap();
        for f in ["train.fmb", "test.fmb"] {
            assert!(
                std::fs::read(d.path().join(f)).unwrap()
                    == std::fs::read(clean.path().join(f)).unwrap(),
                "{f} differs from a clean build"
            );
        }
    }
}
