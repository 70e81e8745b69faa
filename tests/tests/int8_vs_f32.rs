//! Quantised against float: the int8 and f16 paths against the core's f32 path, and the
//! f32 path against an independent f64 implementation, on random models and inputs.
//!
//! Stated bounds: the RMS difference from the f32 path at each stage of the forward pass,
//! relative to that stage's RMS over the calibration scans (its typical size; a single
//! scan's own norm can be near zero after a ReLU, where a relative error means nothing):
//!
//! | path | every stage | head output (the pose) |
//! |---|---|---|
//! | int8, dynamic input scales, any input | 6 % | 12 % |
//! | int8, calibrated input scales, inputs inside the calibrated range | 6 % | 12 % |
//! | f16 weights | 1 % | 1 % |
//! | core f32 vs an independent f64 implementation (relative L2) | 1e-5 | 1e-5 |
//!
//! Over 2000 random models (`INT8_REPORT=1 INT8_CASES=2000 cargo test -p flashmix-tests
//! random_small -- --nocapture`) the int8 means were 0.5-0.7 % per stage and 1.3-1.4 % at
//! the head, the worst cases 3.9 % and 8.4 %; f16's worst 0.4 %.
//! Layers are at least 8 inputs wide and mostly 16 (see `small_config`).

use flashmix_core::infer::Stage;
use flashmix_core::model::{ModelConfig, Precision};
use flashmix_core::{Blob, Regressor};
use flashmix_tests::*;
use proptest::prelude::*;

const INT8_STAGE: f32 = 0.06;
const INT8_HEAD: f32 = 0.12;
const INT8_STATIC_STAGE: f32 = 0.06;
const INT8_STATIC_HEAD: f32 = 0.12;
const F16_BOUND: f32 = 1e-2;
const F32_BOUND: f32 = 1e-5;

struct Models {
    f32: Vec<u8>,
    f16: Vec<u8>,
    /// Int8 with each layer's input scale computed per input row (scales 0).
    int8_dynamic: Vec<u8>,
    /// Int8 with input scales calibrated on `calib`.
    int8_static: Vec<u8>,
    params: Vec<f32>,
    calib: Vec<Vec<f32>>,
    /// RMS of each stage over the calibration scans (f32 path).
    stage_rms: Vec<f32>,
}

fn models(cfg: &ModelConfig, seed: u64) -> Models {
    let params = random_params(cfg, seed);
    let calib: Vec<Vec<f32>> = (0..8)
        .map(|s| random_tokens(cfg, cfg.m(), seed * 100 + s))
        .collect();
    let scales = calibrate(cfg, &params, &calib);
    let f32 = encode(cfg, Precision::F32, &params, &[]);
    let mut stage_rms = Vec::new();
    for c in &calib {
        for (k, (_, v)) in stages(&f32, c).iter().enumerate() {
            let ms = v.iter().map(|x| x * x).sum::<f32>() / v.len() as f32;
            if stage_rms.len() <= k {
                stage_rms.push(0.0);
            }
            stage_rms[k] += ms / calib.len() as f32;
        }
    }
    Models {
        f16: encode(cfg, Precision::F16, &params, &[]),
        int8_dynamic: encode(
            cfg,
            Precision::Int8,
            &params,
            &vec![0.0; cfg.linear_count()],
        ),
        int8_static: encode(cfg, Precision::Int8, &params, &scales),
        f32,
        params,
        calib,
        stage_rms: stage_rms.into_iter().map(f32::sqrt).collect(),
    }
}

fn stages(bytes: &[u8], tokens: &[f32]) -> Vec<(Stage, Vec<f32>)> {
    let b = Blob::new_checked(bytes).unwrap();
    let r = Regressor::new(&b).unwrap();
    let mut scratch = vec![0.0; b.config.forward_scratch_len()];
    let mut rec = StageRecorder::default();
    r.forward(tokens, &mut scratch, &mut rec).unwrap();
    rec.0
}

