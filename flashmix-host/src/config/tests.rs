//! Presets, TOML round trips and the range check of every key.
use super::*;

#[test]
fn every_preset_parses_and_the_default_is_the_demo() {
    for (name, _) in PRESETS {
        Config::preset(name).unwrap().unwrap();
    }
    let demo = Config::preset("demo").unwrap().unwrap();
    assert_eq!(Config::resolve(None).unwrap(), demo);
    let mut fallback = demo.clone();
    fallback.simulate.spacing = None;
    assert_eq!(fallback, Config::default());
    assert!(Config::preset("nope").is_none());
}

#[test]
fn presets_carry_the_reference_settings() {
    let dcc = Config::preset("dcc").unwrap().unwrap();
    assert_eq!(
        dcc.preprocess.ground,
        crate::stages::preprocess::GroundCut::Height(-0.9)
    );
    assert_eq!(dcc.preprocess, PreprocessConfig::DCC);
    assert_eq!(dcc.train.rot_weight, 50.0);
    assert_eq!(
        dcc.train.regulariser(),
        flashmix_train::regularise::Regulariser::Triplet { margin: 0.05 }
    );
    assert_eq!(dcc.train.reg_weight, 1.0);
    let ox = Config::preset("oxford").unwrap().unwrap();
    assert_eq!(ox.preprocess, PreprocessConfig::OXFORD);
    assert_eq!(ox.train.clip(), None);
    assert_eq!(
        ox.model_config(1024, 32),
        flashmix_core::model::ModelConfig::PAPER
    );
    let vr = Config::preset("vreloc").unwrap().unwrap();
    assert_eq!(vr.buffer.points, 512);
    assert_eq!((vr.buffer.passes, vr.train.passes), (6, 1));
    for name in ["oxford", "dcc", "compact"] {
        let c = Config::preset(name).unwrap().unwrap();
        assert_eq!((c.buffer.passes, c.train.min_steps), (1, 0), "{name}");
    }
    assert_eq!(vr.eval.reloc_m, 0.25);
    assert_eq!(vr.train.batch, 1280);
    assert_eq!(
        vr.train.regulariser,
        flashmix_train::settings::RegulariserKind::BarlowTwins
    );
    assert_eq!((vr.train.reg_weight, vr.train.clusters), (1e-4, 50));
    // vReLoc regresses 5 x t (the exported model divides by 5); Oxford trains on one
    // scan per metre, its test traversal on all.
    assert_eq!(vr.train.translation_factor, 5.0);
    assert_eq!(ox.build_config(true).min_spacing_m, 1.0);
    assert_eq!(ox.build_config(false).min_spacing_m, 0.0);
    for name in ["oxford", "dcc", "compact", "demo"] {
        let c = Config::preset(name).unwrap().unwrap();
        assert_eq!(c.train.translation_factor, 1.0, "{name}");
    }
    // The final learning rate of the reference code: max_lr / 25 / final_div_factor.
    for (name, final_div) in [("oxford", 1e5f32), ("dcc", 100.0), ("vreloc", 100.0)] {
        let t = Config::preset(name).unwrap().unwrap().train;
        let want = t.max_lr / 25.0 / final_div;
        assert!(
            (t.final_lr - want).abs() < 1e-3 * want,
            "{name}: {}",
            t.final_lr
        );
    }
    // The paper's presets regress the pose directly; the demo classifies into regions.
    for name in ["oxford", "dcc", "vreloc", "compact"] {
        assert_eq!(
            Config::preset(name).unwrap().unwrap().model.regions,
            0,
            "{name}"
        );
    }
    assert_eq!(Config::default().model.regions, 512);
    let c = Config::preset("compact").unwrap().unwrap();
    assert_eq!(
        c.model_config(c.buffer.points as u16, 32),
        flashmix_core::model::ModelConfig::COMPACT
    );
}

