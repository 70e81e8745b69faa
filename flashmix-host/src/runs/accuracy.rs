//! The accuracy protocol (`flashmix bench accuracy`): fixed, seeded train / test splits
//! of simulated and real places, the regressor trained with the given settings and
//! evaluated in f32, int8, and int8 refined against the training scans' stored points
//! ([`crate::stages::refine`]), beside three baselines on the same split:
//!
//! - **mean pose**: every test scan placed at the mean training position;
//! - **oracle**: the training pose nearest the true pose (what a perfect lookup of the
//!   training set could do);
//! - **retrieval**: the training pose of the scan whose global descriptor (per-channel
//!   mean and standard deviation of the buffer's descriptors, standardised over the
//!   training set) is nearest the query's: the place-recognition baseline a regressor
//!   must beat.
//!
//! Sets: `town` (the demo's world: train on all traversals but the last, test on the
//! last), `town-b` (another seed and sensor), `room` (the indoor world), and the two real
//! samples `nuscenes-39` and `hilti-30` (train on even scans, test on odd ones). A real
//! set's 15-19 test scans are too few for one model's median to tell a change from luck,
//! so its lines pool several draws ([`Protocol::draws`], 5 on the command line): each
//! builds both buffers and trains with seeds of its own, and every figure is over all
//! the draws' estimates.

use crate::config::Config;
use crate::io::dataset::{self, Format};
use crate::io::read::ScanIter;
use crate::io::sim::settings::{Lidar, World};
use crate::runs::evaluate::{
    poses_of, predict_estimates, rank_confidences, refine_poses, scan_errors,
};
use crate::runs::localize::Confidence;
use crate::runs::split::{self, Inputs};
use crate::runs::train;
use crate::stages::backbone::Choice;
use crate::stages::buffer::Buffer;
use crate::stages::model::Variant;
use anyhow::{Context, Result, bail};
use flashmix_train::eval::{Poses, Sparsification, evaluate, translation_error};
use indicatif::ProgressBar;
use std::path::{Path, PathBuf};

/// The sets, in the order they run.
pub const SETS: [&str; 5] = ["town", "town-b", "room", "nuscenes-39", "hilti-30"];

/// One line of the protocol: a set and a model, with the baselines of its split.
#[derive(Clone, Debug, PartialEq)]
pub struct AccuracyLine {
    /// The set.
    pub set: String,
    /// The variant measured.
    pub model: Variant,
    /// Test scans of the set (the real sets are small: a median of 19 scans moves with
    /// one).
    pub scans: usize,
    /// Draws pooled in the line's figures: each draw builds the buffers and trains with
    /// its own seeds (draw j adds j to `[buffer] seed` and `[train] seed`), so a real
    /// set's figures are over `scans x draws` estimates ([`Protocol::draws`]).
    pub draws: usize,
    /// Median translation error (m).
    pub t_median_m: f64,
    /// Median rotation error (deg).
    pub r_median_deg: f64,
    /// Mean translation error (m).
    pub t_mean_m: f64,
    /// Share within 5 m and 5 degrees.
    pub reloc_5m5deg: f64,
    /// Share within 0.25 m and 5 degrees.
    pub reloc_025m5deg: f64,
    /// Median distance to the nearest training pose.
    pub oracle_t_median_m: f64,
    /// Median error of descriptor retrieval.
    pub retrieval_t_median_m: f64,
    /// Median error of the mean training position.
    pub mean_pose_t_median_m: f64,
    /// Training time (s).
    pub train_seconds: f64,
    /// The AUROC of the confidence ([`Confidence`]) as a detector of failure (more than
    /// [`FAILURE_M`] or [`FAILURE_DEG`]; indoors [`FAILURE_INDOOR_M`]): the chance that
    /// a failed estimate is less confident than a good one. NaN where the set has fewer
    /// than [`MIN_FAILURES`] failures, or the model no confidence.
    pub confidence_auroc: f64,
    /// Failures by that definition.
    pub failures: usize,
    /// Median translation error (m) of the 90 % most confident scans.
    pub t_median_top90_m: f64,
    /// Scans more than 5 m off, and how many of them are among the 10 % least
    /// confident (the ones a robot would be told to distrust).
    pub misses_5m: (usize, usize),
    /// The AUROC of the position uncertainty (`Confidence::sigma_m`, the covariance's
    /// size; an unknown one counts as the largest) for the same failures; NaN where
    /// [`AccuracyLine::confidence_auroc`] is, or no scan has one.
    pub sigma_auroc: f64,
    /// The median of each scan's position error over its `sigma_m`, over the scans with
    /// one: 1.54 for a calibrated isotropic Gaussian (the median of a chi with three
    /// degrees of freedom), more where the covariance is too small.
    pub error_over_sigma_median: f64,
    /// How well `sigma_m` orders the position errors of every scan (its AUSE, and a
    /// random order's beside it; [`Sparsification`]); NaN where no scan has a
    /// `sigma_m` or every error is 0.
    pub sigma_ause: Sparsification,
    /// How well the rotation uncertainty (`Confidence::sigma_rad`) orders the rotation
    /// errors, in the same way.
    pub sigma_rot_ause: Sparsification,
}