/// RMS of `a - b`.
fn rms_diff(a: &[f32], b: &[f32]) -> f32 {
    (a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum::<f32>() / b.len() as f32).sqrt()
}

/// Every stage of `bytes` within its bound of the f32 path on `tokens`.
fn within(
    m: &Models,
    bytes: &[u8],
    tokens: &[f32],
    bounds: (f32, f32),
    name: &str,
) -> Result<(), TestCaseError> {
    let f = stages(&m.f32, tokens);
    let q = stages(bytes, tokens);
    prop_assert_eq!(q.len(), f.len());
    for (((st, a), (_, b)), &typical) in q.iter().zip(&f).zip(&m.stage_rms) {
        let bound = if *st == Stage::Head {
            bounds.1
        } else {
            bounds.0
        };
        let e = rms_diff(a, b) / typical;
        if std::env::var_os("INT8_REPORT").is_some() {
            eprintln!("REPORT {name} {} {e}", *st == Stage::Head);
        }
        prop_assert!(e <= bound, "{} {:?}: {} > {}", name, st, e, bound);
    }
    Ok(())
}

fn check(cfg: &ModelConfig, model_seed: u64, input_seed: u64) -> Result<(), TestCaseError> {
    let m = models(cfg, model_seed);
    let tokens = random_tokens(cfg, cfg.m(), input_seed);
    let f = stages(&m.f32, &tokens);
    let (ref_head, ref_pooled) = reference_forward(cfg, &m.params, &tokens);
    let as_f32 = |v: &[f64]| v.iter().map(|&x| x as f32).collect::<Vec<_>>();
    prop_assert!(rel_l2(&f.last().unwrap().1, &as_f32(&ref_head)) < F32_BOUND);
    let pooled_f = &f.iter().find(|s| s.0 == Stage::Pooled).unwrap().1;
    prop_assert!(rel_l2(pooled_f, &as_f32(&ref_pooled)) < F32_BOUND);
    // The pose: the softmax-weighted centre added, and the top region's orientation
    // composed (checked away from near ties, where the top region may differ).
    let (ref_t, ref_q, margin) = reference_pose(cfg, &m.params, &ref_head);
    let b = Blob::new_checked(&m.f32).unwrap();
    let mut scratch = vec![0.0; cfg.forward_scratch_len()];
    let est = Regressor::new(&b)
        .unwrap()
        .forward(&tokens, &mut scratch, &mut ())
        .unwrap();
    let (t, r) = (est.pose.translation, est.pose.rotation);
    for i in 0..3 {
        prop_assert!(
            (t[i] as f64 - ref_t[i]).abs() < 1e-3 * (1.0 + ref_t[i].abs()),
            "translation {i}: {t:?} vs {ref_t:?}"
        );
    }
    prop_assert_eq!(est.region.is_some(), cfg.regions > 0);
    if margin > 1e-3 {
        let dot = r.w as f64 * ref_q[0]
            + r.x as f64 * ref_q[1]
            + r.y as f64 * ref_q[2]
            + r.z as f64 * ref_q[3];
        prop_assert!(dot.abs() > 1.0 - 1e-6, "rotation {r:?} vs {ref_q:?}");
    }

    within(&m, &m.f16, &tokens, (F16_BOUND, F16_BOUND), "f16")?;
    within(
        &m,
        &m.int8_dynamic,
        &tokens,
        (INT8_STAGE, INT8_HEAD),
        "int8-dynamic",
    )?;
    // A static scale holds only inside the range it was calibrated on.
    let seen = &m.calib[(input_seed % m.calib.len() as u64) as usize];
    within(
        &m,
        &m.int8_static,
        seen,
        (INT8_STATIC_STAGE, INT8_STATIC_HEAD),
        "int8-static",
    )
}

