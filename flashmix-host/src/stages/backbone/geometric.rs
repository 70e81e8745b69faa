//! The default backbone: hand-made neighbourhood statistics, no weights, runs anywhere.
//!
//! For each point, three neighbourhoods (its `k` nearest neighbours for each `k` of
//! [`GeometricConfig::scales`], from one neighbour query, see [`Knn`]) give eight features each:
//!
//! | feature | carries |
//! |---|---|
//! | linearity `(l1 - l2) / l1`, planarity `(l2 - l3) / l1`, scattering `l3 / l1` (covariance eigenvalues) | local shape (rotation-invariant) |
//! | verticality `1 - abs(n_z)` | tilt of the surface (invariant to yaw) |
//! | normal `n_x`, `n_y`, oriented towards the sensor | **orientation**: rotate with the sensor's yaw |
//! | height spread `max z - min z` of the neighbourhood | local height (yaw-invariant) |
//! | density `ln(distance to the k-th neighbour)` | local density, distance (invariant) |
//!
//! and eight about the point itself: x, y, z, range, `sin` and `cos` of the azimuth,
//! elevation, and height above the scan's ground level (its 5th-percentile z). x, y, the
//! azimuth and the normals change with the sensor's orientation, range and height with its
//! position: pose regression needs these, since purely rotation-invariant features (FPFH
//! alone) cannot give yaw. d = 3 x 8 + 8 = 32.

use super::Backbone;
use super::knn::Knn;
use crate::io::checksum::hash64;
use nalgebra::{Matrix3, SymmetricEigen, Vector3};
use rayon::prelude::*;

/// Features per neighbourhood scale.
pub const PER_SCALE: usize = 8;
/// Features of the point itself.
pub const OWN: usize = 8;

/// Settings of the geometric backbone.
#[derive(Clone, Debug, PartialEq)]
pub struct GeometricConfig {
    /// Neighbourhood sizes (nearest neighbours, the point included), ascending.
    pub scales: Vec<usize>,
}

impl Default for GeometricConfig {
    fn default() -> Self {
        GeometricConfig {
            scales: vec![8, 16, 32],
        }
    }
}

/// The geometric backbone.
#[derive(Clone, Debug)]
pub struct Geometric {
    cfg: GeometricConfig,
    hash: u64,
}

impl Geometric {
    /// A backbone with `cfg` (scales ascending, each at least 3).
    pub fn new(mut cfg: GeometricConfig) -> Self {
        cfg.scales.sort_unstable();
        cfg.scales.iter_mut().for_each(|k| *k = (*k).max(3));
        let mut key = b"geometric/v1".to_vec();
        for k in &cfg.scales {
            key.extend_from_slice(&(*k as u64).to_le_bytes());
        }
        Geometric {
            hash: hash64(&key),
            cfg,
        }
    }
}

impl Default for Geometric {
    fn default() -> Self {
        Geometric::new(GeometricConfig::default())
    }
}

/// Eight features of one neighbourhood (`nb` points around `p`).
fn scale_features(nb: &[[f32; 3]], p: [f32; 3], kth_dist2: f32, out: &mut [f32]) {
    let n = nb.len() as f32;
    let mut mean = Vector3::zeros();
    for q in nb {
        mean += Vector3::new(q[0], q[1], q[2]);
    }
    mean /= n;
    let mut cov = Matrix3::zeros();
    let (mut zmin, mut zmax) = (f32::INFINITY, f32::NEG_INFINITY);
    for q in nb {
        let d = Vector3::new(q[0], q[1], q[2]) - mean;
        cov += d * d.transpose();
        zmin = zmin.min(q[2]);
        zmax = zmax.max(q[2]);
    }
    cov /= n;
    let eig = SymmetricEigen::new(cov);
    // Sort eigenvalues descending, keeping the smallest one's vector as the normal.
    let mut idx = [0usize, 1, 2];
    idx.sort_by(|&a, &b| eig.eigenvalues[b].total_cmp(&eig.eigenvalues[a]));
    let l = idx.map(|i| eig.eigenvalues[i].max(0.0));
    let mut normal = eig.eigenvectors.column(idx[2]).into_owned();
    if normal.dot(&Vector3::new(-p[0], -p[1], -p[2])) < 0.0 {
        normal = -normal;
    }
    let l1 = l[0].max(1e-9);
    out[0] = (l[0] - l[1]) / l1;
    out[1] = (l[1] - l[2]) / l1;
    out[2] = l[2] / l1;
    out[3] = 1.0 - normal.z.abs();
    out[4] = normal.x;
    out[5] = normal.y;
    out[6] = zmax - zmin;
    out[7] = (kth_dist2.sqrt() + 1e-3).ln();
}

impl Backbone for Geometric {
    fn id(&self) -> &str {
        "geometric"
    }

    fn config_hash(&self) -> u64 {
        self.hash
    }

    fn channels(&self) -> usize {
        self.cfg.scales.len() * PER_SCALE + OWN
    }

