//! How far each pose can be trusted: a confidence in [0, 1] for ranking, a position
//! uncertainty in metres, and a covariance in the layout robot stacks fuse
//! (ROS's `PoseWithCovariance`).

use crate::stages::refine::{Outcome, Refinement};
use flashmix_core::infer::PoseEstimate;
use nalgebra::Matrix6;
use std::path::{Path, PathBuf};

/// How far an estimate can be trusted.
///
/// - A refined pose (refinement kept the registration): its covariance is the
///   registration's ([`Refinement::covariance`]), `sigma_m` the square root of the mean
///   of its three position variances, and its confidence `0.5 + 0.5 * fitness / (1 +
///   sigma_m / SIGMA_SCALE_M)`, above every pose refinement did not keep: the
///   registration's share of scan points on stored points tells a registration that
///   locked on from one that did not, and among those that did, the smaller
///   covariance is the better pose ([`SIGMA_SCALE_M`]). Without a covariance (no more
///   pairs than unknowns) `sigma_m` is unknown and the confidence 0.5, as if it were
///   infinite.
/// - A regressed pose: `1 / (1 + sigma_m + 10 m * sigma_rad)`
///   ([`PoseEstimate::confidence`]), halved where refinement ran and did not keep a
///   registration. `sigma_m` is the region head's ([`flashmix_core::Certainty`]: the
///   spread of the places the head hesitates between plus the regressed offset, metres)
///   plus 8 times the scatter of the sampling starts' answers where the pose is the
///   medoid of several ([`flashmix_core::Agreement`]); `sigma_rad` is built the same
///   way for the rotation (radians). Its covariance is diagonal: `sigma_m^2` for each
///   position axis and `sigma_rad^2` for each rotation axis. Neither is a calibrated
///   variance; both rank.
/// - A pose of one start by a model without regions, not refined, gives NaN for all
///   (0 for the confidence where refinement ran and kept nothing): it has nothing to
///   say.
///
/// `BENCHMARKS.md` has how well each ranks the errors (the accuracy protocol's
/// `confidence_auroc` and `sigma_auroc`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Confidence {
    /// In [0, 1]; higher is surer; NaN where unknown.
    pub value: f64,
    /// Position uncertainty (metres): the square root of the mean of the covariance's
    /// three position variances; NaN where unknown.
    pub sigma_m: f64,
    /// Position x, y, z (m, world frame) then rotation about the world's x, y, z axes
    /// (rad), as ROS's `PoseWithCovariance` orders them; NaN where unknown.
    pub covariance: Matrix6<f64>,
}

impl Confidence {
    /// The confidence of `regressed`, after `refinement` where it ran.
    pub fn of(regressed: &PoseEstimate, refinement: Option<&Refinement>) -> Confidence {
        let known = |v: Option<f32>| v.map_or(f64::NAN, f64::from);
        let (c, sigma, sigma_rad) = (
            known(regressed.confidence()),
            known(regressed.sigma_m()),
            known(regressed.sigma_rad()),
        );
        match refinement {
            None => Confidence::regressed(c, sigma, sigma_rad),
            Some(r) if r.outcome == Outcome::Refined => Confidence::refined(r),
            Some(_) => {
                let halved = if c.is_finite() { 0.5 * c } else { 0.0 };
                Confidence::regressed(halved, sigma, sigma_rad)
            }
        }
    }

    /// A kept registration's.
    fn refined(r: &Refinement) -> Confidence {
        let covariance = r.covariance.unwrap_or(Matrix6::from_element(f64::NAN));
        let sigma_m = (covariance.fixed_view::<3, 3>(0, 0).trace() / 3.0).sqrt();
        let tightness = if sigma_m.is_finite() {
            1.0 / (1.0 + sigma_m / SIGMA_SCALE_M)
        } else {
            0.0
        };
        Confidence {
            value: 0.5 + 0.5 * r.fitness.clamp(0.0, 1.0) * tightness,
            sigma_m,
            covariance,
        }
    }

    /// A regressed pose's: `value`, `sigma_m` on the position's diagonal and `sigma_rad`
    /// on the rotation's; zeros off the diagonal, NaN where unknown.
    fn regressed(value: f64, sigma_m: f64, sigma_rad: f64) -> Confidence {
        let sigma = |k: usize| if k < 3 { sigma_m } else { sigma_rad };
        let covariance = Matrix6::from_fn(|i, j| {
            let (a, b) = (sigma(i), sigma(j));
            if !(a.is_finite() && b.is_finite()) {
                f64::NAN
            } else if i == j {
                a * a
            } else {
                0.0
            }
        });
        Confidence {
            value,
            sigma_m,
            covariance,
        }
    }

    /// Rotation uncertainty (radians): the square root of the mean of the covariance's
    /// three rotation variances; NaN where unknown.
    pub fn sigma_rad(&self) -> f64 {
        (self.covariance.fixed_view::<3, 3>(3, 3).trace() / 3.0).sqrt()
    }

    /// The confidence of each of `regressed`, after the refinement of the same index in
    /// `refined` where refinement ran.
    pub fn all(regressed: &[PoseEstimate], refined: Option<&[Refinement]>) -> Vec<Confidence> {
        regressed
            .iter()
            .enumerate()
            .map(|(i, e)| Confidence::of(e, refined.and_then(|r| r.get(i))))
            .collect()
    }

