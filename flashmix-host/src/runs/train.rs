//! Training a regressor on a buffer and exporting it: the checkpointed run, the model
//! files beside it (f32, int8, calibrated int8) and the refine file. The maths is the
//! trainer's (`flashmix-train`); this module holds none of its own.

use crate::stages::buffer::Buffer;
use crate::stages::model::{
    CHECKPOINT, F32_BLOB, INT8_BLOB, INT8_CALIBRATED_BLOB, export_checkpoint, require_shape,
};
use crate::stages::refine::{MapSettings, REFINE_FILE};
use anyhow::{Context, Result, bail};
use flashmix_core::infer::MIN_INPUT_STD;
use flashmix_core::model::ModelConfig;
use flashmix_train::checkpoint::Checkpoint;
use flashmix_train::network::Network;
use flashmix_train::region::regions_for;
use flashmix_train::settings::TrainConfig;
use flashmix_train::trainer::train_resumable;
use indicatif::ProgressBar;
use std::path::{Path, PathBuf};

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

/// Trains `model` on the open buffer `buf`, writing a checkpoint to
/// `dir/checkpoint.fmc` (at most every `tc.checkpoint_secs`, and after the last epoch),
/// then [`export`](crate::stages::model::export)s the blobs and the refine file into `dir`. With
/// `resume` an existing checkpoint is continued (to the same result as an uninterrupted
/// run), otherwise training starts over.
pub fn train(
    buf: &Buffer,
    model: ModelConfig,
    tc: &TrainConfig,
    dir: &Path,
    resume: bool,
    refine: &MapSettings,
    progress: &ProgressBar,
) -> Result<Trained> {
    require_shape(buf, &model, &"the model")?;
    if buf.len() < 2 {
        bail!(
            "{}: {} scans is too few to train on",
            buf.path().display(),
            buf.len()
        );
    }
    let f = buf.footer();
    if f.std.iter().all(|&s| s < MIN_INPUT_STD) {
        bail!(
            "{}: every descriptor channel has zero spread (its std, below {MIN_INPUT_STD}, over all {} records): the scans' descriptors are all alike, nothing to train on",
            buf.path().display(),
            buf.len()
        );
    }
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let model = ModelConfig {
        regions: regions_for(model.regions, buf),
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
    let report = train_resumable(&mut net, buf, tc, Some(&ck), None, |e, loss| {
        progress.set_position(e as u64 + 1);
        progress.set_message(format!("loss {loss:.3}"));
    })?;
    let train_seconds = t0.elapsed().as_secs_f64();
    progress.finish_and_clear();
    export_checkpoint(dir, Checkpoint::load(&ck)?, buf, refine)?;
    Ok(Trained {
        train_seconds,
        epoch_loss: report.epoch_loss,
        scans: buf.len(),
        dir: dir.to_path_buf(),
    })
}
