//! KMeans on the training positions (xy), which defines the regulariser's positives
//! (same cluster) and negatives (other clusters), as in the reference (K = 1000 outdoor,
//! 50 indoor; xy standardised per axis, k-means++ seeding, at most 300 Lloyd iterations:
//! [`position_clusters`]). The regions of a model with regions cluster metric xy instead
//! ([`crate::region`]): their anchors' spacing is what the soft labels measure.
//! Seeded, deterministic.

use rand::rngs::SmallRng;
use rand::{Rng, SeedableRng};

/// Squared distance of two xy positions.
pub(crate) fn d2(a: &[f64; 2], b: &[f64; 2]) -> f64 {
    (a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)
}

/// The regulariser's clusters of training positions as the reference makes them (its
/// scikit-learn KMeans): each axis standardised to zero mean and unit variance, then
/// k-means++ and at most 300 iterations.
pub fn position_clusters(xy: &[[f64; 2]], k: usize, seed: u64) -> Vec<u32> {
    let n = xy.len().max(1) as f64;
    let mean = [0, 1].map(|a| xy.iter().map(|p| p[a]).sum::<f64>() / n);
    let std = [0, 1].map(|a| {
        let var = xy.iter().map(|p| (p[a] - mean[a]).powi(2)).sum::<f64>() / n;
        // A constant axis (a straight corridor) stays as it is, centred.
        if var > 0.0 { var.sqrt() } else { 1.0 }
    });
    let z: Vec<[f64; 2]> = xy
        .iter()
        .map(|p| [0, 1].map(|a| (p[a] - mean[a]) / std[a]))
        .collect();
    kmeans(&z, k, seed, 300)
}

/// Cluster label of each of `points`, with at most `k` clusters (fewer when there are
/// fewer points).
pub fn kmeans(points: &[[f64; 2]], k: usize, seed: u64, iterations: usize) -> Vec<u32> {
    let n = points.len();
    let k = k.min(n).max(1);
    if n == 0 {
        return Vec::new();
    }
    let mut rng = SmallRng::seed_from_u64(seed);
    let mut centres = vec![points[rng.random_range(0..n)]];
    let mut near: Vec<f64> = points.iter().map(|p| d2(p, &centres[0])).collect();
    while centres.len() < k {
        let total: f64 = near.iter().sum();
        let next = if total > 0.0 {
            let mut r = rng.random::<f64>() * total;
            near.iter()
                .position(|&w| {
                    r -= w;
                    r <= 0.0
                })
                .unwrap_or(n - 1)
        } else {
            rng.random_range(0..n)
        };
        centres.push(points[next]);
        let c = centres[centres.len() - 1];
        near.iter_mut()
            .zip(points)
            .for_each(|(w, p)| *w = w.min(d2(p, &c)));
    }
    let mut labels = vec![0u32; n];
    for _ in 0..iterations.max(1) {
        let mut changed = false;
        for (l, p) in labels.iter_mut().zip(points) {
            let best = (0..k)
                .min_by(|&a, &b| d2(p, &centres[a]).total_cmp(&d2(p, &centres[b])))
                .unwrap_or(0) as u32;
            changed |= best != *l;
            *l = best;
        }
        let mut sum = vec![[0.0f64; 3]; k];
        for (l, p) in labels.iter().zip(points) {
            let s = &mut sum[*l as usize];
            s[0] += p[0];
            s[1] += p[1];
            s[2] += 1.0;
        }
        for (c, s) in centres.iter_mut().zip(&sum) {
            if s[2] > 0.0 {
                *c = [s[0] / s[2], s[1] / s[2]];
            }
        }
        if !changed {
            break;
        }
    }
    labels
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn position_clusters_ignore_each_axis_scale() {
        // Standardised per axis: stretching one axis 50 times (and shifting both) leaves
        // the clusters as they were; metric k-means would cut the long axis only.
        let pts: Vec<[f64; 2]> = (0..200)
            .map(|i| {
                let i = i as f64;
                [(i * 0.37).sin() * 10.0, (i * 0.91).cos() * 10.0]
            })
            .collect();
        let stretched: Vec<[f64; 2]> = pts
            .iter()
            .map(|p| [p[0] * 50.0 + 7.0, p[1] - 3.0])
            .collect();
        let a = position_clusters(&pts, 6, 4);
        assert_eq!(a, position_clusters(&stretched, 6, 4));
        assert_ne!(a, kmeans(&stretched, 6, 4, 300));
        assert!(position_clusters(&[], 3, 1).is_empty());
        assert_eq!(position_clusters(&[[1.0, 2.0]; 5], 3, 1), vec![0; 5]);
    }

    #[test]
    fn separates_blobs_and_is_deterministic() {
        let mut pts = Vec::new();
        for (cx, cy) in [(0.0, 0.0), (100.0, 0.0), (0.0, 100.0)] {
            for i in 0..20 {
                let a = i as f64 * 0.7;
                pts.push([cx + a.cos(), cy + a.sin()]);
            }
        }
        let l = kmeans(&pts, 3, 1, 50);
        assert_eq!(l, kmeans(&pts, 3, 1, 50));
        for blob in l.chunks(20) {
            assert!(blob.iter().all(|&x| x == blob[0]));
        }
        assert!(l[0] != l[20] && l[20] != l[40] && l[0] != l[40]);
        assert_eq!(kmeans(&pts, 500, 1, 10).len(), 60);
        assert!(kmeans(&[], 3, 1, 10).is_empty());
    }
}
