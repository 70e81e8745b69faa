//! The points refinement registers against: every training record's sampled points in
//! the world frame, one per voxel, each with the normal of the surface around it.
//!
//! The buffer already holds what this needs: M sampled points per record and the
//! record's pose. Records of nearby scans (and a scan's extra passes, which sample from
//! other starts) cover each other's gaps, so their union is far denser than one scan's M
//! points. Normals come from the principal axes of the 10 nearest stored points; a point
//! whose neighbourhood is not a surface (fewer than three neighbours within
//! [`NORMAL_RADIUS_M`], or no clear thinnest axis) gets a zero normal and never pulls a
//! registration.

use super::RefineError;
use crate::stages::buffer::Buffer;
use flashmix_core::blob::InputSource;
use flashmix_train::settings::Check;
use kiddo::{ImmutableKdTree, SquaredEuclidean};
use nalgebra::{Matrix3, Point3, SymmetricEigen, Vector3};
use rayon::prelude::*;
use std::collections::HashSet;
use std::num::NonZero;

/// Neighbours a normal is fitted to.
pub const NORMAL_NEIGHBOURS: usize = 10;
/// Neighbours farther than this (metres) do not shape a normal: the training scans'
/// sampled points lie about a metre apart where few scans saw a surface.
pub const NORMAL_RADIUS_M: f32 = 1.0;

/// How the stored points are thinned: the `[refine]` section, which `export` reads when
/// it writes the refine file beside the model.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MapSettings {
    /// Voxel edge (metres): one stored point per voxel.
    pub voxel: f32,
    /// At most this many points: the voxel grows (by a quarter at a time) until the
    /// points fit.
    pub max_points: usize,
}

impl Default for MapSettings {
    fn default() -> Self {
        MapSettings {
            voxel: 0.1,
            max_points: 1_000_000,
        }
    }
}

impl MapSettings {
    /// Every key's range check.
    pub fn checks(&self) -> Vec<Check> {
        vec![
            Check::new(
                "voxel",
                self.voxel,
                self.voxel.is_finite() && (0.01..=10.0).contains(&self.voxel),
                "must be 0.01..=10 (metres)",
            ),
            Check::within("max_points", self.max_points, 1_000..=100_000_000),
        ]
    }
}

/// The stored points, their normals, and where the training scans were taken.
#[derive(Clone, Debug, PartialEq)]
pub struct RefineMap {
    /// The voxel edge the points were thinned at (metres; the configured one, or larger
    /// where the cap asked for it).
    pub voxel: f32,
    /// What made the training buffer's descriptors (the model's inputs).
    pub source: InputSource,
    /// Checksums of the model blobs this file was written for.
    pub models: Vec<u32>,
    /// Points, world frame.
    pub points: Vec<[f32; 3]>,
    /// Unit surface normals (zero where a point has no surface), one per point.
    pub normals: Vec<[f32; 3]>,
    /// Sensor positions of the training records, world frame.
    pub positions: Vec<[f64; 3]>,
}

impl RefineMap {
    /// The stored points of every record of `buf`, thinned as `settings` says, for the
    /// model blobs with checksums `models`.
    pub fn from_buffer(
        buf: &Buffer,
        settings: &MapSettings,
        source: InputSource,
        models: Vec<u32>,
    ) -> Result<RefineMap, RefineError> {
        let damaged = |e: crate::stages::buffer::BufferError| RefineError::Damaged {
            path: buf.path().to_path_buf(),
            what: e.to_string(),
        };
        let mut world = Vec::with_capacity(buf.len() * buf.footer().points as usize);
        let mut positions = Vec::with_capacity(buf.len());
        for i in 0..buf.len() {
            let r = buf.record(i).map_err(damaged)?;
            let t = r.pose.translation.vector;
            positions.push([t.x, t.y, t.z]);
            world.extend(r.xyz.iter().map(|p| {
                let w = r.pose * Point3::new(p[0] as f64, p[1] as f64, p[2] as f64);
                [w.x, w.y, w.z]
            }));
        }
        if world.is_empty() {
            return Err(RefineError::Empty {
                path: buf.path().to_path_buf(),
            });
        }
        Ok(RefineMap::from_world(
            &world, positions, settings, source, models,
        ))
    }

    /// The stored points of `world` (world frame), thinned as `settings` says, with
    /// their normals; `positions` are the sensor positions they were seen from.
    pub fn from_world(
        world: &[[f64; 3]],
        positions: Vec<[f64; 3]>,
        settings: &MapSettings,
        source: InputSource,
        models: Vec<u32>,
    ) -> RefineMap {
        let (points, voxel) = thin(world, settings);
        let normals = normals(&points);
        RefineMap {
            voxel,
            source,
            models,
            points,
            normals,
            positions,
        }
    }
}

