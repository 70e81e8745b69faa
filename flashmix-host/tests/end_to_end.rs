//! `flashmix demo --quick` end to end: simulate, buffer, train on two traversals, export
//! f32 and int8 blobs, and localise the held-out third through the core, far better than
//! predicting the mean pose.
//!
//! Measured (deterministic; each scan the medoid of 8 sampling starts): held-out median
//! 1.80 m / 1.00 deg in f32, 1.83 m / 1.00 deg in int8, against about 120 m / 90 deg for
//! the mean pose. The tests assert a fifth of the
//! baseline, which an untrained or broken model cannot reach, and int8 within 20 % (plus
//! 1 m or 1 degree) of f32.
//!
//! The demo runs once, into the test target's scratch folder ([`quick_demo`]); each test
//! below checks one thing of it. A test that changes the model folder works on its own
//! copy.

use flashmix_host::config::Config;
use flashmix_host::io::dataset::{self, Format};
use flashmix_host::runs::evaluate::ModelMetrics;
use flashmix_host::runs::{demo, evaluate, localize};
use flashmix_host::stages::backbone::{Geometric, GeometricConfig};
use flashmix_host::stages::buffer::{Buffer, BuildConfig};
use flashmix_host::stages::frontend::FrontEnd;
use flashmix_host::stages::model::{self, Variant};
use flashmix_host::stages::refine::{self, REFINE_FILE};
use flashmix_train::eval::{Metrics, Poses, evaluate};
use indicatif::ProgressBar;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

/// The quick demo, run once for every test of this file.
struct Demo {
    /// Its output folder.
    dir: PathBuf,
    cfg: Config,
    /// The f32 and int8 metrics of the held-out traversal.
    f32m: ModelMetrics,
    int8m: ModelMetrics,
    /// The report as `report.json` holds it.
    report: serde_json::Value,
    /// The recorded poses of the test scans.
    truth: Poses,
    /// The mean training position for every test scan.
    baseline: Metrics,
    train_scans: usize,
}

fn quick_demo() -> &'static Demo {
    static DEMO: OnceLock<Demo> = OnceLock::new();
    DEMO.get_or_init(|| {
        let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join("end_to_end-quick-demo");
        let _ = std::fs::remove_dir_all(&dir);
        let cfg = Config::preset("demo-quick").unwrap().unwrap();
        let report =
            demo::demo(&dir, &cfg, &Geometric::default(), |_| ProgressBar::hidden()).unwrap();
        let train = Buffer::open(&dir.join("train.fmb")).unwrap();
        let test = Buffer::open(&dir.join("test.fmb")).unwrap();
        let mut mean = nalgebra::Vector3::zeros();
        for i in 0..train.len() {
            mean += train.pose_of(i).translation.vector / train.len() as f64;
        }
        // One pose per scan, whose records are its sampling starts.
        let truth: Poses = test.scans().iter().map(|r| test.pose_of(r.start)).collect();
        let centre =
            nalgebra::Isometry3::from_parts(mean.into(), nalgebra::UnitQuaternion::identity());
        let baseline = evaluate(&vec![centre; truth.len()], &truth, 5.0, 5.0);
        eprintln!(
            "f32 {:?}\nint8 {:?}\nmean pose {baseline:?}",
            report.float, report.int8
        );
        Demo {
            f32m: report.float.clone(),
            int8m: report.int8.clone(),
            report: serde_json::to_value(&report).unwrap(),
            dir,
            cfg,
            truth,
            baseline,
            train_scans: train.len(),
        }
    })
}

impl Demo {
    fn model_dir(&self) -> PathBuf {
        self.dir.join("model")
    }

    /// The model folder copied into `into`, for a test that changes it.
    fn model_copy(&self, into: &Path) -> PathBuf {
        let to = into.join("model");
        std::fs::create_dir_all(&to).unwrap();
        for e in std::fs::read_dir(self.model_dir()).unwrap() {
            let e = e.unwrap();
            std::fs::copy(e.path(), to.join(e.file_name())).unwrap();
        }
        to
    }

