//! The standard normal CDF `Phi` and the `exp` of GELU's derivative, written without
//! branches or calls so that a loop over them vectorises: two polynomials and an `exp`,
//! the right one chosen per value. libm's `erff` and `expf` branch on their argument's
//! range and are calls: 7 to 23 ns and 3 ns a value on the training machine, for the
//! 17 M values of a step's GELUs at M = 1024; these take 2.5 and 1 ns.
//!
//! [`cdf`] is within 1e-7 of `Phi` (about two float32 steps near 1), and within 1.3e-6
//! of it relatively where `Phi > 1e-3`; the libm route `(1 + erff(x / sqrt 2)) / 2` is
//! within 6e-8 and 1.5e-5. The core's exact GELU keeps libm's `erff`, so an exported
//! model's GELUs differ from training's by about that much. The coefficients come from
//! `bench/fit_normal_cdf.py`.

// The fits, lowest power first.
const SPLIT: f32 = 0.75;
const MID: f32 = 2.375;
/// `erf(z) = z P(z^2)` for `|z| < SPLIT`.
const P: [f32; 6] = [
    core::f32::consts::FRAC_2_SQRT_PI,
    -0.376_126_26,
    0.112_834_37,
    -0.026_837_096,
    0.005_118_75,
    -0.000_677_800_8,
];
/// `erfc(t) = exp(Q(t - MID) - t^2)` for `SPLIT <= t < 4`.
const Q: [f32; 11] = [
    -1.511_831_8,
    -0.367_233_7,
    0.060_389_515,
    -0.012_009_98,
    0.002_447_717_1,
    -0.000_482_512_78,
    8.870_716e-5,
    -1.508_930_4e-5,
    2.114_008_3e-6,
    3.875_620_2e-8,
    -8.496_036e-8,
];
/// `exp(r)` for `|r| <= ln(2) / 2`.
const E: [f32; 7] = [
    1.0,
    1.0,
    0.499_999_9,
    0.166_664_2,
    0.041_668_225,
    0.008_374_816,
    0.001_383_684_3,
];

/// Above this `erfc(t) / 2` is below 7.8e-9, under half a float32 step of 1: `Phi`
/// is 1 (or 0 on the negative side).
const TOP: f32 = 4.0;

#[inline(always)]
fn horner<const N: usize>(c: &[f32; N], x: f32) -> f32 {
    let mut r = c[N - 1];
    for k in (0..N - 1).rev() {
        r = r * x + c[k];
    }
    r
}

/// `e^y` for `y <= 0`, within 1.3 float32 steps; below -87 (where `e^y` leaves the
/// normal numbers) it is `e^-87`.
#[inline(always)]
pub fn exp_negative(y: f32) -> f32 {
    let y = y.max(-87.0);
    // Adding 1.5 * 2^23 rounds y / ln 2 to the integer k, which lands in the low bits.
    const SHIFTER: f32 = 12_582_912.0;
    let v = y * core::f32::consts::LOG2_E + SHIFTER;
    let k = v - SHIFTER;
    // y - k ln 2 in two parts: the first has zeros in its low bits, so k times it is
    // exact.
    let r = y - k * 0.693_145_75 - k * 1.428_606_8e-6;
    let k = (v.to_bits() as i32).wrapping_sub(SHIFTER.to_bits() as i32);
    let two_to_k = f32::from_bits(((k + 127) << 23) as u32);
    horner(&E, r) * two_to_k
}

/// `Phi(x)`, the standard normal CDF by which exact GELU scales its input.
#[inline(always)]
pub fn cdf(x: f32) -> f32 {
    let z = x * core::f32::consts::FRAC_1_SQRT_2;
    let t = z.abs().min(TOP);
    let inner = 0.5 + 0.5 * (z * horner(&P, z * z));
    let tail = 0.5 * exp_negative(horner(&Q, t - MID) - t * t);
    let tail = if t < TOP { tail } else { 0.0 };
    let outer = if z < 0.0 { tail } else { 1.0 - tail };
    if t < SPLIT { inner } else { outer }
}

/// `phi(x)`, the standard normal density.
#[inline(always)]
pub fn pdf(x: f32) -> f32 {
    /// `1 / sqrt(2 pi)`.
    const SCALE: f32 = 0.398_942_3;
    exp_negative(-0.5 * x * x) * SCALE
}