/// `v` to three decimals, `nan` where it is not a number.
fn fixed(v: f64) -> String {
    if v.is_nan() {
        "nan".into()
    } else {
        format!("{v:.3}")
    }
}

/// The scans more than 5 m off, and those of them among the 10 % least confident.
fn misses_flagged(errors: &[f64], confidence: &[f64]) -> (usize, usize) {
    let mut order: Vec<usize> = (0..errors.len()).collect();
    order.sort_by(|&a, &b| confidence[a].total_cmp(&confidence[b]));
    let doubted = &order[..errors.len() / 10];
    let misses = errors.iter().filter(|e| **e > 5.0).count();
    let flagged = doubted.iter().filter(|&&i| errors[i] > 5.0).count();
    if confidence.iter().any(|c| c.is_nan()) {
        return (misses, 0);
    }
    (misses, flagged)
}

/// An estimate fails outdoors beyond this translation error (m)...
pub const FAILURE_M: f64 = 2.0;
/// ... indoors beyond this one (m) ...
pub const FAILURE_INDOOR_M: f64 = 0.25;
/// ... or beyond this rotation error (degrees).
pub const FAILURE_DEG: f64 = 5.0;
/// Failures a set needs for its confidence AUROC to be reported.
pub const MIN_FAILURES: usize = 5;

impl std::fmt::Display for AccuracyLine {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "accuracy set={} model={} scans={} draws={} t_median_m={:.3} r_median_deg={:.2} t_mean_m={:.3} reloc_5m5deg={:.3} reloc_025m5deg={:.3} oracle_t_median_m={:.3} retrieval_t_median_m={:.3} mean_pose_t_median_m={:.3} train_seconds={:.1} failures={} confidence_auroc={} t_median_top90_m={} misses_5m_flagged={}/{} sigma_auroc={} error_over_sigma_median={} sigma_ause={}/{} sigma_rot_ause={}/{}",
            self.set,
            self.model,
            self.scans,
            self.draws,
            self.t_median_m,
            self.r_median_deg,
            self.t_mean_m,
            self.reloc_5m5deg,
            self.reloc_025m5deg,
            self.oracle_t_median_m,
            self.retrieval_t_median_m,
            self.mean_pose_t_median_m,
            self.train_seconds,
            self.failures,
            fixed(self.confidence_auroc),
            fixed(self.t_median_top90_m),
            self.misses_5m.1,
            self.misses_5m.0,
            fixed(self.sigma_auroc),
            fixed(self.error_over_sigma_median),
            fixed(self.sigma_ause.ause),
            fixed(self.sigma_ause.random),
            fixed(self.sigma_rot_ause.ause),
            fixed(self.sigma_rot_ause.random)
        )
    }
}

/// Where the protocol reads and writes.
#[derive(Clone, Debug)]
pub struct Protocol {
    /// The settings every set starts from (the built-in default unless given).
    pub base: Config,
    /// The smaller version, for tests: sparser worlds, fewer epochs.
    pub quick: bool,
    /// The folder holding `nuscenes-39/` and `hilti-30/`.
    pub data: PathBuf,
    /// Work folder: worlds, buffers and models, one sub-folder per set (rebuilt on every
    /// run).
    pub work: PathBuf,
    /// The backbone every set's buffers are built with.
    pub backbone: Choice,
    /// Draws of each real set, pooled: each with its own sampling and training seeds
    /// ([`AccuracyLine::draws`]). The simulated sets test on hundreds of scans and run
    /// one.
    pub draws: usize,
}