    /// The raw test traversal, as `localize` reads it.
    fn test_scans(&self) -> Vec<(String, flashmix_host::io::read::ScanIter)> {
        dataset::open(&self.dir.join("world/outdoor-2"), &Format::Auto).unwrap()
    }

    /// The build settings of the demo's buffers, whose front end `localize` needs.
    fn build(&self) -> BuildConfig {
        BuildConfig {
            preprocess: self.cfg.preprocess,
            points: self.cfg.buffer.points,
            seed: self.cfg.buffer.seed,
            ..BuildConfig::default()
        }
    }

    /// `localize` of the raw test scans with the int8 blob of `model_dir` into `poses`,
    /// through `build`'s front end with the demo's sampling starts.
    fn localize(
        &self,
        model_dir: &Path,
        build: &BuildConfig,
        backbone: &Geometric,
        poses: &Path,
        refine: bool,
    ) -> anyhow::Result<localize::Localized> {
        localize::localize(
            &model_dir.join(model::INT8_BLOB),
            self.test_scans(),
            &FrontEnd {
                starts: self.cfg.buffer.starts,
                ..build.front_end(backbone)
            },
            poses,
            localize::PoseFormat::Tum,
            refine,
            &ProgressBar::hidden(),
        )
    }

    /// The median translation error of a pose file against the test scans' truth.
    fn median_error(&self, poses: &Path) -> f64 {
        let read = flashmix_host::io::poses::read_sequence(poses).unwrap();
        assert_eq!(read.len(), self.truth.len());
        let mut err: Vec<f64> = read
            .iter()
            .zip(&self.truth)
            .map(|(p, t)| flashmix_train::eval::translation_error(&p.pose, t))
            .collect();
        err.sort_by(f64::total_cmp);
        err[err.len() / 2]
    }
}

#[test]
fn the_f32_regressor_is_five_times_closer_than_the_mean_pose() {
    let d = quick_demo();
    let (m, b) = (&d.f32m, &d.baseline);
    assert!(
        m.t_median_m < 0.2 * b.t_median_m,
        "median {} m vs mean-pose {} m",
        m.t_median_m,
        b.t_median_m
    );
    assert!(
        m.r_median_deg < 0.2 * b.r_median_deg,
        "median {} deg vs mean-pose {} deg",
        m.r_median_deg,
        b.r_median_deg
    );
}

#[test]
fn int8_blobs_stay_within_a_fifth_of_f32() {
    let d = quick_demo();
    let cal = &d.report["int8_calibrated"];
    for (what, t, r) in [
        ("int8", d.int8m.t_median_m, d.int8m.r_median_deg),
        (
            "calibrated int8",
            cal["t_median_m"].as_f64().unwrap(),
            cal["r_median_deg"].as_f64().unwrap(),
        ),
    ] {
        assert!(
            t < d.f32m.t_median_m * 1.2 + 1.0 && r < d.f32m.r_median_deg * 1.2 + 1.0,
            "{what} {t} m {r} deg vs f32 {} m {} deg",
            d.f32m.t_median_m,
            d.f32m.r_median_deg
        );
    }
}

#[test]
fn refinement_brings_the_int8_poses_to_centimetres() {
    // Against the training scans' stored points, the int8 poses refinement keeps are
    // centimetres from the truth, and it keeps most. A refinement that registered to
    // nothing would keep the regressed poses (metres off) and fail both.
    let d = quick_demo();
    let refine = &d.report["int8_refine"];
    let (rt, r025) = (
        refine["metrics"]["t_median_m"].as_f64().unwrap(),
        refine["metrics"]["reloc_rate_0.25m_5deg"].as_f64().unwrap(),
    );
    assert!(
        rt < 0.05 && rt < 0.05 * d.int8m.t_median_m && r025 > 0.8,
        "int8+refine median {rt} m, {r025} within 0.25 m: {refine}"
    );
    assert!(refine["outcomes"]["refined"].as_u64().unwrap() > 0);
    assert!(refine["refine_ms_per_scan"].as_f64().unwrap() > 0.0);
}

