//! The region head's decoding: which region a scan falls in, and the anchor position the
//! translation rows are offsets from.
//!
//! The anchor position is the mean of the region centres weighted by the softmax of the
//! region logits, not the centre of the top region alone. A scan between two regions has
//! near-tied logits, and a small change of them (int8 rounding, sensor noise) can swap
//! the top region; with the top region's centre the pose would jump by the spacing of the
//! centres, with the weighted mean it moves by little. The trainer computes the same
//! anchor from the network's own logits, so the translation rows learn the offset from it.
//! The rotation anchor stays the top region's orientation: neighbouring regions can hold
//! opposite driving directions, and a mean of those is no rotation.

use crate::pose::Quat;

/// Index of the largest value (the first of equal ones; 0 for an empty slice).
pub fn top(logits: &[f32]) -> usize {
    let mut best = 0;
    for (i, &x) in logits.iter().enumerate() {
        if x > logits[best] {
            best = i;
        }
    }
    best
}

/// The softmax-weighted mean of `centre(k)` over the regions `k` of `logits`, summed in
/// index order (so every target gives the same bits). The weights are
/// `exp(z_k - max z)`; logits that are not finite, or no logits, give the top region's
/// centre (the origin for no logits).
pub fn soft_centre(logits: &[f32], centre: impl Fn(usize) -> [f32; 3]) -> [f32; 3] {
    decode(logits, centre).centre
}

/// What the region logits say of a scan: its top region, the anchor position
/// ([`soft_centre`]), and how sure the head is of it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Decoded {
    /// The top region.
    pub top: usize,
    /// The softmax-weighted centre of the regions.
    pub centre: [f32; 3],
    /// The softmax probability of the top region, in (0, 1].
    pub p_top: f32,
    /// The softmax-weighted root-mean-square distance of the region centres from
    /// `centre`, in the centres' units: how far apart the places the head hesitates
    /// between lie. 0 when one region takes all the weight.
    pub spread: f32,
}

/// [`soft_centre`] with the head's certainty: the top region's probability and the
/// spread of the region centres under the softmax. One pass over the logits; the spread
/// is taken about the top region's centre, so that centres far from the origin lose no
/// precision. Logits that are not finite give the top region with probability 1 and
/// spread 0 only where the weights cannot be summed; the centre is then the top region's.
pub fn decode(logits: &[f32], centre: impl Fn(usize) -> [f32; 3]) -> Decoded {
    if logits.is_empty() {
        return Decoded {
            top: 0,
            centre: [0.0; 3],
            p_top: 1.0,
            spread: 0.0,
        };
    }
    let best = top(logits);
    let max = logits[best];
    let c0 = centre(best);
    let (mut sum, mut acc) = (0.0f32, [0.0f32; 3]);
    let (mut d1, mut d2) = ([0.0f32; 3], 0.0f32);
    for (k, &z) in logits.iter().enumerate() {
        let w = libm::expf(z - max);
        let c = centre(k);
        sum += w;
        (0..3).for_each(|i| acc[i] += w * c[i]);
        let d = [c[0] - c0[0], c[1] - c0[1], c[2] - c0[2]];
        (0..3).for_each(|i| d1[i] += w * d[i]);
        d2 += w * (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]);
    }
    if !(sum.is_finite() && sum >= 1.0 && acc.iter().all(|v| v.is_finite())) {
        return Decoded {
            top: best,
            centre: c0,
            p_top: 1.0,
            spread: 0.0,
        };
    }
    let mean_d = d1.map(|v| v / sum);
    let var = d2 / sum - (mean_d[0] * mean_d[0] + mean_d[1] * mean_d[1] + mean_d[2] * mean_d[2]);
    Decoded {
        top: best,
        centre: acc.map(|v| v / sum),
        p_top: 1.0 / sum,
        spread: libm::sqrtf(var.max(0.0)),
    }
}

/// The softmax-weighted root-mean-square angle (radians) of the regions' orientations
/// `orientation(k)` from the top region's, the rotation anchor: how far apart the
/// orientations of the places the head hesitates between lie. 0 when the top region
/// takes all the weight, and where the weights cannot be summed (as in [`decode`]).
///
/// A second pass over the logits, apart from [`decode`], so that the trainer's anchor
/// (which needs no angles) costs no more than before.
pub fn angular_spread(logits: &[f32], orientation: impl Fn(usize) -> Quat) -> f32 {
    if logits.is_empty() {
        return 0.0;
    }
    let best = top(logits);
    let (max, q0) = (logits[best], orientation(best));
    let (mut sum, mut a2) = (0.0f32, 0.0f32);
    for (k, &z) in logits.iter().enumerate() {
        let w = libm::expf(z - max);
        let a = q0.angle_rad(&orientation(k));
        sum += w;
        a2 += w * a * a;
    }
    if !(sum.is_finite() && sum >= 1.0 && a2.is_finite()) {
        return 0.0;
    }
    libm::sqrtf(a2 / sum)
}