    /// `confidence sigma_m` and the covariance's 36 values row by row, as the pose lines'
    /// extra columns ([`COLUMNS`] of them; `nan` where unknown).
    pub fn columns(&self) -> String {
        let words = [(self.value, 4), (self.sigma_m, 4)]
            .into_iter()
            .map(|(v, digits)| word(v, |v| format!("{v:.digits$}")))
            .chain((0..36).map(|k| {
                // Row-major, as `PoseWithCovariance` stores it.
                word(self.covariance[(k / 6, k % 6)], |v| format!("{v:.3e}"))
            }));
        words.collect::<Vec<_>>().join(" ")
    }
}

/// The position uncertainty (metres) at which a kept registration's confidence is half
/// what its fitness alone would give. Chosen on the accuracy protocol's sets among 3 mm,
/// 1 cm, 3 cm, 10 cm and 30 cm (`BENCHMARKS.md`). The registrations' own `sigma_m` have
/// medians of 3-4 mm on the simulated sets, 13 mm on hilti-30 and 5 cm on nuscenes-39:
/// at 1 cm the covariance orders the good poses, while the fitness still marks the
/// registrations that did not lock on.
pub const SIGMA_SCALE_M: f64 = 0.01;

/// Columns [`Confidence::columns`] writes.
pub const COLUMNS: usize = 2 + 36;

/// `v` formatted, or `nan`.
fn word(v: f64, format: impl Fn(f64) -> String) -> String {
    if v.is_finite() {
        format(v)
    } else {
        "nan".to_string()
    }
}

/// The file beside a pose file `out` that holds each pose's confidence: `out` with the
/// extension `confidence` (`poses.tum` -> `poses.confidence`), one line per pose,
/// `timestamp` and [`Confidence::columns`]. The pose file itself stays plain TUM or
/// KITTI, which evo and other tools read.
pub fn confidence_path(out: &Path) -> PathBuf {
    out.with_extension("confidence")
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Isometry3;

    fn words(c: &Confidence) -> Vec<String> {
        c.columns().split(' ').map(str::to_string).collect()
    }

    #[test]
    fn a_regressed_pose_has_a_diagonal_covariance_of_its_two_sigmas() {
        let c = Confidence::regressed(0.4, 1.5, 0.1);
        let w = words(&c);
        assert_eq!(w.len(), COLUMNS);
        assert_eq!(&w[..2], ["0.4000", "1.5000"]);
        // Row 0: x's variance, zeros beside it.
        assert_eq!(
            &w[2..8],
            [
                "2.250e0", "0.000e0", "0.000e0", "0.000e0", "0.000e0", "0.000e0"
            ]
        );
        assert_eq!(w[2 + 7], "2.250e0", "y's variance");
        assert_eq!(w[2 + 21], "1.000e-2", "the variance about x");
        assert_eq!(w[2 + 35], "1.000e-2", "the variance about z");
        assert!((c.sigma_rad() - 0.1).abs() < 1e-12);
        // A rotation of which nothing is known leaves its rows and columns NaN, the
        // position's block not: the matrix stays symmetric.
        let w = words(&Confidence::regressed(0.4, 1.5, f64::NAN));
        assert_eq!(
            &w[2..8],
            ["2.250e0", "0.000e0", "0.000e0", "nan", "nan", "nan"]
        );
        assert!(w[2 + 18..].iter().all(|w| w == "nan"), "rotation rows");
        let none = Confidence::regressed(f64::NAN, f64::NAN, f64::NAN);
        assert!(words(&none).iter().all(|w| w == "nan"));
    }

    #[test]
    fn a_refined_pose_writes_the_registrations_covariance_row_by_row() {
        // Variances 4, 9, 16 mm^2 and one correlation of x with the turn about z.
        let mut cov =
            Matrix6::from_diagonal(&nalgebra::Vector6::new(4e-6, 9e-6, 16e-6, 1e-8, 1e-8, 1e-8));
        cov[(0, 5)] = 3e-9;
        cov[(5, 0)] = 3e-9;
        let r = Refinement {
            pose: Isometry3::identity(),
            outcome: Outcome::Refined,
            fitness_prior: 0.5,
            fitness: 0.8,
            iterations: 5,
            covariance: Some(cov),
        };
        let c = Confidence::refined(&r);
        let sigma = (29e-6f64 / 3.0).sqrt();
        assert!((c.sigma_m - sigma).abs() < 1e-12);
        let value = 0.5 + 0.5 * 0.8 / (1.0 + sigma / SIGMA_SCALE_M);
        assert!((c.value - value).abs() < 1e-12);
        assert!((c.sigma_rad() - 1e-4).abs() < 1e-12);
        let w = words(&c);
        assert_eq!(w.len(), COLUMNS);
        assert_eq!((w[2].as_str(), w[2 + 5].as_str()), ("4.000e-6", "3.000e-9"));
        assert_eq!(w[2 + 30], "3.000e-9", "row 5, column 0");
        let unknown = Confidence::refined(&Refinement {
            covariance: None,
            ..r
        });
        assert!(unknown.sigma_m.is_nan() && unknown.value == 0.5);
    }

    #[test]
    fn a_refined_pose_is_surer_the_smaller_its_covariance_and_the_more_it_fits() {
        let at = |fitness: f64, variance: f64| {
            Confidence::refined(&Refinement {
                pose: Isometry3::identity(),
                outcome: Outcome::Refined,
                fitness_prior: 0.5,
                fitness,
                iterations: 5,
                covariance: Some(Matrix6::identity() * variance),
            })
            .value
        };
        let (tight, loose, corridor) = (at(0.9, 1e-6), at(0.9, 1e-4), at(0.9, 4.0));
        assert!(1.0 > tight && tight > loose && loose > corridor && corridor > 0.5);
        assert!(at(0.3, 1e-6) < tight, "a registration that fits less");
    }
}