/// One point per voxel (the first, in record order), the voxel grown until at most
/// `settings.max_points` remain; the points and the voxel used.
fn thin(world: &[[f64; 3]], settings: &MapSettings) -> (Vec<[f32; 3]>, f32) {
    let mut voxel = settings.voxel.max(1e-3);
    loop {
        let mut seen = HashSet::with_capacity(world.len() / 4);
        let kept: Vec<[f32; 3]> = world
            .iter()
            .filter(|p| {
                let key = p.map(|v| (v / voxel as f64).floor() as i64);
                seen.insert(key)
            })
            .map(|p| p.map(|v| v as f32))
            .collect();
        if kept.len() <= settings.max_points.max(1) {
            return (kept, voxel);
        }
        voxel *= 1.25;
    }
}

/// The unit normal of each point's neighbourhood, or zero where it has none.
fn normals(points: &[[f32; 3]]) -> Vec<[f32; 3]> {
    let Ok(tree) = ImmutableKdTree::<f32, 3>::new_from_slice(points) else {
        return vec![[0.0; 3]; points.len()];
    };
    let k = NonZero::new(NORMAL_NEIGHBOURS.min(points.len())).unwrap_or(NonZero::<usize>::MIN);
    let radius2 = NORMAL_RADIUS_M.powi(2);
    points
        .par_iter()
        .map(|p| {
            let near: Vec<Vector3<f64>> = tree
                .query(p)
                .nearest_n::<SquaredEuclidean<f32>>(k)
                .execute()
                .iter()
                .filter(|r| r.distance <= radius2)
                .map(|r| {
                    let q = points[r.item as usize];
                    Vector3::new(q[0] as f64, q[1] as f64, q[2] as f64)
                })
                .collect();
            surface_normal(&near).map_or([0.0; 3], |n| n.map(|v| v as f32).into())
        })
        .collect()
}

/// The thinnest principal axis of `near`, if it is clearly thinner than the next one.
pub fn surface_normal(near: &[Vector3<f64>]) -> Option<Vector3<f64>> {
    if near.len() < 3 {
        return None;
    }
    let c = near.iter().sum::<Vector3<f64>>() / near.len() as f64;
    let cov = near
        .iter()
        .fold(Matrix3::zeros(), |a, q| a + (q - c) * (q - c).transpose());
    let e = SymmetricEigen::new(cov);
    let mut order = [0, 1, 2];
    order.sort_by(|&a, &b| e.eigenvalues[a].total_cmp(&e.eigenvalues[b]));
    let [thin, mid, big] = order.map(|k| e.eigenvalues[k]);
    if !mid.is_finite() || mid <= 1e-6 * big || thin > 0.5 * mid {
        return None;
    }
    let n = e.eigenvectors.column(order[0]).into_owned();
    let len = n.norm();
    (len > 0.0 && len.is_finite()).then(|| n / len)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_plane_has_its_normal_and_a_line_has_none() {
        let plane: Vec<Vector3<f64>> = (0..25)
            .map(|i| Vector3::new((i % 5) as f64 * 0.3, (i / 5) as f64 * 0.3, 2.0))
            .collect();
        let n = surface_normal(&plane).unwrap();
        assert!((n.z.abs() - 1.0).abs() < 1e-9, "{n}");
        let line: Vec<Vector3<f64>> = (0..10).map(|i| Vector3::new(i as f64, 0.0, 0.0)).collect();
        assert_eq!(surface_normal(&line), None);
        assert_eq!(surface_normal(&plane[..2]), None);
    }

    #[test]
    fn thinning_keeps_one_point_per_voxel_and_grows_the_voxel_to_the_cap() {
        let world: Vec<[f64; 3]> = (0..1000)
            .map(|i| [(i % 100) as f64 * 0.05, (i / 100) as f64 * 0.05, 0.0])
            .collect();
        let (pts, v) = thin(
            &world,
            &MapSettings {
                voxel: 0.1,
                max_points: usize::MAX,
            },
        );
        assert_eq!(v, 0.1);
        assert_eq!(pts.len(), 50 * 5);
        let (pts, v) = thin(
            &world,
            &MapSettings {
                voxel: 0.1,
                max_points: 60,
            },
        );
        assert!(pts.len() <= 60 && v > 0.1, "{} {v}", pts.len());
    }
}