#[test]
fn the_report_holds_what_the_readme_promises() {
    let d = quick_demo();
    let report = &d.report;
    for key in [
        "t_mean_m",
        "t_median_m",
        "r_mean_deg",
        "r_median_deg",
        "reloc_rate",
    ] {
        assert!(
            report["float"][key].is_number() && report["int8"][key].is_number(),
            "{key}"
        );
    }
    assert!(report["train_seconds"].as_f64().unwrap() > 0.0);
    let seqs = report["per_sequence"].as_object().unwrap();
    assert_eq!(seqs.len(), 1, "one test sequence");
    let seq = seqs.values().next().unwrap();
    assert_eq!(seq["float"]["t_median_m"], report["float"]["t_median_m"]);
    let (coarse, fine) = (
        report["float"]["reloc_rate_5m_5deg"].as_f64().unwrap(),
        report["float"]["reloc_rate_0.25m_5deg"].as_f64().unwrap(),
    );
    assert!(fine <= coarse && coarse == report["float"]["reloc_rate"].as_f64().unwrap());
    // How well each variant's uncertainties order its errors, the rotation's beside the
    // position's: both well under a random order's area for the regressed poses (a
    // constant uncertainty would sit near it; measured: position 0.225 against 0.752,
    // rotation 0.139 against 0.717, f32).
    let confidence = report["confidence"].as_array().unwrap();
    for c in confidence.iter().filter(|c| c["model"] != "int8+refine") {
        for (ause, random) in [
            ("sigma_ause", "random_ause"),
            ("sigma_rot_ause", "random_rot_ause"),
        ] {
            let (a, r) = (c[ause].as_f64().unwrap(), c[random].as_f64().unwrap());
            assert!(a < 0.75 * r, "{ause} {a} against {r}: {c}");
        }
    }
    let written: serde_json::Value =
        serde_json::from_slice(&std::fs::read(d.dir.join("report.json")).unwrap()).unwrap();
    assert_eq!(&written, report);
}

#[test]
fn the_blobs_have_the_configured_shape_with_regions_sized_to_the_recording() {
    // The trainer sized the regions to the recording (at most one per 6 training
    // positions); the rest of the shape is the configured one, and every blob loads in
    // the core.
    let d = quick_demo();
    let bytes = |blob: &str| std::fs::read(d.model_dir().join(blob)).unwrap();
    let f32_bytes = bytes(model::F32_BLOB);
    let trained = flashmix_core::Blob::new_checked(&f32_bytes).unwrap().config;
    let configured = d.cfg.model_config(d.cfg.buffer.points as u16, 32);
    assert_eq!(
        trained,
        flashmix_core::ModelConfig {
            regions: trained.regions,
            ..configured
        }
    );
    let scans = d.report["train_scans"].as_u64().unwrap() as u16 / d.cfg.buffer.passes as u16;
    assert!(trained.regions > 1 && trained.regions <= configured.regions.min(scans / 6));
    assert_eq!(d.report["parameters"], trained.param_count());
    for blob in [model::INT8_BLOB, model::INT8_CALIBRATED_BLOB] {
        flashmix_core::Blob::new_checked(&bytes(blob)).unwrap();
    }
}

#[test]
fn tum_files_beside_the_report_hold_every_test_scan() {
    // For evo: the recorded poses and each variant's.
    let d = quick_demo();
    let seq_name = d.report["per_sequence"]
        .as_object()
        .unwrap()
        .keys()
        .next()
        .unwrap()
        .clone();
    let tum = |tag: &str| {
        let file = d.model_dir().join(format!("poses-{seq_name}-{tag}.tum"));
        flashmix_host::io::poses::read_sequence(&file).unwrap()
    };
    let recorded = tum("truth");
    assert_eq!(recorded.len(), d.truth.len());
    for (p, t) in recorded.iter().zip(&d.truth) {
        let (v, t) = (p.pose.translation.vector, t.translation.vector);
        assert!((v.x - t.x).abs() < 1e-6 && (v.z - t.z).abs() < 1e-6);
    }
    for v in Variant::ALL {
        assert_eq!(tum(v.name()).len(), d.truth.len(), "{v}");
    }
}