#[test]
fn every_bad_value_names_its_own_key() {
    let cases = [
        ("[preprocess]\nmin_range = -1.0", "preprocess.min_range"),
        ("[preprocess]\nmax_range = nan", "preprocess.max_range"),
        ("[preprocess]\nvoxel = 0.0", "preprocess.voxel"),
        (
            "[preprocess]\nground = { height = nan }",
            "preprocess.ground",
        ),
        (
            "[preprocess]\nground = { ransac = { threshold = -1.0, iterations = 10 } }",
            "preprocess.ground",
        ),
        ("[buffer]\npoints = 0", "buffer.points"),
        ("[buffer]\npasses = 0", "buffer.passes"),
        ("[buffer]\nstarts = 0", "buffer.starts"),
        ("[buffer]\nstarts = 65", "buffer.starts"),
        ("[buffer]\naugment_yaw_deg = nan", "buffer.augment_yaw_deg"),
        ("[buffer]\naugment_shift_m = -1.0", "buffer.augment_shift_m"),
        ("[buffer]\nmin_spacing_m = nan", "buffer.min_spacing_m"),
        ("[simulate]\nspacing = -1.0", "simulate.spacing"),
        ("[simulate]\ntraversals = 0", "simulate.traversals"),
        ("[model]\nmixer_layers = 5", "model.mixer_layers"),
        ("[model]\ndescriptor = 0", "model.descriptor"),
        ("[model]\npredictor_depth = 9", "model.predictor_depth"),
        ("[model]\npredictor_width = 65535", "model.predictor_width"),
        ("[model]\nregions = 1025", "model.regions"),
        ("[train]\nepochs = 9223372036854775807", "train.epochs"),
        ("[train]\nbatch = 0", "train.batch"),
        ("[train]\nmin_steps = 100000000", "train.min_steps"),
        ("[train]\nmax_lr = 0.0", "train.max_lr"),
        ("[train]\nfinal_lr = -1.0", "train.final_lr"),
        ("[train]\nwarmup = 1.0", "train.warmup"),
        ("[train]\nrot_weight = nan", "train.rot_weight"),
        (
            "[train]\ntranslation_factor = 0.0",
            "train.translation_factor",
        ),
        ("[train]\nclip = -1.0", "train.clip"),
        ("[train]\ndropout = 1.0", "train.dropout"),
        ("[train]\nreg_weight = -1.0", "train.reg_weight"),
        ("[train]\nmargin = nan", "train.margin"),
        ("[train]\noff_diagonal = inf", "train.off_diagonal"),
        ("[train]\ntemperature = 0.0", "train.temperature"),
        ("[train]\nclusters = 0", "train.clusters"),
        ("[train]\nregion_weight = -1.0", "train.region_weight"),
        ("[train]\nregion_smoothing = nan", "train.region_smoothing"),
        (
            "[train]\nprojector_hidden = 1099511627776",
            "train.projector_hidden",
        ),
        ("[train]\nprojector_out = 0", "train.projector_out"),
        ("[train]\npasses = 0", "train.passes"),
        ("[train]\naugment_scale = -1.0", "train.augment_scale"),
        ("[train]\naugment_shift = nan", "train.augment_shift"),
        ("[train]\naugment_jitter = -0.5", "train.augment_jitter"),
        ("[eval]\nreloc_m = nan", "eval.reloc_m"),
        ("[eval]\nreloc_deg = -1.0", "eval.reloc_deg"),
        ("[train]\ncheckpoint_secs = -1.0", "train.checkpoint_secs"),
        ("[refine]\nvoxel = 0.0", "refine.voxel"),
        ("[refine]\nmax_points = 10", "refine.max_points"),
    ];
    for (text, key) in cases {
        match Config::parse(text, "test.toml") {
            Err(ConfigError::Invalid { key: k, origin, .. }) => {
                assert_eq!(k, key, "{text}");
                assert_eq!(origin, "test.toml");
            }
            other => panic!("{text}: expected an error naming {key}, got {other:?}"),
        }
    }
    // Every key checked is covered above.
    let checked = Config::default().checks();
    for (section, c) in checked {
        let k = format!("{section}.{}", c.key);
        assert!(cases.iter().any(|(_, key)| *key == k), "{k} has no test");
    }
}

#[test]
fn round_trips_through_toml() {
    for (name, _) in PRESETS {
        let c = Config::preset(name).unwrap().unwrap();
        assert_eq!(Config::parse(&c.to_toml(), "round trip").unwrap(), c);
    }
}

#[test]
fn typos_and_bad_values_are_errors_naming_the_key() {
    let e = Config::parse("[train]\nepochz = 3\n", "my.toml").unwrap_err();
    let s = e.to_string();
    assert!(s.contains("my.toml") && s.contains("epochz"), "{s}");
    let e = Config::parse("[buffer]\npoints = 0\n", "my.toml").unwrap_err();
    assert!(e.to_string().contains("buffer.points"), "{e}");
    let e = Config::parse("[train]\nepochs = \"many\"\n", "my.toml").unwrap_err();
    assert!(matches!(e, ConfigError::Parse { .. }), "{e}");
    let e = Config::parse("[preprocess]\nground = { slope = 1 }\n", "x").unwrap_err();
    assert!(matches!(e, ConfigError::Parse { .. }), "{e}");
    assert!(matches!(
        Config::resolve(Some("no-such-preset".as_ref())),
        Err(ConfigError::Unknown(_))
    ));
}

#[test]
fn ground_cuts_parse_in_all_forms() {
    use crate::stages::preprocess::GroundCut;
    let g = |s: &str| {
        Config::parse(&format!("[preprocess]\nground = {s}\n"), "x")
            .unwrap()
            .preprocess
            .ground
    };
    assert_eq!(g("\"none\""), GroundCut::None);
    assert_eq!(g("{ height = -1.5 }"), GroundCut::Height(-1.5));
    assert_eq!(
        g("{ ransac = { threshold = 0.2, iterations = 50 } }"),
        GroundCut::Ransac {
            threshold: 0.2,
            iterations: 50
        }
    );
}