proptest! {
    // A fixed seed: the bounds are statistical, and CI must not draw a new sample each run.
    #![proptest_config(ProptestConfig {
        cases: std::env::var("INT8_CASES").ok().and_then(|v| v.parse().ok()).unwrap_or(64),
        rng_seed: proptest::test_runner::RngSeed::Fixed(0xF1A5_4D1C),
        ..ProptestConfig::default()
    })]

    #[test]
    fn random_small_models(cfg_seed in 0u64..10_000, model_seed in 0u64..1000, input_seed in 0u64..1000) {
        check(&small_config(cfg_seed), model_seed, input_seed)?;
    }
}

#[test]
fn compact_preset() {
    for seed in 0..3 {
        check(&ModelConfig::COMPACT, seed, 1000 + seed).unwrap();
    }
}

/// The portable dot products with their sums taken in the other order, counting the
/// multiply-adds they do: another correct kernel, as a board's would be.
#[derive(Debug, Default)]
struct Reversed(std::sync::atomic::AtomicUsize);

impl Reversed {
    fn add(&self, n: usize) {
        self.0.fetch_add(n, std::sync::atomic::Ordering::Relaxed);
    }
}

impl flashmix_core::DotKernel for Reversed {
    fn dots(&self, w: &[i16], x: &[i16], out: &mut [i32]) {
        self.add(out.len() * w.len());
        for (i, o) in out.iter_mut().enumerate() {
            let xr = &x[i * w.len()..(i + 1) * w.len()];
            *o = w
                .iter()
                .zip(xr)
                .rev()
                .map(|(&a, &b)| a as i32 * b as i32)
                .sum();
        }
    }
    fn dots_i8(&self, w: &[u8], x: &[i16], out: &mut [i32]) {
        self.add(out.len() * x.len());
        if x.is_empty() {
            return out.fill(0);
        }
        for (o, wr) in out.iter_mut().zip(w.chunks_exact(x.len())) {
            *o = wr
                .iter()
                .zip(x)
                .rev()
                .map(|(&a, &b)| a as i8 as i32 * b as i32)
                .sum();
        }
    }
}

#[test]
fn a_targets_kernel_gives_the_same_poses_bit_for_bit() {
    use flashmix_core::kernel;
    assert_eq!(kernel::self_test(&Reversed::default()), Ok(()));
    for seed in 0..2 {
        let cfg = ModelConfig::COMPACT;
        let m = models(&cfg, seed);
        let tokens = random_tokens(&cfg, cfg.m(), 50 + seed);
        let mut scratch = vec![0.0; cfg.forward_scratch_len()];
        for bytes in [&m.int8_dynamic, &m.int8_static] {
            let b = Blob::new_checked(bytes).unwrap();
            let r = Regressor::new(&b).unwrap();
            let want = r.forward(&tokens, &mut scratch, &mut ()).unwrap();
            let k = Reversed::default();
            let got = r
                .clone()
                .with_kernel(&k)
                .forward(&tokens, &mut scratch, &mut ())
                .unwrap();
            assert_eq!(got.bits(), want.bits(), "seed {seed}");
            // Every multiply-add of the forward pass was the kernel's.
            assert_eq!(k.0.into_inner(), cfg.multiply_adds(), "seed {seed}");
        }
    }
}

