//! Several farthest point sampling starts of one scan, as one estimate.
//!
//! FPS from another start point keeps another M of the scan's voxel points, and the
//! regressor answers a little differently for each: mostly a few centimetres to a metre
//! apart, now and then one start places the scan somewhere else altogether. [`combine`]
//! keeps the **medoid** of K answers, the one whose position lies nearest the others
//! (the least sum of distances): a start that went astray moves it not at all, where it
//! would drag a mean along (on the accuracy protocol's town, the mean of 8 starts put 11
//! scans more than 5 m off, the medoid 2, one start 8). How far the answers lie from it
//! is the [`Agreement`]: a scan the regressor knows gives nearly the same pose from any
//! M of its points, one it does not gives poses that scatter. It costs K samplings and
//! forward passes, K^2 / 2 distances, and no memory beyond the K estimates the caller
//! holds.
//!
//! Where the starts lie is the caller's: the host draws them from a seed and the scan's
//! index; a board, which has no index of its own to draw from, spaces them evenly
//! through the scan's points ([`spaced_start`]), the first at point 0 as one start is.

use crate::infer::PoseEstimate;

/// How far apart the estimates of several starts of one scan lie.
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Agreement {
    /// Starts combined.
    pub starts: u16,
    /// RMS distance (metres) of the starts' translations from the medoid's.
    pub spread_m: f32,
    /// RMS angle (radians) of the starts' rotations from the medoid's.
    pub spread_rad: f32,
}

impl Agreement {
    /// How much more the starts' scatter weighs in an uncertainty than the region
    /// head's terms: the scatter of K answers is a small part of the error (most of an
    /// estimate's error is shared by every start), so it is scaled up before the two are
    /// added ([`PoseEstimate::sigma_m`]). Among 1, 2, 4, 8 and 16, 8 gave each of the
    /// accuracy protocol's simulated sets, f32 and int8, a failure AUROC within 0.01 of
    /// its best (`BENCHMARKS.md`, "Several sampling starts").
    pub const WEIGHT: f32 = 8.0;
}

/// The most starts a board's firmware combines: the estimates it holds at once.
pub const MAX: usize = 16;

/// Start `k` of `starts` on a scan of `n` points, spaced evenly through the points'
/// order: `k * n / starts`, so start 0 is point 0 (a board's one start) and every start
/// is a point of the scan. 0 where `starts` or `n` is 0; `k` is taken modulo `starts`.
pub fn spaced_start(k: usize, starts: usize, n: usize) -> usize {
    if starts == 0 || n == 0 {
        return 0;
    }
    let k = k % starts;
    // k * n / starts without overflow: k * (n / starts) <= n, and the remainder's part
    // k * (n % starts) / starts < k.
    k * (n / starts) + (k as u128 * (n % starts) as u128 / starts as u128) as usize
}

