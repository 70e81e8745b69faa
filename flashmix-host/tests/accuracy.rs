//! The accuracy protocol's quick version end to end, with the built-in default settings:
//! on the simulated town the regressor must land far closer than the mean training pose
//! and closer than descriptor retrieval, and on the real nuScenes sample (train on even scans, test on odd ones) closer than
//! descriptor retrieval and the mean pose; refined, centimetres on the town and well below
//! the nearest training pose on nuScenes. An untrained or broken model passes neither.
//! Without the nuScenes sample (`flashmix_tests::data::external`) the town is checked
//! alone.

use flashmix_host::config::Config;
use flashmix_host::runs::accuracy::{AccuracyLine, Protocol};
use indicatif::ProgressBar;

#[test]
fn quick_protocol_beats_its_baselines() {
    let real = flashmix_tests::data::external("quick_protocol_beats_its_baselines", "nuscenes-39");
    let data = flashmix_tests::data::external_root();
    let work = tempfile::tempdir().unwrap();
    let protocol = Protocol {
        base: Config::resolve(None).unwrap(),
        quick: true,
        data,
        work: work.path().to_path_buf(),
        backbone: flashmix_host::stages::backbone::Choice::Geometric,
        draws: 2,
    };
    let mut sets = vec!["town".to_string()];
    if real.is_some() {
        sets.push("nuscenes-39".to_string());
    }
    let lines = protocol
        .run(&sets, |_| ProgressBar::hidden(), |l| eprintln!("{l}"))
        .unwrap();
    assert_eq!(lines.len(), 3 * sets.len());
    let get = |set: &str, model: &str| -> &AccuracyLine {
        lines
            .iter()
            .find(|l| l.set == set && l.model.name() == model)
            .unwrap()
    };
    for model in ["f32", "int8"] {
        let town = get("town", model);
        assert!(town.t_median_m < 0.1 * town.mean_pose_t_median_m, "{town}");
        assert!(town.oracle_t_median_m < town.retrieval_t_median_m, "{town}");
        // The region classifier and its anchors: closer than the place-recognition
        // baseline, and most scans within 5 m / 5 deg.
        assert!(town.t_median_m < town.retrieval_t_median_m, "{town}");
        assert!(town.reloc_5m5deg > 0.75, "{town}");
        if real.is_some() {
            let real = get("nuscenes-39", model);
            // Its 39 scans split even / odd: 19 test scans, in two draws.
            assert_eq!((real.scans, real.draws), (19, 2), "{real}");
            assert!(real.t_median_m < real.retrieval_t_median_m, "{real}");
            assert!(real.t_median_m < 0.2 * real.mean_pose_t_median_m, "{real}");
        }
    }
    // Refinement against the training scans' stored points: on the town centimetres and
    // most scans within 0.25 m (measured: 0.009 m, 84.7 %; the regressed poses: 2.1 m,
    // 0.9 %), all but those the regressor put more than 5 m off; on the real sample well
    // below the oracle (the nearest training pose), which no lookup of the training set
    // can beat (measured: 0.151 m against 2.09 m).
    let (q, r) = (get("town", "int8"), get("town", "int8+refine"));
    assert!(r.t_median_m < 0.05 && r.reloc_025m5deg > 0.75, "{r}");
    assert!(r.reloc_5m5deg >= q.reloc_5m5deg, "{r} vs {q}");
    if real.is_some() {
        let (q, r) = (
            get("nuscenes-39", "int8"),
            get("nuscenes-39", "int8+refine"),
        );
        assert!(
            r.t_median_m < 0.5 * q.t_median_m && r.t_median_m < 0.5 * r.oracle_t_median_m,
            "{r} vs {q}"
        );
    }
    // int8 stays near f32.
    let (f, q) = (get("town", "f32"), get("town", "int8"));
    assert!((q.t_median_m - f.t_median_m).abs() < 0.2 * f.t_median_m + 0.5);
    // The printed line carries every field.
    let text = f.to_string();
    for key in [
        "set=town",
        "model=f32",
        "scans=",
        "draws=",
        "t_median_m=",
        "r_median_deg=",
        "t_mean_m=",
        "reloc_5m5deg=",
        "reloc_025m5deg=",
        "oracle_t_median_m=",
        "retrieval_t_median_m=",
        "mean_pose_t_median_m=",
        "train_seconds=",
        "failures=",
        "confidence_auroc=",
        "t_median_top90_m=",
        "misses_5m_flagged=",
        "sigma_auroc=",
        "error_over_sigma_median=",
        "sigma_ause=",
        "sigma_rot_ause=",
    ] {
        assert!(text.contains(key), "{text}");
    }
    // The confidence: refinement's fitness and covariance tell a refined pose from a
    // kept regressed one (measured on the quick town: AUROC 0.993); the region head's
    // certainty (position and rotation) ranks the regressed poses better than chance
    // (0.615-0.621, 357 failures: chance is 0.5 within 0.02) and puts the scans it put
    // more than 5 m off among its 10 % least confident far more often than chance would
    // (33 of 83, chance 8; asserted: a fifth, twice chance). A constant confidence scores 0.5; a
    // random one flags a tenth.
    let refined = get("town", "int8+refine");
    if refined.failures >= 5 {
        assert!(refined.confidence_auroc > 0.9, "{refined}");
        assert!(refined.sigma_auroc > 0.9, "{refined}");
    }
    // The registration's covariance has the size of its errors: a median error of 1-5
    // standard deviations (1.54 if calibrated; measured 2.2-2.8 on every set), where one
    // a thousand times too small or too large would be far outside.
    let ratio = refined.error_over_sigma_median;
    assert!((1.0..5.0).contains(&ratio), "{refined}");
    // `sigma_m` orders the errors: its sparsification area (AUSE) is well under a
    // random order's (measured on the quick town: refined 0.138 against 0.972,
    // regressed 0.22 against 0.75; on nuScenes refined 0.071 against 0.797). A constant
    // sigma drops the scans in their given order, near the random area; a reversed one
    // is above it.
    let ause = |l: &AccuracyLine| l.sigma_ause.ause < 0.5 * l.sigma_ause.random;
    assert!(ause(refined), "{refined}");
    if real.is_some() {
        let r = get("nuscenes-39", "int8+refine");
        assert!(ause(r), "{r}");
    }
    // The regressed rotation's uncertainty (the spread of the hesitated-between regions'
    // orientations plus the regressed turn) orders the rotation errors in the same way
    // (measured on the quick town: 0.139 against 0.717 for f32, 0.142 against 0.731
    // for int8).
    let rot_ause = |l: &AccuracyLine| l.sigma_rot_ause.ause < 0.5 * l.sigma_rot_ause.random;
    for model in ["f32", "int8"] {
        let town = get("town", model);
        assert!(ause(town), "{town}");
        assert!(rot_ause(town), "{town}");
        assert!(town.confidence_auroc > 0.55, "{town}");
        assert!(town.t_median_top90_m < town.t_median_m, "{town}");
        let (misses, flagged) = town.misses_5m;
        assert!(misses > 0 && flagged * 5 >= misses, "{town}");
    }
}