/// Defines `fn name(args) body` twice over: compiled for AVX2, which the function runs
/// where the CPU has it, and as it is. A loop over [`cdf`] or [`pdf`] in `body` then
/// vectorises 8 values wide instead of SSE2's 4 (2.5 against 4.7 ns a value for
/// `cdf`). No multiply and add is fused either way (Rust never contracts them), so the
/// values are the same bits on every x86-64 CPU.
macro_rules! wide {
    ($(#[$meta:meta])* $vis:vis fn $name:ident($($arg:ident: $ty:ty),* $(,)?) $body:block) => {
        $(#[$meta])*
        $vis fn $name($($arg: $ty),*) {
            #[cfg(target_arch = "x86_64")]
            if std::arch::is_x86_feature_detected!("avx2") {
                #[target_feature(enable = "avx2")]
                unsafe fn avx2($($arg: $ty),*) $body
                // SAFETY: the CPU has AVX2, the one feature `avx2` is compiled for.
                return unsafe { avx2($($arg),*) };
            }
            $body
        }
    };
}
pub(crate) use wide;

#[cfg(test)]
mod tests {
    use super::*;

    /// `Phi(x)` in float64.
    fn exact(x: f32) -> f64 {
        0.5 * libm::erfc(-(x as f64) / std::f64::consts::SQRT_2)
    }

    /// Every 32nd float32 from 0 to 12 in magnitude, both signs, and the ends.
    fn grid() -> impl Iterator<Item = f32> {
        let top = 12.0f32.to_bits();
        let magnitudes = (0..top).step_by(32).map(f32::from_bits);
        let ends = [f32::MIN_POSITIVE, 1e30, f32::MAX, f32::INFINITY];
        magnitudes.chain(ends).flat_map(|v| [v, -v])
    }

    #[test]
    fn the_cdf_is_within_its_bounds_of_the_exact_one_and_near_libms_route() {
        let (mut worst, mut worst_libm) = (0.0f64, 0.0f64);
        let (mut rel, mut rel_libm) = (0.0f64, 0.0f64);
        for x in grid() {
            let want = exact(x);
            let got = cdf(x) as f64;
            let libm_route = 0.5 * (1.0 + libm::erff(x * core::f32::consts::FRAC_1_SQRT_2));
            let e = (got - want).abs();
            assert!(e <= 1.2e-7, "Phi({x}) = {got}, exact {want}");
            // Where Phi is not small, also relative to it.
            if want > 1e-3 {
                rel = rel.max(e / want);
                rel_libm = rel_libm.max((libm_route as f64 - want).abs() / want);
            }
            worst = worst.max(e);
            worst_libm = worst_libm.max((libm_route as f64 - want).abs());
        }
        // About 1e-7 and 1.3e-6 here, libm's 6e-8 and 1.5e-5: in the tails its
        // `1 + erf` has lost the digits that the tail's own `exp` keeps.
        assert!(
            worst <= 2.0 * worst_libm,
            "{worst} against libm's {worst_libm}"
        );
        assert!(
            rel <= 1.5e-6 && rel < rel_libm,
            "{rel} against libm's {rel_libm}"
        );
        assert_eq!((cdf(f32::INFINITY), cdf(f32::NEG_INFINITY)), (1.0, 0.0));
        assert_eq!(cdf(0.0), 0.5);
    }

    wide! {
        fn cdfs(x: &[f32], out: &mut [f32]) {
            for (o, &v) in out.iter_mut().zip(x) {
                *o = cdf(v);
            }
        }
    }

    #[test]
    fn a_vectorised_loop_gives_the_same_bits_as_one_value_at_a_time() {
        let x: Vec<f32> = grid().step_by(997).collect();
        let mut wide = vec![0.0; x.len()];
        cdfs(&x, &mut wide);
        for (&v, w) in x.iter().zip(&wide) {
            let one = cdf(std::hint::black_box(v));
            assert_eq!(one.to_bits(), w.to_bits(), "Phi({v})");
        }
    }

    #[test]
    fn the_density_is_within_two_float_steps_where_it_is_a_normal_number() {
        for x in grid() {
            // The exponent as the density rounds it: the test is of the exp.
            let y = -0.5 * x * x;
            let want = (y as f64).exp() * 0.398_942_280_401_432_7;
            let got = pdf(x) as f64;
            if want >= f32::MIN_POSITIVE as f64 * 4.0 {
                let step = f32::EPSILON as f64 * want;
                assert!((got - want).abs() <= 2.0 * step, "phi({x}) = {got}, {want}");
            } else {
                // Past e^-87 it stays at the floor, well under any gradient's scale.
                assert!(got <= 1e-37, "phi({x}) = {got}");
            }
        }
    }
}