#[test]
fn export_from_the_checkpoint_gives_the_very_files_train_wrote() {
    // `flashmix export` rewrites the blobs and the refine file from the checkpoint, and
    // reports int8 against f32 on the test buffer.
    let d = quick_demo();
    let scratch = tempfile::tempdir().unwrap();
    let model_dir = d.model_copy(scratch.path());
    let files = [model::F32_BLOB, model::INT8_CALIBRATED_BLOB, REFINE_FILE];
    let before: Vec<Vec<u8>> = files
        .iter()
        .map(|b| std::fs::read(model_dir.join(b)).unwrap())
        .collect();
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_flashmix"))
        .args(["export", "--model"])
        .arg(&model_dir)
        .arg("--buffer")
        .arg(d.dir.join("train.fmb"))
        .arg("--test")
        .arg(d.dir.join("test.fmb"))
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    // The epochs the schedule ran: the configured ones, or more to reach the step floor.
    let epochs = d.cfg.train.schedule(d.train_scans).epochs;
    assert!(
        text.contains(&format!("export epochs={epochs}")) && text.contains("int8 vs f32 on"),
        "{text}"
    );
    for (b, old) in files.iter().zip(&before) {
        assert_eq!(&std::fs::read(model_dir.join(b)).unwrap(), old, "{b}");
    }
}

#[test]
fn int8_moves_the_f32_poses_by_a_fraction_of_the_error() {
    // int8 moves the quick demo's poses by 0.25 m on average (a 2.1 m f32 median: the
    // rotation anchor of a scan whose two largest region logits are close can differ);
    // a broken int8 path moves poses by tens of metres.
    let d = quick_demo();
    let diff = evaluate::int8_vs_f32(&d.model_dir(), &d.dir.join("test.fmb")).unwrap();
    assert_eq!(diff.scans, d.truth.len());
    assert!(
        diff.t_mean_m < 0.2 * d.f32m.t_median_m + 0.2,
        "int8 moves poses by {diff:?}"
    );
    assert_eq!(d.report["int8_vs_float"]["t_mean_m"], diff.t_mean_m);
}

#[test]
fn localize_on_the_raw_scans_is_as_accurate_as_the_buffer_evaluation() {
    // The int8 blob from the same sampling starts as the test buffer's records (whose
    // descriptors are f16, so the poses differ a little): TUM lines, one per scan, in
    // time order, as far off as the evaluation's.
    let d = quick_demo();
    assert!(d.cfg.buffer.starts > 1, "the demo combines several starts");
    let scratch = tempfile::tempdir().unwrap();
    let poses = scratch.path().join("poses.tum");
    let n = d
        .localize(
            &d.model_dir(),
            &d.build(),
            &Geometric::default(),
            &poses,
            false,
        )
        .unwrap()
        .scans;
    assert_eq!(n, d.truth.len());
    let median = d.median_error(&poses);
    assert!(
        median < 0.2 * d.baseline.t_median_m,
        "localize median {median} m"
    );
    let read = flashmix_host::io::poses::read_sequence(&poses).unwrap();
    assert!(read.windows(2).all(|w| w[1].timestamp > w[0].timestamp));
    let evaluated = d.int8m.t_median_m;
    assert!(
        (median - evaluated).abs() < 0.1 * evaluated + 0.05,
        "localize median {median} m, eval {evaluated} m"
    );
}

#[test]
fn localize_with_refinement_reaches_centimetres() {
    let d = quick_demo();
    let scratch = tempfile::tempdir().unwrap();
    let poses = scratch.path().join("refined.tum");
    let done = d
        .localize(
            &d.model_dir(),
            &d.build(),
            &Geometric::default(),
            &poses,
            true,
        )
        .unwrap();
    assert_eq!(done.scans, d.truth.len());
    assert_eq!(done.outcomes.values().sum::<usize>(), d.truth.len());
    let median = d.median_error(&poses);
    assert!(
        median < 0.05 && median < 0.05 * d.int8m.t_median_m,
        "localize --refine median {median} m (regressed int8: {} m)",
        d.int8m.t_median_m
    );
}

