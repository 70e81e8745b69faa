//! Regions of the training positions (LightLoc's classify-then-regress): KMeans of the
//! positions into K clusters, each with an anchor pose (its scans' mean position and
//! orientation) that the exported model carries; the number of regions a recording can
//! support; and the soft targets of the region logits.

use crate::cluster::{d2, kmeans};
use crate::samples::Samples;

/// The anchor of no region: the mean position, no rotation (x, y, z, w, x, y, z).
pub(crate) const NO_ANCHOR: [f64; 7] = [0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0];

/// The region of every scan and the regions' anchor poses: KMeans of the training
/// positions (xy) into `k` clusters; each anchor is its scans' mean position (relative to
/// `mean`) and mean orientation (each quaternion brought to the hemisphere of the sum so
/// far, summed, normalised). An empty cluster's anchor is the mean with no rotation, and it
/// is never a label. No regions for `k = 0`.
pub(crate) fn regions(
    data: &dyn Samples,
    k: usize,
    seed: u64,
    mean: [f64; 3],
) -> (Vec<u32>, Vec<[f64; 7]>) {
    if k == 0 {
        return (Vec::new(), Vec::new());
    }
    let poses: Vec<([f64; 3], [f64; 4])> = (0..data.len()).map(|i| data.pose(i)).collect();
    let xy: Vec<[f64; 2]> = poses.iter().map(|(t, _)| [t[0], t[1]]).collect();
    let labels = kmeans(&xy, k, seed ^ 0x5EED, 100);
    let mut sum = vec![([0.0f64; 3], [0.0f64; 4], 0usize); k];
    for (l, (t, q)) in labels.iter().zip(&poses) {
        let (st, sq, count) = &mut sum[*l as usize];
        (0..3).for_each(|c| st[c] += t[c] - mean[c]);
        let sign = if *count > 0 && (0..4).map(|c| sq[c] * q[c]).sum::<f64>() < 0.0 {
            -1.0
        } else {
            1.0
        };
        (0..4).for_each(|c| sq[c] += sign * q[c]);
        *count += 1;
    }
    let anchors = sum
        .iter()
        .map(|(st, sq, count)| {
            let norm = sq.iter().map(|v| v * v).sum::<f64>().sqrt();
            if *count == 0 || norm == 0.0 {
                return NO_ANCHOR;
            }
            let c = *count as f64;
            let (t, q) = (st.map(|v| v / c), sq.map(|v| v / norm));
            [t[0], t[1], t[2], q[0], q[1], q[2], q[3]]
        })
        .collect();
    (labels, anchors)
}

/// Fewest distinct training positions per region (see [`regions_for`]).
pub const SCANS_PER_REGION: usize = 6;
/// Fewest distinct training positions for a model with regions (see [`regions_for`]).
pub const MIN_REGION_SCANS: usize = 100;

/// The regions a model trained on `data` gets: `requested`, but at most one per
/// [`SCANS_PER_REGION`] distinct training positions (to the centimetre), and none (direct
/// regression) under [`MIN_REGION_SCANS`] positions. A short recording cannot teach a
/// region classifier (on the accuracy protocol's 20-scan real set two regions cost a
/// third of the accuracy), and a region per scan would only memorise the scans.
pub fn regions_for(requested: u16, data: &dyn Samples) -> u16 {
    let distinct: std::collections::HashSet<[i64; 3]> = (0..data.len())
        .map(|i| data.pose(i).0.map(|v| (v * 100.0).round() as i64))
        .collect();
    if distinct.len() < MIN_REGION_SCANS {
        return 0;
    }
    (distinct.len() / SCANS_PER_REGION).min(requested as usize) as u16
}

/// Target distributions of the region logits (see [`crate::settings::TrainConfig::region_smoothing`]).
pub(crate) struct SoftLabels {
    /// Region centres (xy, relative to the mean) and whether any scan belongs to them.
    centres: Vec<([f64; 2], bool)>,
    /// `1 / (2 sigma^2)`, or 0 for one-hot targets.
    inv_two_var: f64,
}