    fn describe(&self, points: &[[f32; 3]], queries: &[u32], out: &mut [f32]) {
        let d = self.channels();
        if points.is_empty() {
            out.iter_mut().for_each(|v| *v = 0.0);
            return;
        }
        let knn = Knn::new(points);
        let ground = ground_level(points);
        out.par_chunks_mut(d).zip(queries.par_iter()).for_each_init(
            || (Vec::new(), Vec::new()),
            |(found, nb), (row, &q)| {
                let p = points[q as usize];
                knn.nearest(&p, self.largest_scale(), found);
                self.describe_point(points, p, found, ground, nb, row);
            },
        );
    }
}

impl Geometric {
    /// The largest neighbourhood: the neighbours [`Geometric::describe_point`] takes.
    pub fn largest_scale(&self) -> usize {
        *self.cfg.scales.last().unwrap_or(&8)
    }

    /// The descriptor of `p` into `row` (`channels()` long), from its
    /// [`Geometric::largest_scale`] nearest neighbours in `points` (`found`, nearest
    /// first, as [`Knn::nearest`] gives them) and the scan's [`ground_level`]; `nb` is
    /// scratch.
    pub fn describe_point(
        &self,
        points: &[[f32; 3]],
        p: [f32; 3],
        found: &[(u32, f32)],
        ground: f32,
        nb: &mut Vec<[f32; 3]>,
        row: &mut [f32],
    ) {
        nb.clear();
        nb.extend(found.iter().map(|&(i, _)| points[i as usize]));
        for (s, &k) in self.cfg.scales.iter().enumerate() {
            let k = k.min(nb.len());
            let kth = found.get(k.saturating_sub(1)).map_or(0.0, |r| r.1);
            scale_features(
                &nb[..k],
                p,
                kth,
                &mut row[s * PER_SCALE..(s + 1) * PER_SCALE],
            );
        }
        let own = &mut row[self.cfg.scales.len() * PER_SCALE..];
        let range = (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt();
        let az = p[1].atan2(p[0]);
        own.copy_from_slice(&[
            p[0],
            p[1],
            p[2],
            range,
            az.sin(),
            az.cos(),
            (p[2] / range.max(1e-6)).asin(),
            p[2] - ground,
        ]);
    }
}

/// The scan's ground level: the 5th percentile of its points' z (0 for no points).
pub fn ground_level(points: &[[f32; 3]]) -> f32 {
    if points.is_empty() {
        return 0.0;
    }
    let mut zs: Vec<f32> = points.iter().map(|p| p[2]).collect();
    let i5 = zs.len() / 20;
    *zs.select_nth_unstable_by(i5, f32::total_cmp).1
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_wall_is_planar_a_pole_is_linear() {
        let mut pts = Vec::new();
        for i in 0..30 {
            for j in 0..30 {
                pts.push([10.0, i as f32 * 0.2 - 3.0, j as f32 * 0.2]); // wall facing the sensor
            }
        }
        for k in 0..40 {
            pts.push([0.0, 20.0, k as f32 * 0.15]); // pole
        }
        let bb = Geometric::default();
        assert_eq!(bb.channels(), 32);
        let q = [465u32, 900 + 20];
        let mut out = vec![0.0; 2 * 32];
        bb.describe(&pts, &q, &mut out);
        // The largest scale (k = 32): grid neighbourhoods of 8 are lopsided.
        let (wall, pole) = (&out[16..32], &out[48..]);
        assert!(
            wall[1] > 0.8 && wall[2] < 1e-3,
            "planarity {}, scattering {}",
            wall[1],
            wall[2]
        );
        assert!(
            wall[4] < -0.99,
            "normal points back at the sensor: {}",
            wall[4]
        );
        assert!(wall[3] > 0.99, "a wall is vertical");
        assert!(pole[0] > 0.9, "linearity {}", pole[0]);
        let (wall, pole) = (&out[..32], &out[32..]);
        assert!((wall[24] - 10.0).abs() < 1e-6 && (pole[25] - 20.0).abs() < 1e-6);
    }

    #[test]
    fn descriptors_depend_on_the_neighbourhood_not_on_other_queries() {
        let pts: Vec<[f32; 3]> = (0..500)
            .map(|i| {
                [
                    (i as f32 * 0.37).sin() * 20.0,
                    (i as f32 * 0.11).cos() * 20.0,
                    (i % 7) as f32 * 0.3,
                ]
            })
            .collect();
        let bb = Geometric::default();
        let mut all = vec![0.0; 500 * 32];
        let every: Vec<u32> = (0..500).collect();
        bb.describe(&pts, &every, &mut all);
        let mut one = vec![0.0; 32];
        bb.describe(&pts, &[123], &mut one);
        assert_eq!(&all[123 * 32..124 * 32], &one[..]);
        assert!(all.iter().all(|v| v.is_finite()));
    }

    #[test]
    fn the_config_is_in_the_hash() {
        let a = Geometric::default();
        let b = Geometric::new(GeometricConfig {
            scales: vec![8, 16, 24],
        });
        assert_ne!(a.config_hash(), b.config_hash());
        assert_eq!(a.config_hash(), Geometric::default().config_hash());
    }
}