/// Each line of the confidence file beside `poses` (timestamp, confidence, sigma and the
/// covariance): its timestamp and confidence.
fn confidences(poses: &Path) -> Vec<(f64, f64)> {
    let side = localize::confidence_path(poses);
    std::fs::read_to_string(&side)
        .unwrap()
        .lines()
        .map(|l| {
            let v: Vec<f64> = l.split(' ').map(|w| w.parse().unwrap()).collect();
            assert_eq!(v.len(), 1 + localize::confidence::COLUMNS, "{l}");
            (v[0], v[1])
        })
        .collect()
}

impl Demo {
    /// The AUROC of the confidences beside `poses` as a detector of a failure (more
    /// than 2 m off), and the failures.
    fn confidence_auroc(&self, poses: &Path) -> (f64, usize) {
        let read = flashmix_host::io::poses::read_sequence(poses).unwrap();
        let conf = confidences(poses);
        assert_eq!(conf.len(), read.len(), "one confidence per pose");
        for (c, p) in conf.iter().zip(&read) {
            assert!(
                (c.0 - p.timestamp.unwrap()).abs() < 1e-5,
                "{c:?} beside {}",
                p.timestamp.unwrap()
            );
            assert!((0.0..=1.0).contains(&c.1), "{c:?}");
        }
        let failed: Vec<bool> = read
            .iter()
            .zip(&self.truth)
            .map(|(p, t)| {
                let d = p.pose.translation.vector - t.translation.vector;
                d.xy().norm() > 2.0
            })
            .collect();
        let c: Vec<f64> = conf.iter().map(|c| c.1).collect();
        let failures = failed.iter().filter(|f| **f).count();
        (flashmix_train::eval::auroc(&c, &failed), failures)
    }
}

#[test]
fn the_confidence_beside_each_pose_tells_a_miss_from_a_fix() {
    // A constant or random confidence scores 0.5 (within 0.02 for some 300 failures);
    // refinement's fitness and covariance separate the refined poses (centimetres) from
    // the kept regressed ones (metres): measured 0.990; the region head's certainty and
    // the scatter of the 8 sampling starts rank the regressed poses less well: measured
    // 0.605 (a failure here is the position's alone, while the confidence also counts
    // the rotation).
    let d = quick_demo();
    let scratch = tempfile::tempdir().unwrap();
    for (refine, at_least) in [(true, 0.9), (false, 0.55)] {
        let poses = scratch.path().join(format!("poses-{refine}.tum"));
        d.localize(
            &d.model_dir(),
            &d.build(),
            &Geometric::default(),
            &poses,
            refine,
        )
        .unwrap();
        let (auroc, failures) = d.confidence_auroc(&poses);
        eprintln!("refine={refine}: {failures} failures, confidence AUROC {auroc:.3}");
        assert!(failures >= 5, "too few failures to judge: {failures}");
        assert!(
            auroc >= at_least,
            "refine={refine}: AUROC {auroc} with {failures} failures"
        );
    }
}

#[test]
fn a_refine_file_of_another_model_or_none_is_refused_before_any_scan() {
    let d = quick_demo();
    let scratch = tempfile::tempdir().unwrap();
    let model_dir = d.model_copy(scratch.path());
    let refine_file = model_dir.join(REFINE_FILE);
    let poses = scratch.path().join("refined.tum");
    let run = || {
        d.localize(&model_dir, &d.build(), &Geometric::default(), &poses, true)
            .unwrap_err()
            .to_string()
    };
    let mut other = refine::file::read(&refine_file).unwrap();
    other.models = vec![0xdead_beef];
    refine::file::write(&refine_file, &other).unwrap();
    let e = run();
    assert!(
        e.contains("refine.fmr")
            && e.contains("another model than")
            && e.contains("model.int8.fmx"),
        "{e}"
    );
    std::fs::remove_file(&refine_file).unwrap();
    let e = run();
    assert!(
        e.contains("refine.fmr") && e.contains("no refine file"),
        "{e}"
    );
}