#[cfg(test)]
mod tests {
    use super::*;

    const CENTRES: [[f32; 3]; 3] = [[0.0, 0.0, 0.0], [10.0, 0.0, 0.0], [0.0, 20.0, 2.0]];

    fn at(k: usize) -> [f32; 3] {
        CENTRES[k]
    }

    #[test]
    fn top_takes_the_first_of_equal_values() {
        assert_eq!(top(&[1.0, 3.0, 3.0, -1.0]), 1);
        assert_eq!(top(&[]), 0);
    }

    #[test]
    fn a_dominant_logit_gives_its_centre() {
        let c = soft_centre(&[0.0, 40.0, 0.0], at);
        assert!((c[0] - 10.0).abs() < 1e-6 && c[1].abs() < 1e-6, "{c:?}");
    }

    #[test]
    fn tied_logits_give_the_mean_of_their_centres() {
        let c = soft_centre(&[5.0, 5.0, -80.0], at);
        assert!((c[0] - 5.0).abs() < 1e-5 && c[1].abs() < 1e-5, "{c:?}");
        let c = soft_centre(&[2.0, 2.0, 2.0], at);
        assert!((c[0] - 10.0 / 3.0).abs() < 1e-5 && (c[1] - 20.0 / 3.0).abs() < 1e-5);
        assert!((c[2] - 2.0 / 3.0).abs() < 1e-5);
    }

    #[test]
    fn a_swap_of_near_tied_logits_moves_the_centre_by_little() {
        let a = soft_centre(&[3.0, 3.001, 0.0], at);
        let b = soft_centre(&[3.001, 3.0, 0.0], at);
        assert_ne!(top(&[3.0, 3.001, 0.0]), top(&[3.001, 3.0, 0.0]));
        let d = (0..3).map(|i| (a[i] - b[i]).abs()).fold(0.0f32, f32::max);
        assert!(d < 0.01, "moved {d} m");
    }

    #[test]
    fn logits_that_are_not_finite_give_the_top_centre() {
        assert_eq!(soft_centre(&[0.0, f32::INFINITY, 1.0], at), CENTRES[1]);
        assert_eq!(soft_centre(&[], at), [0.0; 3]);
    }

    #[test]
    fn huge_logits_do_not_overflow() {
        let c = soft_centre(&[1e30, 1e30, -1e30], at);
        assert!((c[0] - 5.0).abs() < 1e-4, "{c:?}");
    }

    #[test]
    fn decode_is_sure_of_one_region_and_spread_between_two() {
        let one = decode(&[0.0, 40.0, 0.0], at);
        assert_eq!(one.top, 1);
        assert!(one.p_top > 0.999 && one.spread < 1e-3, "{one:?}");
        // Two regions 10 apart at equal weight: half each, 5 from their mean.
        let two = decode(&[8.0, 8.0, -80.0], at);
        assert!((two.p_top - 0.5).abs() < 1e-4, "{two:?}");
        assert!((two.spread - 5.0).abs() < 1e-3, "{two:?}");
        assert_eq!(two.centre, soft_centre(&[8.0, 8.0, -80.0], at));
        let bad = decode(&[0.0, f32::NAN, 1.0], at);
        assert_eq!((bad.p_top, bad.spread), (1.0, 0.0));
    }

    /// Region 0 faces along x, region 1 the same turned 90 degrees about z, region 2
    /// the opposite of region 0's quaternion (the same rotation).
    fn facing(k: usize) -> Quat {
        let h = core::f32::consts::FRAC_1_SQRT_2;
        [
            Quat::IDENTITY,
            Quat::new(h, 0.0, 0.0, h),
            Quat::new(-1.0, 0.0, 0.0, 0.0),
        ][k]
    }

    #[test]
    fn the_angular_spread_is_the_rms_angle_from_the_top_orientation() {
        let quarter = core::f32::consts::FRAC_PI_2;
        // Sure of one region: no spread.
        assert!(angular_spread(&[40.0, 0.0, 0.0], facing) < 1e-6);
        // Half on a region turned 90 degrees: sqrt(0.5 * (pi/2)^2).
        let half = angular_spread(&[8.0, 8.0, -80.0], facing);
        assert!(
            (half - quarter * core::f32::consts::FRAC_1_SQRT_2).abs() < 1e-4,
            "{half}"
        );
        // q and -q are one rotation: hesitating between them is no spread.
        assert!(angular_spread(&[8.0, -80.0, 8.0], facing) < 1e-6);
        // Weights that cannot be summed, and no regions, say nothing.
        assert_eq!(angular_spread(&[0.0, f32::NAN, 1.0], facing), 0.0);
        assert_eq!(angular_spread(&[], facing), 0.0);
    }
}
