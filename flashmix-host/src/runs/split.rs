//! The train / test split of scan sequences, simulated or read, and the two buffers
//! built from it, for the demo and the accuracy protocol.

use crate::config::Config;
use crate::io::checksum::hash64;
use crate::io::dataset::{self, Format, InputFiles};
use crate::io::sim;
use crate::stages::backbone::Backbone;
use crate::stages::buffer::{self};
use anyhow::{Context, Result, bail};
use indicatif::ProgressBar;
use std::path::{Path, PathBuf};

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
    /// The test buffer (a record per sampling start of each scan).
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::stages::backbone::Geometric;

    fn tiny(seed: u64) -> Config {
        let mut c = Config::preset("demo-quick").unwrap().unwrap();
        c.simulate.world = crate::io::sim::settings::World::Indoor;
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