/// A set's settings and where its scans come from.
struct SetPlan {
    cfg: Config,
    source: Source,
}

enum Source {
    /// Simulate the configured world: train on all traversals but the last.
    Sim,
    /// A real sequence folder: train on even scans, test on odd ones.
    Real(PathBuf),
}

impl Protocol {
    fn plan(&self, set: &str) -> Result<SetPlan> {
        let mut cfg = self.base.clone();
        let quick = self.quick;
        let source = match set {
            "town" => Source::Sim,
            "town-b" => {
                cfg.simulate.seed = 7;
                cfg.simulate.lidar = Some(Lidar::Vlp16);
                Source::Sim
            }
            "room" => {
                cfg.simulate.world = World::Indoor;
                cfg.simulate.spacing = None;
                cfg.simulate.lidar = None;
                Source::Sim
            }
            "nuscenes-39" | "hilti-30" => Source::Real(self.data.join(set)),
            _ => bail!("unknown accuracy set '{set}' ({})", SETS.join(", ")),
        };
        if quick {
            // Sparser scans of whole laps. Not the first scans of each traversal: the
            // traversals start at random points of the route, so a cap on their scans
            // would test on a stretch no training scan saw.
            let s = &mut cfg.simulate;
            match s.world {
                World::Outdoor => s.spacing = Some(s.spacing.unwrap_or(0.9).max(1.5)),
                World::Indoor => s.spacing = Some(s.spacing.unwrap_or(0.02).max(0.07)),
            }
            cfg.train.epochs = (cfg.train.epochs * 2 / 3).max(1);
        }
        Ok(SetPlan { cfg, source })
    }

    /// Runs the protocol on `sets`, printing each line as it is measured.
    pub fn run(
        &self,
        sets: &[String],
        bar: impl Fn(&str) -> ProgressBar,
        mut on_line: impl FnMut(&AccuracyLine),
    ) -> Result<Vec<AccuracyLine>> {
        let mut lines = Vec::new();
        for set in sets {
            for line in self.run_set(set, &bar)? {
                on_line(&line);
                lines.push(line);
            }
        }
        Ok(lines)
    }

    fn run_set(&self, set: &str, bar: &impl Fn(&str) -> ProgressBar) -> Result<Vec<AccuracyLine>> {
        let plan = self.plan(set)?;
        plan.cfg.validate(&format!("accuracy set {set}"))?;
        let dir = self.work.join(if self.quick {
            format!("{set}-quick")
        } else {
            set.to_string()
        });
        let draws = match plan.source {
            Source::Sim => 1,
            Source::Real(_) => self.draws.max(1),
        };
        let mut pooled: Option<Draw> = None;
        for j in 0..draws {
            // Draw 0 is the configured seeds in the set's folder; draw j adds j to both.
            let mut cfg = plan.cfg.clone();
            cfg.buffer.seed = cfg.buffer.seed.wrapping_add(j as u64);
            cfg.train.seed = cfg.train.seed.wrapping_add(j as u64);
            let at = if j == 0 {
                dir.clone()
            } else {
                dir.join(format!("draw-{j}"))
            };
            let draw = self.draw(&cfg, &plan.source, &at, bar)?;
            match &mut pooled {
                None => pooled = Some(draw),
                Some(p) => p.append(draw),
            }
        }
        let Some(pooled) = pooled else {
            bail!("accuracy set {set}: no draw ran");
        };
        let failure_m = match plan.cfg.simulate.world {
            World::Indoor if matches!(plan.source, Source::Sim) => FAILURE_INDOOR_M,
            _ => FAILURE_M,
        };
        Ok(pooled.lines(set, draws, failure_m))
    }