#[test]
fn a_front_end_or_buffer_of_other_settings_is_refused_naming_both_sides() {
    // Another backbone setting, or other preprocessing: `localize`, `eval` and
    // `board-data` refuse before any scan is read, naming the model and what differs.
    let d = quick_demo();
    let scratch = tempfile::tempdir().unwrap();
    let poses = scratch.path().join("poses.tum");
    let (geometric, build) = (Geometric::default(), d.build());
    let other = Geometric::new(GeometricConfig {
        scales: vec![8, 16],
    });
    let mut coarse = build.clone();
    coarse.preprocess.voxel = 0.7;
    for (backbone, settings, want) in [
        (&other, &build, "backbone"),
        (&geometric, &coarse, "preprocessed"),
    ] {
        let e = d
            .localize(&d.model_dir(), settings, backbone, &poses, false)
            .unwrap_err()
            .to_string();
        assert!(e.contains("model.int8.fmx") && e.contains(want), "{e}");
    }
    let other_buf = scratch.path().join("coarse.fmb");
    flashmix_host::stages::buffer::build(
        d.test_scans(),
        &geometric,
        &coarse,
        &other_buf,
        &ProgressBar::hidden(),
    )
    .unwrap();
    let e = evaluate::evaluate_dir(&d.model_dir(), &other_buf, (5.0, 5.0), false)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("coarse.fmb") && e.contains("preprocessed"),
        "{e}"
    );
    let e = flashmix_host::runs::board::write(
        &scratch.path().join("board"),
        &d.model_dir().join(model::INT8_BLOB),
        &build.front_end(&other),
        &[],
        1,
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("geometric backbone"), "{e}");
}

#[test]
fn cli_errors_name_the_file() {
    let d = tempfile::tempdir().unwrap();
    let run = |args: &[&str]| {
        std::process::Command::new(env!("CARGO_BIN_EXE_flashmix"))
            .args(args)
            .output()
            .unwrap()
    };
    let missing = d.path().join("nope.fmb");
    let o = run(&[
        "train",
        "--buffer",
        missing.to_str().unwrap(),
        "--out",
        d.path().join("m").to_str().unwrap(),
    ]);
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.starts_with("error: ") && err.contains("nope.fmb"),
        "{err}"
    );
    let o = run(&[
        "eval",
        "--model",
        d.path().to_str().unwrap(),
        "--buffer",
        missing.to_str().unwrap(),
    ]);
    assert!(!o.status.success() && String::from_utf8_lossy(&o.stderr).contains("nope.fmb"));

    // Progress where stderr is not a terminal (a log, CI): plain lines, not nothing.
    let tiny = d.path().join("tiny.toml");
    std::fs::write(&tiny, "[simulate]\nworld = \"indoor\"\nmax_scans = 8\n").unwrap();
    let o = run(&[
        "simulate",
        "--config",
        tiny.to_str().unwrap(),
        "--out",
        d.path().join("sim").to_str().unwrap(),
    ]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{err}");
    assert!(
        err.lines()
            .any(|l| l.starts_with("simulate: ") && l.contains(" scans (")),
        "{err}"
    );

    // Configurations: a preset prints, a typo in a file is an error naming file and key.
    let o = run(&["config", "dcc"]);
    assert!(o.status.success());
    let text = String::from_utf8_lossy(&o.stdout).to_string();
    assert_eq!(
        Config::parse(&text, "dcc").unwrap(),
        Config::preset("dcc").unwrap().unwrap()
    );
    let bad = d.path().join("bad.toml");
    std::fs::write(&bad, "[train]\nepochz = 3\n").unwrap();
    let o = run(&[
        "train",
        "--config",
        bad.to_str().unwrap(),
        "--buffer",
        missing.to_str().unwrap(),
        "--out",
        d.path().join("m").to_str().unwrap(),
    ]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        !o.status.success() && err.contains("bad.toml") && err.contains("epochz"),
        "{err}"
    );
    let o = run(&[
        "export",
        "--model",
        d.path().to_str().unwrap(),
        "--buffer",
        "x.fmb",
    ]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        !o.status.success() && err.contains("checkpoint.fmc"),
        "{err}"
    );
}
