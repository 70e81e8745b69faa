//! The demo: the whole pipeline on the built-in world, simulated, split, built, trained,
//! exported and evaluated, with its report.

use crate::config::Config;
use crate::runs::evaluate::{Report, TrainInfo, evaluate_dir};
use crate::runs::split::{build_split, sim_split};
use crate::runs::train::train;
use crate::stages::backbone::Backbone;
use crate::stages::buffer::Buffer;
use anyhow::{Context, Result};
use indicatif::ProgressBar;
use std::path::Path;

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
    let train_buf = Buffer::open(&bufs.train)?;
    let model = cfg.model_for(&train_buf);
    let trained = train(
        &train_buf,
        model,
        &cfg.train,
        &out.join("model"),
        false,
        &cfg.refine,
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