    /// One draw of a set: its split built in `dir` with `cfg`, the regressor trained,
    /// and the test scans localised by each variant.
    fn draw(
        &self,
        cfg: &Config,
        source: &Source,
        dir: &Path,
        bar: &impl Fn(&str) -> ProgressBar,
    ) -> Result<Draw> {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        let split = match source {
            Source::Sim => split::sim_split(cfg, dir, bar)?,
            Source::Real(folder) => real_split(folder)?,
        };
        let backbone = self.backbone.load()?;
        let bufs = split::build_split(cfg, split, dir, backbone.as_ref(), bar)?;
        let train_buf = Buffer::open(&bufs.train)?;
        let model_cfg = cfg.model_for(&train_buf);
        let model_dir = dir.join("model");
        let trained = train::train(
            &train_buf,
            model_cfg,
            &cfg.train,
            &model_dir,
            false,
            &cfg.refine,
            &bar("train"),
        )?;
        let (train, test) = (train_buf, Buffer::open(&bufs.test)?);
        let baselines = BaselineErrors::of(&train, &test, cfg.buffer.passes)?;
        let (ef, truth) = predict_estimates(&model_dir.join(Variant::F32.blob()), &test)?;
        let (eq, _) = predict_estimates(&model_dir.join(Variant::Int8.blob()), &test)?;
        let (pf, pq) = (poses_of(&ef), poses_of(&eq));
        let refined = refine_poses(&model_dir.join(Variant::Int8Refine.blob()), &test, &pq)?;
        let confidences = [
            Confidence::all(&ef, None),
            Confidence::all(&eq, None),
            Confidence::all(&eq, Some(&refined.done)),
        ];
        Ok(Draw {
            scans: truth.len(),
            truth,
            poses: [pf, pq, refined.poses],
            confidences,
            baselines,
            train_seconds: trained.train_seconds,
        })
    }
}

/// What one draw of a set measured, or several draws' pooled ([`Draw::append`]).
struct Draw {
    /// Test scans of one draw.
    scans: usize,
    /// The true poses of every estimate.
    truth: Poses,
    /// Each variant's poses ([`Variant::ALL`]'s order).
    poses: [Poses; 3],
    /// Each variant's confidences.
    confidences: [Vec<Confidence>; 3],
    /// The baselines' errors.
    baselines: BaselineErrors,
    /// Training seconds, summed over the draws.
    train_seconds: f64,
}

impl Draw {
    /// Adds `other`'s estimates to this one's.
    fn append(&mut self, other: Draw) {
        self.truth.extend(other.truth);
        for (mine, theirs) in self.poses.iter_mut().zip(other.poses) {
            mine.extend(theirs);
        }
        for (mine, theirs) in self.confidences.iter_mut().zip(other.confidences) {
            mine.extend(theirs);
        }
        self.baselines.append(other.baselines);
        self.train_seconds += other.train_seconds;
    }

    /// The protocol's line of each variant over every estimate of `draws` draws, a
    /// failure beyond `failure_m` or [`FAILURE_DEG`].
    fn lines(&self, set: &str, draws: usize, failure_m: f64) -> Vec<AccuracyLine> {
        let truth = &self.truth;
        let base = self.baselines.medians();
        let mut out = Vec::new();
        for ((variant, pred), conf) in Variant::ALL
            .into_iter()
            .zip(&self.poses)
            .zip(&self.confidences)
        {
            let m = evaluate(pred, truth, 5.0, 5.0);
            let (te, re) = scan_errors(pred, truth);
            let failed: Vec<bool> = te
                .iter()
                .zip(&re)
                .map(|(t, r)| *t > failure_m || *r > FAILURE_DEG)
                .collect();
            let (rank, rot) = rank_confidences(&te, &re, &failed, conf);
            let value: Vec<f64> = conf.iter().map(|c| c.value).collect();
            // The AUROCs only where there are failures enough to rank.
            let counted = |v: f64| {
                if rank.failures >= MIN_FAILURES {
                    v
                } else {
                    f64::NAN
                }
            };
            out.push(AccuracyLine {
                set: set.to_string(),
                model: variant,
                scans: self.scans,
                draws,
                t_median_m: m.t_median_m,
                r_median_deg: m.r_median_deg,
                t_mean_m: m.t_mean_m,
                reloc_5m5deg: m.reloc_rate,
                reloc_025m5deg: evaluate(pred, truth, 0.25, 5.0).reloc_rate,
                oracle_t_median_m: base.oracle,
                retrieval_t_median_m: base.retrieval,
                mean_pose_t_median_m: base.mean_pose,
                train_seconds: self.train_seconds / draws.max(1) as f64,
                failures: rank.failures,
                confidence_auroc: counted(rank.auroc),
                t_median_top90_m: rank.t_median_top90_m,
                misses_5m: misses_flagged(&te, &value),
                sigma_auroc: counted(rank.sigma_auroc),
                error_over_sigma_median: rank.error_over_sigma_median,
                sigma_ause: rank.sparsification,
                sigma_rot_ause: rot,
            });
        }
        out
    }
}

