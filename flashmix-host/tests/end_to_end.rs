//! `flashmix demo --quick` end to end: simulate, buffer, train on two traversals, export
//! f32 and int8 blobs, and localise the held-out third through the core, far better than
//! predicting the mean pose.
//!
//! Measured (deterministic): held-out median 5.7 m / 4.2 deg in f32, 5.8 m / 4.3 deg in
//! int8, against about 120 m / 90 deg for the mean pose. The test asserts a fifth of the
//! baseline, which an untrained or broken model cannot reach, and int8 within 20 % (plus
//! 1 m or 1 degree) of f32.

use flashmix_core::pose::Quat;
use flashmix_host::config::Config;
use flashmix_host::runs::{demo, evaluate, localize};
use flashmix_host::stages::backbone::{Geometric, GeometricConfig};
use flashmix_host::stages::buffer::{Buffer, BuildConfig};
use flashmix_host::stages::model;
use flashmix_train::eval::evaluate;
use flashmix_train::samples::Samples;
use indicatif::ProgressBar;

#[test]
fn quick_demo_localises_the_held_out_traversal() {
    let d = tempfile::tempdir().unwrap();
    let cfg = Config::preset("demo-quick").unwrap().unwrap();
    let report = demo::demo(
        d.path(),
        &cfg,
        &flashmix_host::stages::backbone::Geometric::default(),
        |_| ProgressBar::hidden(),
    )
    .unwrap();
    let (f32m, int8m) = (report.float.clone(), report.int8.clone());
    // The report as `report.json` holds it.
    let report = serde_json::to_value(&report).unwrap();

    // The mean training pose for every test scan.
    let train = Buffer::open(&d.path().join("train.fmb")).unwrap();
    let test = Buffer::open(&d.path().join("test.fmb")).unwrap();
    let mut mean = [0.0; 3];
    for i in 0..train.len() {
        let (t, _) = train.pose(i);
        (0..3).for_each(|k| mean[k] += t[k] / train.len() as f64);
    }
    let truth: Vec<_> = (0..test.len())
        .map(|i| flashmix_host::runs::evaluate::recorded_pose(&test, i))
        .collect();
    let baseline = evaluate(&vec![(mean, Quat::IDENTITY); truth.len()], &truth, 5.0, 5.0);
    eprintln!("f32 {f32m:?}\nint8 {int8m:?}\nmean pose {baseline:?}");

    assert!(
        f32m.t_median_m < 0.2 * baseline.t_median_m,
        "median {} m vs mean-pose {} m",
        f32m.t_median_m,
        baseline.t_median_m
    );
    assert!(
        f32m.r_median_deg < 0.2 * baseline.r_median_deg,
        "median {} deg vs mean-pose {} deg",
        f32m.r_median_deg,
        baseline.r_median_deg
    );
    assert!(
        int8m.t_median_m < f32m.t_median_m * 1.2 + 1.0,
        "int8 {} m vs f32 {} m",
        int8m.t_median_m,
        f32m.t_median_m
    );
    assert!(
        int8m.r_median_deg < f32m.r_median_deg * 1.2 + 1.0,
        "int8 {} deg vs f32 {} deg",
        int8m.r_median_deg,
        f32m.r_median_deg
    );

    // Int8 with input scales calibrated on the training buffer holds the same bound.
    let cal = &report["int8_calibrated"];
    let (ct, cr) = (
        cal["t_median_m"].as_f64().unwrap(),
        cal["r_median_deg"].as_f64().unwrap(),
    );
    assert!(
        ct < f32m.t_median_m * 1.2 + 1.0 && cr < f32m.r_median_deg * 1.2 + 1.0,
        "calibrated int8 {ct} m {cr} deg"
    );

    // Refinement against the training scans' stored points: the int8 poses it keeps are
    // centimetres from the truth, and it keeps most. A refinement that registered to
    // nothing would keep the regressed poses (metres off) and fail both.
    let refine = &report["int8_refine"];
    let (rt, r025) = (
        refine["metrics"]["t_median_m"].as_f64().unwrap(),
        refine["metrics"]["reloc_rate_0.25m_5deg"].as_f64().unwrap(),
    );
    assert!(
        rt < 0.05 && rt < 0.05 * int8m.t_median_m && r025 > 0.8,
        "int8+refine median {rt} m, {r025} within 0.25 m: {refine}"
    );
    assert!(refine["outcomes"]["refined"].as_u64().unwrap() > 0);
    assert!(refine["refine_ms_per_scan"].as_f64().unwrap() > 0.0);

    // The report holds what the README promises, and the blobs load in the core.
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
    assert_eq!(
        seq["float"]["t_median_m"], report["float"]["t_median_m"],
        "one test sequence"
    );
    let (coarse, fine) = (
        report["float"]["reloc_rate_5m_5deg"].as_f64().unwrap(),
        report["float"]["reloc_rate_0.25m_5deg"].as_f64().unwrap(),
    );
    assert!(fine <= coarse && coarse == report["float"]["reloc_rate"].as_f64().unwrap());
    // The trainer sized the regions to the recording (at most one per 6 training
    // positions), the rest of the shape is the configured one.
    let f32_bytes = std::fs::read(d.path().join("model").join(model::F32_BLOB)).unwrap();
    let trained = flashmix_core::Blob::new_checked(&f32_bytes).unwrap().config;
    let configured = cfg.model_config(cfg.buffer.points as u16, 32);
    assert_eq!(
        trained,
        flashmix_core::ModelConfig {
            regions: trained.regions,
            ..configured
        }
    );
    let scans = report["train_scans"].as_u64().unwrap() as u16 / cfg.buffer.passes as u16;
    assert!(trained.regions > 1 && trained.regions <= configured.regions.min(scans / 6));
    assert_eq!(report["parameters"], trained.param_count());
    let written: serde_json::Value =
        serde_json::from_slice(&std::fs::read(d.path().join("report.json")).unwrap()).unwrap();
    assert_eq!(written, report);
    // Beside the report, TUM pose files for evo: the recorded poses and each model's.
    let seq_name = seqs.keys().next().unwrap();
    let tum = |tag: &str| {
        flashmix_host::io::poses::read_sequence(
            &d.path()
                .join("model")
                .join(format!("poses-{seq_name}-{tag}.tum")),
        )
        .unwrap()
    };
    let recorded = tum("truth");
    assert_eq!(recorded.len(), truth.len());
    for (p, t) in recorded.iter().zip(&truth) {
        let v = p.pose.translation.vector;
        assert!((v.x - t.0[0]).abs() < 1e-6 && (v.z - t.0[2]).abs() < 1e-6);
    }
    for tag in ["f32", "int8", "int8+refine"] {
        assert_eq!(tum(tag).len(), truth.len(), "{tag}");
    }
    for blob in [
        model::F32_BLOB,
        model::INT8_BLOB,
        model::INT8_CALIBRATED_BLOB,
    ] {
        let bytes = std::fs::read(d.path().join("model").join(blob)).unwrap();
        flashmix_core::Blob::new_checked(&bytes).unwrap();
    }

    // `flashmix export` from the checkpoint gives the very blobs `train` wrote, and
    // reports int8 against f32 on the test buffer.
    let model_dir = d.path().join("model");
    let refine_file = model_dir.join(flashmix_host::stages::refine::REFINE_FILE);
    let before_refine = std::fs::read(&refine_file).unwrap();
    let before: Vec<Vec<u8>> = [model::F32_BLOB, model::INT8_CALIBRATED_BLOB]
        .iter()
        .map(|b| std::fs::read(model_dir.join(b)).unwrap())
        .collect();
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_flashmix"))
        .args(["export", "--model"])
        .arg(&model_dir)
        .arg("--buffer")
        .arg(d.path().join("train.fmb"))
        .arg("--test")
        .arg(d.path().join("test.fmb"))
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    // The epochs the schedule ran: the configured ones, or more to reach the step floor.
    let epochs = cfg.train_config().schedule(train.len()).epochs;
    assert!(
        text.contains(&format!("export epochs={epochs}")) && text.contains("int8 vs f32 on"),
        "{text}"
    );
    for (b, old) in [model::F32_BLOB, model::INT8_CALIBRATED_BLOB]
        .iter()
        .zip(&before)
    {
        assert_eq!(&std::fs::read(model_dir.join(b)).unwrap(), old, "{b}");
    }
    assert_eq!(std::fs::read(&refine_file).unwrap(), before_refine);
    let diff = evaluate::int8_vs_f32(&model_dir, &d.path().join("test.fmb")).unwrap();
    assert_eq!(diff.scans, test.len());
    // int8 moves the quick demo's poses by 0.25 m on average (a 2.1 m f32 median: the
    // rotation anchor of a scan whose two largest region logits are close can differ);
    // a broken int8 path moves poses by tens of metres.
    assert!(
        diff.t_mean_m < 0.2 * f32m.t_median_m + 0.2,
        "int8 moves poses by {diff:?}"
    );
    assert_eq!(report["int8_vs_float"]["t_mean_m"], diff.t_mean_m);

    // `flashmix localize` on the raw test scans (its own FPS start, the int8 blob): TUM
    // lines, one per scan, as accurate as the buffer-based evaluation.
    let poses = d.path().join("poses.tum");
    let inputs = flashmix_host::io::dataset::open(
        &d.path().join("world/outdoor-2"),
        &flashmix_host::io::dataset::Format::Auto,
    )
    .unwrap();
    let model = d.path().join("model").join(model::INT8_BLOB);
    let geometric = Geometric::default();
    let build = BuildConfig {
        preprocess: cfg.preprocess,
        points: cfg.buffer.points,
        seed: cfg.buffer.seed,
        ..BuildConfig::default()
    };
    let n = localize::localize(
        &model,
        inputs,
        &build.front_end(&geometric),
        &poses,
        localize::PoseFormat::Tum,
        false,
        &ProgressBar::hidden(),
    )
    .unwrap()
    .scans;
    assert_eq!(n, test.len());
    let read = flashmix_host::io::poses::read_sequence(&poses).unwrap();
    assert_eq!(read.len(), n);
    let mut err: Vec<f64> = read
        .iter()
        .zip(&truth)
        .map(|(p, t)| {
            (0..3)
                .map(|k| (p.pose.translation.vector[k] - t.0[k]).powi(2))
                .sum::<f64>()
                .sqrt()
        })
        .collect();
    err.sort_by(f64::total_cmp);
    let median = err[err.len() / 2];
    assert!(
        median < 0.2 * baseline.t_median_m,
        "localize median {median} m"
    );
    assert!(read.windows(2).all(|w| w[1].timestamp > w[0].timestamp));

    // `localize` with refinement: the same scans, centimetres instead of metres.
    let localize_refined = |poses: &std::path::Path| {
        let inputs = flashmix_host::io::dataset::open(
            &d.path().join("world/outdoor-2"),
            &flashmix_host::io::dataset::Format::Auto,
        )
        .unwrap();
        localize::localize(
            &model,
            inputs,
            &build.front_end(&geometric),
            poses,
            localize::PoseFormat::Tum,
            true,
            &ProgressBar::hidden(),
        )
    };
    let refined = d.path().join("refined.tum");
    let done = localize_refined(&refined).unwrap();
    assert_eq!(done.scans, test.len());
    assert_eq!(done.outcomes.values().sum::<usize>(), test.len());
    let read = flashmix_host::io::poses::read_sequence(&refined).unwrap();
    let mut err: Vec<f64> = read
        .iter()
        .zip(&truth)
        .map(|(p, t)| {
            let v = p.pose.translation.vector;
            ((v.x - t.0[0]).powi(2) + (v.y - t.0[1]).powi(2) + (v.z - t.0[2]).powi(2)).sqrt()
        })
        .collect();
    err.sort_by(f64::total_cmp);
    let refined_median = err[err.len() / 2];
    assert!(
        refined_median < 0.05 && refined_median < 0.05 * median,
        "localize --refine median {refined_median} m (without: {median} m)"
    );
    // A refine file written for another model, or none, is refused by name before any
    // scan is read.
    let mut other = flashmix_host::stages::refine::file::read(&refine_file).unwrap();
    other.models = vec![0xdead_beef];
    flashmix_host::stages::refine::file::write(&refine_file, &other).unwrap();
    let e = localize_refined(&refined).unwrap_err().to_string();
    assert!(
        e.contains("refine.fmr")
            && e.contains("another model than")
            && e.contains("model.int8.fmx"),
        "{e}"
    );
    std::fs::remove_file(&refine_file).unwrap();
    let e = localize_refined(&refined).unwrap_err().to_string();
    assert!(
        e.contains("refine.fmr") && e.contains("no refine file"),
        "{e}"
    );
    std::fs::write(&refine_file, &before_refine).unwrap();

    // A front end with another backbone setting, or other preprocessing, is refused
    // before any scan is read, naming the model and both sides.
    let other = Geometric::new(GeometricConfig {
        scales: vec![8, 16],
    });
    let mut coarse = build.clone();
    coarse.preprocess.voxel = 0.7;
    for (front, want) in [
        (build.front_end(&other), "backbone"),
        (coarse.front_end(&geometric), "preprocessed"),
    ] {
        let inputs = flashmix_host::io::dataset::open(
            &d.path().join("world/outdoor-2"),
            &flashmix_host::io::dataset::Format::Auto,
        )
        .unwrap();
        let e = localize::localize(
            &model,
            inputs,
            &front,
            &poses,
            localize::PoseFormat::Tum,
            false,
            &ProgressBar::hidden(),
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("model.int8.fmx") && e.contains(want), "{e}");
    }
    // `eval` on a buffer of other preprocessing is refused the same way.
    let other_buf = d.path().join("coarse.fmb");
    flashmix_host::stages::buffer::build(
        flashmix_host::io::dataset::open(
            &d.path().join("world/outdoor-2"),
            &flashmix_host::io::dataset::Format::Auto,
        )
        .unwrap(),
        &geometric,
        &coarse,
        &other_buf,
        &ProgressBar::hidden(),
    )
    .unwrap();
    let e = flashmix_host::runs::evaluate::evaluate_dir(
        &d.path().join("model"),
        &other_buf,
        (5.0, 5.0),
        false,
    )
    .unwrap_err()
    .to_string();
    assert!(
        e.contains("coarse.fmb") && e.contains("preprocessed"),
        "{e}"
    );
    let e = flashmix_host::runs::board::write(
        &d.path().join("board"),
        &model,
        &build.front_end(&other),
        &[],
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