/// The medoid of `estimates`, several starts of one scan (see the module docs), with
/// their [`Agreement`]; `None` for none. One estimate comes back as it is, without an
/// agreement. Of starts equally central, the first.
pub fn combine(estimates: &[PoseEstimate]) -> Option<PoseEstimate> {
    let n = estimates.len();
    if n <= 1 {
        return estimates.first().copied();
    }
    let distance = |a: &PoseEstimate, b: &PoseEstimate| {
        let (p, q) = (a.pose.translation, b.pose.translation);
        let d = [p[0] - q[0], p[1] - q[1], p[2] - q[2]];
        libm::sqrtf(d[0] * d[0] + d[1] * d[1] + d[2] * d[2])
    };
    let mut best = (0, f32::INFINITY);
    for (i, a) in estimates.iter().enumerate() {
        // A start without a finite position is never the medoid (unless all are), nor
        // counts in another's sum; it shows in the spread, which it makes NaN.
        if !a.pose.translation.iter().all(|v| v.is_finite()) {
            continue;
        }
        let sum: f32 = estimates
            .iter()
            .map(|b| distance(a, b))
            .filter(|d| d.is_finite())
            .sum();
        if sum < best.1 {
            best = (i, sum);
        }
    }
    let medoid = estimates[best.0];
    let (mut d2, mut a2) = (0f32, 0f32);
    for e in estimates {
        let d = distance(e, &medoid);
        let a = e.pose.rotation.angle_rad(&medoid.pose.rotation);
        d2 += d * d;
        a2 += a * a;
    }
    Some(PoseEstimate {
        agreement: Some(Agreement {
            starts: n.min(u16::MAX as usize) as u16,
            spread_m: libm::sqrtf(d2 / n as f32),
            spread_rad: libm::sqrtf(a2 / n as f32),
        }),
        ..medoid
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::pose::{Pose, Quat};

    fn at(t: [f32; 3], yaw: f32) -> PoseEstimate {
        let h = yaw / 2.0;
        PoseEstimate {
            pose: Pose::new(t, Quat::new(libm::cosf(h), 0.0, 0.0, libm::sinf(h))),
            log_q: [0.0, 0.0, h],
            region: None,
            certainty: None,
            agreement: None,
        }
    }

    #[test]
    fn the_starts_give_their_medoid_and_their_scatter_about_it() {
        assert_eq!(combine(&[]), None);
        let one = at([1.0, 2.0, 3.0], 0.3);
        assert_eq!(combine(&[one]), Some(one), "one start is itself");
        // Three starts on a line, 0, 1 and 3 m: the middle one is the medoid, whole
        // (its rotation and log-quaternion too), and the others lie 1 and 2 m from it.
        let e = combine(&[
            at([0.0; 3], 0.1),
            at([3.0, 0.0, 0.0], 0.3),
            at([1.0, 0.0, 0.0], 0.2),
        ])
        .unwrap();
        assert_eq!(e.pose, at([1.0, 0.0, 0.0], 0.2).pose);
        assert_eq!(e.log_q, [0.0, 0.0, 0.1]);
        let a = e.agreement.unwrap();
        assert_eq!(a.starts, 3);
        assert!(
            (a.spread_m - (5.0f32 / 3.0).sqrt()).abs() < 1e-6,
            "{}",
            a.spread_m
        );
        assert!(
            (a.spread_rad - (0.02f32 / 3.0).sqrt()).abs() < 1e-5,
            "{}",
            a.spread_rad
        );
        // Starts that agree have no spread; of equals, the first wins.
        let same = combine(&[one, one, one]).unwrap().agreement.unwrap();
        assert_eq!((same.spread_m, same.spread_rad), (0.0, 0.0));
        let two = combine(&[at([0.0; 3], 0.1), at([2.0, 0.0, 0.0], 0.3)]).unwrap();
        assert_eq!(two.pose, at([0.0; 3], 0.1).pose);
    }

    #[test]
    fn the_uncertainty_adds_the_head_s_terms_and_the_weighted_scatter() {
        let agreement = Agreement {
            starts: 4,
            spread_m: 0.5,
            spread_rad: 0.01,
        };
        let head = crate::infer::Certainty {
            p_top: 0.5,
            spread_m: 1.0,
            offset_m: 0.5,
            spread_rad: 0.02,
            offset_rad: 0.01,
        };
        let plain = at([0.0; 3], 0.0);
        assert_eq!(
            (plain.sigma_m(), plain.confidence()),
            (None, None),
            "nothing known"
        );
        let starts = PoseEstimate {
            agreement: Some(agreement),
            ..plain
        };
        assert_eq!(starts.sigma_m(), Some(4.0));
        assert!((starts.sigma_rad().unwrap() - 0.08).abs() < 1e-6);
        // 1 / (1 + 4 m + 10 m * 0.08)
        assert!((starts.confidence().unwrap() - 1.0 / 5.8).abs() < 1e-6);
        let both = PoseEstimate {
            certainty: Some(head),
            ..starts
        };
        assert_eq!(both.sigma_m(), Some(5.5));
        assert!((both.sigma_rad().unwrap() - 0.11).abs() < 1e-6);
        let head_only = PoseEstimate {
            certainty: Some(head),
            ..plain
        };
        assert_eq!(head_only.confidence(), Some(head.confidence()));
    }

    #[test]
    fn spaced_starts_cover_the_scan_from_its_first_point() {
        assert_eq!(
            [0, 1, 2, 3].map(|k| spaced_start(k, 4, 2048)),
            [0, 512, 1024, 1536]
        );
        assert_eq!(spaced_start(0, 1, 7), 0, "one start is point 0");
        // Fewer points than starts: every start still a point of the scan.
        assert!((0..8).all(|k| spaced_start(k, 8, 3) < 3));
        assert_eq!(spaced_start(5, 4, 100), spaced_start(1, 4, 100));
        assert_eq!((spaced_start(1, 0, 10), spaced_start(1, 4, 0)), (0, 0));
        // No overflow on the largest scans.
        assert_eq!(spaced_start(1, 2, usize::MAX), usize::MAX / 2);
        assert_eq!(spaced_start(15, 16, usize::MAX), usize::MAX / 16 * 15 + 14);
    }

    #[test]
    fn a_start_gone_astray_does_not_move_the_estimate() {
        let near = [
            at([0.0; 3], 0.0),
            at([0.1, 0.0, 0.0], 0.0),
            at([0.0, 0.1, 0.0], 0.0),
        ];
        let astray = at([500.0, 0.0, 0.0], 3.0);
        let e = combine(&[astray, near[0], near[1], near[2]]).unwrap();
        assert!(near.iter().any(|n| n.pose == e.pose), "{:?}", e.pose);
        // ... but it shows in the spread.
        assert!(e.agreement.unwrap().spread_m > 200.0);
        // A start with no finite pose is never chosen over one with.
        let mut lost = at([0.0; 3], 0.0);
        lost.pose.translation = [f32::NAN; 3];
        let e = combine(&[lost, near[1]]).unwrap();
        assert_eq!(e.pose, near[1].pose);
        assert!(e.agreement.unwrap().spread_m.is_nan());
    }
}