/// A real sequence folder split into even scans (train) and odd scans (test).
fn real_split(folder: &Path) -> Result<split::Split> {
    let half = |parity: usize| -> Result<Inputs> {
        let seqs = dataset::open(folder, &Format::Auto)
            .with_context(|| format!("opening {}", folder.display()))?;
        Ok(seqs
            .into_iter()
            .map(|(name, it)| {
                let kept: ScanIter = Box::new(
                    it.enumerate()
                        .filter(move |(i, _)| i % 2 == parity)
                        .map(|(_, s)| s),
                );
                (name, kept)
            })
            .collect())
    };
    Ok(split::Split {
        train: half(0)?,
        test: half(1)?,
        files: dataset::fingerprint(&[folder.to_path_buf()])?,
    })
}

/// The baselines' median translation errors.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Baselines {
    /// Nearest training pose to the true pose.
    pub oracle: f64,
    /// Nearest training scan by global descriptor.
    pub retrieval: f64,
    /// The mean training position.
    pub mean_pose: f64,
}

/// The baselines' translation error of every test scan of one split, or of several
/// draws' ([`BaselineErrors::append`]).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct BaselineErrors {
    /// Nearest training pose to the true pose.
    pub oracle: Vec<f64>,
    /// Nearest training scan by global descriptor.
    pub retrieval: Vec<f64>,
    /// The mean training position.
    pub mean_pose: Vec<f64>,
}

impl BaselineErrors {
    /// The baselines of `test` (each scan's first record: [`Buffer::scans`]) against the
    /// recorded scans of `train`, whose scans each have `passes` records (the first as
    /// recorded).
    pub fn of(train: &Buffer, test: &Buffer, passes: usize) -> Result<BaselineErrors> {
        let rtr: Vec<usize> = (0..train.len()).step_by(passes.max(1)).collect();
        let rte: Vec<usize> = test.scans().into_iter().map(|r| r.start).collect();
        let poses =
            |b: &Buffer, rows: &[usize]| -> Poses { rows.iter().map(|&i| b.pose_of(i)).collect() };
        let (tr, te) = (poses(train, &rtr), poses(test, &rte));
        if tr.is_empty() || te.is_empty() {
            bail!("{}: an empty split", train.path().display());
        }
        let mut mean = nalgebra::Vector3::zeros();
        for p in &tr {
            mean += p.translation.vector / tr.len() as f64;
        }
        let centre =
            nalgebra::Isometry3::from_parts(mean.into(), nalgebra::UnitQuaternion::identity());
        let mean_pose = te.iter().map(|p| translation_error(&centre, p)).collect();
        let oracle = te
            .iter()
            .map(|p| {
                tr.iter()
                    .map(|q| translation_error(q, p))
                    .fold(f64::INFINITY, f64::min)
            })
            .collect();
        let (gtr, gte) = (
            global_descriptors(train, &rtr)?,
            global_descriptors(test, &rte)?,
        );
        let (mu, sd) = column_stats(&gtr);
        let z = |g: &[f64]| -> Vec<f64> {
            g.iter()
                .zip(&mu)
                .zip(&sd)
                .map(|((v, m), s)| (v - m) / s)
                .collect()
        };
        let ztr: Vec<Vec<f64>> = gtr.iter().map(|g| z(g)).collect();
        let retrieval = gte
            .iter()
            .zip(&te)
            .map(|(g, p)| {
                let q = z(g);
                let best = ztr
                    .iter()
                    .enumerate()
                    .map(|(i, r)| {
                        (
                            i,
                            r.iter().zip(&q).map(|(a, b)| (a - b).powi(2)).sum::<f64>(),
                        )
                    })
                    .min_by(|a, b| a.1.total_cmp(&b.1))
                    .map_or(0, |(i, _)| i);
                translation_error(&tr[best], p)
            })
            .collect();
        Ok(BaselineErrors {
            oracle,
            retrieval,
            mean_pose,
        })
    }

    /// Adds `other`'s errors to these.
    pub fn append(&mut self, other: BaselineErrors) {
        self.oracle.extend(other.oracle);
        self.retrieval.extend(other.retrieval);
        self.mean_pose.extend(other.mean_pose);
    }

    /// The median of each baseline's errors.
    pub fn medians(&self) -> Baselines {
        Baselines {
            oracle: median(self.oracle.clone()),
            retrieval: median(self.retrieval.clone()),
            mean_pose: median(self.mean_pose.clone()),
        }
    }
}