#[test]
fn localize_is_sampling_then_forward() {
    let cfg = ModelConfig {
        points: 16,
        ..small_config(3)
    };
    let m = models(&cfg, 5);
    let b = Blob::new_checked(&m.int8_dynamic).unwrap();
    let r = Regressor::new(&b).unwrap();
    let n = 40;
    let points: Vec<[f32; 3]> = (0..n)
        .map(|i| {
            [
                (i as f32 * 1.7).sin() * 20.0,
                (i as f32 * 0.9).cos() * 15.0,
                i as f32 * 0.1,
            ]
        })
        .collect();
    let desc = random_tokens(&cfg, n, 9);
    let mut scratch = vec![0.0; cfg.scratch_len(n)];
    let est = r
        .localize(&points, &desc, 3, &mut scratch, &mut ())
        .unwrap();

    let mut idx = vec![0u32; cfg.m()];
    let mut md = vec![0.0f32; n];
    flashmix_core::fps::farthest_point_sample(&points, 3, &mut idx, &mut md).unwrap();
    let d = cfg.d();
    let tokens: Vec<f32> = idx
        .iter()
        .flat_map(|&i| desc[i as usize * d..(i as usize + 1) * d].to_vec())
        .collect();
    let mut fwd_scratch = vec![0.0; cfg.forward_scratch_len()];
    assert_eq!(est, r.forward(&tokens, &mut fwd_scratch, &mut ()).unwrap());
    // Sampling done by the caller (the boards' bucketed sampler) gives the same pose.
    let (mut sorted, mut order) = (vec![[0f32; 3]; n], vec![0u64; n]);
    let mut nodes = vec![flashmix_core::fps::Node::default(); flashmix_core::fps::tree_len(n)];
    let mut picks = vec![0u32; cfg.m()];
    let sampler = flashmix_core::fps::BucketScratch {
        points: &mut sorted,
        order: &mut order,
        min_dist: &mut md,
        nodes: &mut nodes,
    };
    flashmix_core::fps::bucketed_sample(&points, 3, &mut picks, sampler).unwrap();
    assert_eq!(picks, idx);
    assert_eq!(
        est,
        r.localize_sampled(&points, &desc, &picks, &mut fwd_scratch, &mut ())
            .unwrap()
    );

    // Fewer points than M: each point once, then draws with replacement; still runs.
    let few = &points[..5];
    let mut scratch = vec![0.0; cfg.scratch_len(5)];
    r.localize(few, &desc[..5 * d], 0, &mut scratch, &mut ())
        .unwrap();
}

#[test]
fn bad_inputs_are_typed_errors() {
    use flashmix_core::InferError;
    let cfg = small_config(11);
    let m = models(&cfg, 1);
    let b = Blob::new_checked(&m.f32).unwrap();
    let r = Regressor::new(&b).unwrap();
    let d = cfg.d();
    let mut scratch = vec![0.0; cfg.scratch_len(10)];
    let pts = vec![[1.0f32, 2.0, 3.0]; 10];
    let desc = vec![0.5f32; 10 * d];
    assert_eq!(
        r.localize(&pts, &desc[1..], 0, &mut scratch, &mut ()),
        Err(InferError::InputLength {
            expected: 10 * d,
            given: 10 * d - 1
        })
    );
    let mut nan_pts = pts.clone();
    nan_pts[4][1] = f32::NAN;
    assert_eq!(
        r.localize(&nan_pts, &desc, 0, &mut scratch, &mut ()),
        Err(InferError::NonFinite { index: 4 })
    );
    assert!(matches!(
        r.localize(&[], &[], 0, &mut scratch, &mut ()),
        Err(InferError::Sampling(flashmix_core::FpsError::Empty))
    ));
    let short = cfg.scratch_len(10) - 1;
    assert!(matches!(
        r.localize(&pts, &desc, 0, &mut scratch[..short], &mut ()),
        Err(InferError::ScratchTooSmall { .. })
    ));
    let mut picks = vec![0u32; cfg.m()];
    picks[1] = 10;
    assert_eq!(
        r.localize_sampled(&pts, &desc, &picks, &mut scratch, &mut ()),
        Err(InferError::SampleOutOfRange {
            index: 10,
            points: 10
        })
    );
    assert_eq!(
        r.localize_sampled(&pts, &desc, &picks[1..], &mut scratch, &mut ()),
        Err(InferError::InputLength {
            expected: cfg.m(),
            given: cfg.m() - 1
        })
    );
    // The scan's own checks come first, as in localize.
    assert_eq!(
        r.localize_sampled(&nan_pts, &desc, &picks, &mut scratch, &mut ()),
        Err(InferError::NonFinite { index: 4 })
    );
    let mut tokens = vec![0.5f32; cfg.m() * d];
    tokens[2] = f32::INFINITY;
    assert_eq!(
        r.forward(&tokens, &mut scratch, &mut ()),
        Err(InferError::NonFinite { index: 0 })
    );
}