impl SoftLabels {
    pub(crate) fn new(anchors: &[[f64; 7]], labels: &[u32], smoothing: f32) -> SoftLabels {
        let mut used = vec![false; anchors.len()];
        labels.iter().for_each(|&l| used[l as usize] = true);
        let centres: Vec<([f64; 2], bool)> = anchors
            .iter()
            .zip(used)
            .map(|(a, u)| ([a[0], a[1]], u))
            .collect();
        // The typical spacing: the median distance from a used centre to its nearest one.
        let mut nearest: Vec<f64> = centres
            .iter()
            .filter(|c| c.1)
            .map(|(a, _)| {
                centres
                    .iter()
                    .filter(|(b, u)| *u && b != a)
                    .map(|(b, _)| d2(a, b))
                    .fold(f64::INFINITY, f64::min)
                    .sqrt()
            })
            .filter(|d| d.is_finite())
            .collect();
        nearest.sort_by(f64::total_cmp);
        let spacing = nearest.get(nearest.len() / 2).copied().unwrap_or(0.0);
        let sigma = smoothing as f64 * spacing;
        SoftLabels {
            centres,
            inv_two_var: if sigma > 0.0 {
                0.5 / (sigma * sigma)
            } else {
                0.0
            },
        }
    }

    /// The target of a scan of region `label` at `xy` (relative to the mean) into `q`.
    pub(crate) fn fill(&self, label: u32, xy: [f64; 2], q: &mut [f32]) {
        q.fill(0.0);
        if self.inv_two_var == 0.0 {
            q[label as usize] = 1.0;
            return;
        }
        let own = d2(&self.centres[label as usize].0, &xy);
        let mut total = 0.0;
        for (v, (c, used)) in q.iter_mut().zip(&self.centres) {
            if *used {
                let w = (-(d2(c, &xy) - own) * self.inv_two_var).exp();
                *v = w as f32;
                total += w;
            }
        }
        q.iter_mut().for_each(|v| *v /= total as f32);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Scans at `xy` positions, each `copies` times (as a buffer of several passes).
    struct At(Vec<[f64; 2]>, usize);

    impl Samples for At {
        fn len(&self) -> usize {
            self.0.len() * self.1
        }
        fn tokens(&self, _: usize, out: &mut [f32]) {
            out.fill(0.0);
        }
        fn pose(&self, i: usize) -> ([f64; 3], [f64; 4]) {
            let p = self.0[i / self.1];
            ([p[0], p[1], 0.0], [1.0, 0.0, 0.0, 0.0])
        }
    }

    fn line(n: usize, copies: usize) -> At {
        At((0..n).map(|i| [i as f64, 0.0]).collect(), copies)
    }

    #[test]
    fn regions_are_sized_to_the_distinct_positions() {
        // Repeated records of one scan count once.
        assert_eq!(regions_for(512, &line(600, 4)), 100);
        assert_eq!(regions_for(64, &line(600, 1)), 64);
        // Under MIN_REGION_SCANS positions: direct regression.
        assert_eq!(regions_for(512, &line(99, 8)), 0);
        assert_eq!(regions_for(0, &line(600, 1)), 0);
    }

    #[test]
    fn soft_labels_peak_at_the_own_region_and_sum_to_one() {
        let data = line(100, 1);
        let (labels, anchors) = regions(&data, 10, 0, [0.0; 3]);
        assert_eq!(anchors.len(), 10);
        let mut q = vec![0.0f32; 10];
        let one_hot = SoftLabels::new(&anchors, &labels, 0.0);
        one_hot.fill(labels[37], [37.0, 0.0], &mut q);
        assert_eq!(q.iter().sum::<f32>(), 1.0);
        assert_eq!(q[labels[37] as usize], 1.0);
        let soft = SoftLabels::new(&anchors, &labels, 1.0);
        soft.fill(labels[37], [37.0, 0.0], &mut q);
        assert!((q.iter().sum::<f32>() - 1.0).abs() < 1e-5);
        let own = q[labels[37] as usize];
        assert!(q.iter().all(|&v| v <= own) && own < 1.0, "{q:?}");
        // The neighbouring regions share the rest; a far one gets almost nothing.
        let far = (0..10)
            .max_by(|&a, &b| {
                let d = |k: usize| (anchors[k][0] - 37.0).abs();
                d(a).total_cmp(&d(b))
            })
            .unwrap();
        assert!(q[far] < 1e-6, "{q:?}");
    }
}