/// Per record of `rows`: the per-channel mean and standard deviation of its raw
/// descriptors.
fn global_descriptors(b: &Buffer, rows: &[usize]) -> Result<Vec<Vec<f64>>> {
    let d = b.footer().channels as usize;
    rows.iter()
        .map(|&i| {
            let raw = b.descriptors(i)?;
            let m = (raw.len() / d).max(1) as f64;
            let mut g = vec![0.0; 2 * d];
            for row in raw.chunks_exact(d) {
                for (c, &v) in row.iter().enumerate() {
                    g[c] += v as f64 / m;
                    g[d + c] += (v as f64).powi(2) / m;
                }
            }
            for c in 0..d {
                g[d + c] = (g[d + c] - g[c] * g[c]).max(0.0).sqrt();
            }
            Ok(g)
        })
        .collect()
}

/// Mean and standard deviation (floored) of each column.
fn column_stats(rows: &[Vec<f64>]) -> (Vec<f64>, Vec<f64>) {
    let n = rows.len().max(1) as f64;
    let w = rows.first().map_or(0, Vec::len);
    let mut mu = vec![0.0; w];
    let mut sq = vec![0.0; w];
    for r in rows {
        for (k, v) in r.iter().enumerate() {
            mu[k] += v / n;
            sq[k] += v * v / n;
        }
    }
    let sd = mu
        .iter()
        .zip(&sq)
        .map(|(m, s)| (s - m * m).max(0.0).sqrt().max(1e-9))
        .collect();
    (mu, sd)
}

fn median(mut v: Vec<f64>) -> f64 {
    flashmix_train::eval::median(&mut v)
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Isometry3, Matrix6};

    /// A draw of `n` scans at the origin, every variant `off` metres away along x, each
    /// estimate with confidence `value`, and the baselines' errors all `base`.
    fn draw(n: usize, off: f64, value: f64, base: f64) -> Draw {
        let at = |x: f64| Isometry3::translation(x, 0.0, 0.0);
        let c = Confidence {
            value,
            sigma_m: 1.0,
            covariance: Matrix6::identity(),
        };
        Draw {
            scans: n,
            truth: vec![at(0.0); n],
            poses: std::array::from_fn(|_| vec![at(off); n]),
            confidences: std::array::from_fn(|_| vec![c; n]),
            baselines: BaselineErrors {
                oracle: vec![base; n],
                retrieval: vec![2.0 * base; n],
                mean_pose: vec![3.0 * base; n],
            },
            train_seconds: 4.0,
        }
    }

    #[test]
    fn draws_pool_their_estimates_in_one_line() {
        // Two draws of three scans: one 0.5 m off and sure of it, one 3 m off and
        // doubtful.
        let mut pooled = draw(3, 0.5, 0.9, 1.0);
        pooled.append(draw(3, 3.0, 0.1, 2.0));
        let lines = pooled.lines("real", 2, FAILURE_M);
        assert_eq!(lines.len(), 3);
        let l = &lines[0];
        assert_eq!((l.scans, l.draws), (3, 2));
        assert!((l.t_mean_m - 1.75).abs() < 1e-9, "{l}");
        assert!((l.reloc_5m5deg - 1.0).abs() < 1e-12, "{l}");
        // Every estimate of the second draw failed (> 2 m), and only those.
        assert_eq!(l.failures, 3);
        assert!(l.confidence_auroc.is_nan(), "fewer than 5 failures: {l}");
        // The baselines' medians are over both draws' errors: 1, 1, 1, 2, 2, 2.
        assert!((l.oracle_t_median_m - 1.5).abs() < 1e-9, "{l}");
        assert!((l.retrieval_t_median_m - 3.0).abs() < 1e-9, "{l}");
        assert!(
            (l.train_seconds - 4.0).abs() < 1e-12,
            "the mean per draw: {l}"
        );
        // With enough failures, the doubtful draw's estimates rank below the sure one's.
        let mut many = draw(5, 0.5, 0.9, 1.0);
        many.append(draw(5, 3.0, 0.1, 1.0));
        let l = &many.lines("real", 2, FAILURE_M)[0];
        assert_eq!(l.failures, 5);
        assert!((l.confidence_auroc - 1.0).abs() < 1e-12, "{l}");
    }
}
