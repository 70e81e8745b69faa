//! k-nearest-neighbour queries over one scan, shared by the backbones.
//!
//! The answer is kiddo's (a kd-tree), found faster: a uniform grid of cells gives the
//! candidates of a query, and when the `k + 1` nearest of them are at distinct distances
//! and provably nearer than any point outside the cells searched, they are the answer,
//! computed with kiddo's own arithmetic. Only a query with equal distances among its
//! `k + 1` nearest goes to the kd-tree, whose order among equals (its traversal's) is
//! what the descriptors were always built with; the tree is built on the first such
//! query. So every descriptor is the same, bit for bit, as with the kd-tree alone.

use crate::stages::bins::counting_sort;
use flashmix_core::fps::SamplePoint;
use kiddo::{ImmutableKdTree, SquaredEuclidean};
use std::num::NonZero;
use std::sync::OnceLock;

/// Neighbour search over a scan's points.
pub struct Knn<'a> {
    points: &'a [[f32; 3]],
    grid: Option<Grid>,
    tree: OnceLock<Option<ImmutableKdTree<f32, 3>>>,
}

impl<'a> Knn<'a> {
    /// Indexes `points`.
    pub fn new(points: &'a [[f32; 3]]) -> Self {
        Knn {
            points,
            grid: Grid::new(points),
            tree: OnceLock::new(),
        }
    }

    /// The `k` nearest points to `p` (the point itself included when it is in the scan),
    /// nearest first, as `(index, squared distance)`, into `out`.
    pub fn nearest(&self, p: &[f32; 3], k: usize, out: &mut Vec<(u32, f32)>) {
        out.clear();
        let k = k.min(self.points.len());
        if k == 0 {
            return;
        }
        if let Some(grid) = &self.grid
            && grid.nearest(p, k, out)
        {
            return;
        }
        out.clear();
        self.tree_nearest(p, k, out);
    }

    /// What the kd-tree alone gives (`k` at least 1 and at most the point count).
    fn tree_nearest(&self, p: &[f32; 3], k: usize, out: &mut Vec<(u32, f32)>) {
        let tree = self
            .tree
            .get_or_init(|| ImmutableKdTree::new_from_slice(self.points).ok());
        let Some(tree) = tree else { return };
        let k = NonZero::new(k).unwrap_or(NonZero::<usize>::MIN);
        let found = tree
            .query(p)
            .nearest_n::<SquaredEuclidean<f32>>(k)
            .execute();
        out.extend(found.iter().map(|r| (r.item, r.distance)));
    }

    /// The indexed points.
    pub fn points(&self) -> &'a [[f32; 3]] {
        self.points
    }
}

/// Edge of a grid cell in metres. The 32 nearest of a point that farthest point sampling
/// picks from a voxel-cleaned scan reach about 4 m (the median; a quarter reach past
/// 6.8 m, along a sparse far ring), so one to three rings of 2.5 m cells hold them; 1.0
/// to 10 m cells were slower.
const CELL: f32 = 2.5;
/// Most cells a grid may have per point (a wider cell is taken for a scan spread thin).
const CELLS_PER_POINT: usize = 64;
/// Rings of cells searched around a query before it goes to the kd-tree.
const MAX_RING: usize = 3;
/// Relative margin on the searched region's radius: covers f32 rounding of the squared
/// distances (a few parts in 10^7), so "nearer than anything outside" is never wrong.
const MARGIN: f32 = 1e-4;

/// Points sorted into a dense grid of cubic cells, x fastest, so that a row of cells
/// is one run of points.
struct Grid {
    origin: [f32; 3],
    cell: f32,
    dims: [usize; 3],
    /// Slack on the searched region's faces: a point's cell and a face's place are both
    /// rounded, by a few units in the last place of the scan's largest coordinate.
    slack: f32,
    /// `starts[c]..starts[c + 1]` are cell `c`'s points in `sorted`.
    starts: Vec<u32>,
    /// The points, by cell, with their index in the scan.
    sorted: Vec<([f32; 3], u32)>,
}

impl Grid {
    /// `None` for a scan with a non-finite coordinate or too few points to be worth it.
    fn new(points: &[[f32; 3]]) -> Option<Grid> {
        if points.len() < 64 || points.len() >= u32::MAX as usize {
            return None;
        }
        let (mut lo, mut hi) = ([f32::INFINITY; 3], [f32::NEG_INFINITY; 3]);
        for p in points {
            for i in 0..3 {
                lo[i] = lo[i].min(p[i]);
                hi[i] = hi[i].max(p[i]);
            }
        }
        if lo.iter().chain(&hi).any(|v| !v.is_finite()) {
            return None;
        }
        let mut cell = CELL;
        let dims = loop {
            let dims = [0, 1, 2].map(|i| (((hi[i] - lo[i]) / cell) as usize).saturating_add(1));
            let cells = dims.iter().try_fold(1usize, |a, &n| a.checked_mul(n));
            match cells {
                Some(c) if c <= CELLS_PER_POINT.saturating_mul(points.len()) => break dims,
                _ => cell *= 2.0,
            }
        };
        let extent = lo.iter().chain(&hi).fold(cell, |a, v| a.max(v.abs()));
        let mut grid = Grid {
            origin: lo,
            cell,
            dims,
            slack: extent * 1e-5,
            starts: Vec::new(),
            sorted: Vec::new(),
        };
        let cells: Vec<(u32, u32)> = (points.iter().enumerate())
            .map(|(i, p)| (grid.cell_of(p) as u32, i as u32))
            .collect();
        let (starts, order) = counting_sort(dims[0] * dims[1] * dims[2], &cells);
        grid.starts = starts;
        grid.sorted = order.iter().map(|&i| (points[i as usize], i)).collect();
        Some(grid)
    }

    /// The cell coordinates of `p`, clamped into the grid.
    fn coords(&self, p: &[f32; 3]) -> [usize; 3] {
        [0, 1, 2].map(|i| {
            let c = ((p[i] - self.origin[i]) / self.cell).max(0.0) as usize;
            c.min(self.dims[i] - 1)
        })
    }

    fn cell_of(&self, p: &[f32; 3]) -> usize {
        let [x, y, z] = self.coords(p);
        (z * self.dims[1] + y) * self.dims[0] + x
    }

    /// The `k` nearest of `p` (`1 <= k <= points`) into `out`, nearest first, if they
    /// are at distinct distances (and distinct from the next one's) and the search
    /// proves them; `false` otherwise, for the kd-tree to answer.
    ///
    /// Ring `r` is the block of `(2r + 1)^3` cells around `p`'s; every point outside it
    /// is at least `reach` away (the nearest face with points beyond it), so the
    /// candidates inside nearer than that, when there are more than `k`, include the
    /// `k + 1` nearest of the scan.
    fn nearest(&self, p: &[f32; 3], k: usize, out: &mut Vec<(u32, f32)>) -> bool {
        let c = self.coords(p);
        for ring in 1..=MAX_RING {
            let lo = c.map(|v| v.saturating_sub(ring));
            let hi = [0, 1, 2].map(|i| (c[i] + ring).min(self.dims[i] - 1));
            // Distance from p to the nearest face of the searched block that has
            // points beyond it.
            let mut reach = f32::INFINITY;
            for i in 0..3 {
                if lo[i] > 0 {
                    reach = reach.min(p[i] - (self.origin[i] + lo[i] as f32 * self.cell));
                }
                if hi[i] + 1 < self.dims[i] {
                    reach = reach.min(self.origin[i] + (hi[i] + 1) as f32 * self.cell - p[i]);
                }
            }
            let bound = if reach.is_finite() {
                let reach = (reach - self.slack).max(0.0);
                reach * reach * (1.0 - MARGIN)
            } else {
                f32::INFINITY
            };
            let runs = (lo[2]..=hi[2]).flat_map(|z| {
                (lo[1]..=hi[1]).map(move |y| {
                    let row = (z * self.dims[1] + y) * self.dims[0];
                    self.starts[row + lo[0]] as usize..self.starts[row + hi[0] + 1] as usize
                })
            });
            // The ball the block proves holds about half its points: with fewer than
            // twice the `k + 1` needed, go straight to the next ring.
            if bound < f32::INFINITY
                && ring < MAX_RING
                && runs.clone().map(|r| r.len()).sum::<usize>() < 2 * (k + 1)
            {
                continue;
            }
            out.clear();
            for run in runs {
                for (q, i) in &self.sorted[run] {
                    // `((dx² + dy²) + dz²)`, as kiddo computes it.
                    let d = q.dist2(p);
                    if d < bound {
                        out.push((*i, d));
                    }
                }
            }
            if out.len() > k || (bound == f32::INFINITY && out.len() == k) {
                let n = (k + 1).min(out.len());
                // Non-negative floats order as their bits: one integer key per entry.
                let key = |e: &(u32, f32)| (u64::from(e.1.to_bits()) << 32) | u64::from(e.0);
                if out.len() > n {
                    out.select_nth_unstable_by_key(n - 1, key);
                    out.truncate(n);
                }
                out.sort_unstable_by_key(key);
                let distinct = out.windows(2).all(|w| w[0].1 < w[1].1);
                out.truncate(k);
                return distinct;
            }
            if bound == f32::INFINITY {
                return false;
            }
        }
        false
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    /// An answer as `(index, bits of the squared distance)`, to compare bit for bit.
    type Bits = Vec<(u32, u32)>;

    fn bits(found: &[(u32, f32)]) -> Bits {
        found.iter().map(|&(i, d)| (i, d.to_bits())).collect()
    }

    fn tree_only(points: &[[f32; 3]], p: &[f32; 3], k: usize) -> Bits {
        let mut out = Vec::new();
        Knn::new(points).tree_nearest(p, k.min(points.len()).max(1), &mut out);
        bits(&out)
    }

    /// What [`Knn::nearest`] gives, and what the kd-tree alone gives.
    fn both(points: &[[f32; 3]], p: &[f32; 3], k: usize) -> (Bits, Bits) {
        let mut out = Vec::new();
        Knn::new(points).nearest(p, k, &mut out);
        (bits(&out), tree_only(points, p, k))
    }

    /// Seeded values in [0, 1] (xorshift32), for fixed test scans.
    fn uniform(mut s: u32) -> impl FnMut() -> f32 {
        move || {
            s ^= s << 13;
            s ^= s >> 17;
            s ^= s << 5;
            s as f32 / u32::MAX as f32
        }
    }

    /// Scan-like points: on a 0.5 m lattice (many equal distances) or anywhere.
    fn scan() -> impl Strategy<Value = Vec<[f32; 3]>> {
        let lattice =
            prop::collection::vec((-40i32..40, -40i32..40, -4i32..12), 1..700).prop_map(|v| {
                v.into_iter()
                    .map(|(x, y, z)| [x as f32 * 0.5, y as f32 * 0.5, z as f32 * 0.5])
                    .collect()
            });
        let free = |side: f32| {
            prop::collection::vec(
                (-side..side, -side..side, -3.0f32..6.0).prop_map(|(x, y, z)| [x, y, z]),
                1..1500,
            )
        };
        // Dense sets put many points just outside a searched block.
        prop_oneof![lattice, free(30.0), free(8.0)]
    }

    proptest! {
        #[test]
        fn the_answer_is_the_kd_trees_bit_for_bit(
            pts in scan(),
            qi in any::<prop::sample::Index>(),
            off in (-3.0f32..3.0, -3.0f32..3.0, -3.0f32..3.0),
            k in prop::sample::select(vec![1usize, 8, 16, 32, 40]),
            inside in any::<bool>(),
        ) {
            let q = pts[qi.index(pts.len())];
            let p = if inside { q } else { [q[0] + off.0, q[1] + off.1, q[2] + off.2] };
            let (got, want) = both(&pts, &p, k);
            prop_assert_eq!(got, want);
        }
    }

    #[test]
    fn most_queries_of_a_scan_need_no_tree() {
        // A 16-ring LiDAR over flat ground from 1.8 m, a point every 0.5 m along each
        // ring (what voxels leave), jittered by a centimetre: sparse far rings, and no
        // equal distances.
        let mut r = uniform(0x9E37_79B9);
        let mut jitter = || (r() - 0.5) * 0.02;
        let mut pts = Vec::new();
        for ring in 0..16 {
            let elevation = (1.0 + ring as f32 * 1.3).to_radians();
            let range = 1.8 / elevation.tan();
            let steps = (std::f32::consts::TAU * range / 0.5) as usize;
            for i in 0..steps {
                let az = i as f32 / steps as f32 * std::f32::consts::TAU;
                pts.push([
                    range * az.cos() + jitter(),
                    range * az.sin() + jitter(),
                    -1.8 + jitter(),
                ]);
            }
        }
        let grid = Grid::new(&pts).expect("a grid for a scan");
        let mut out = Vec::new();
        let queries: Vec<&[f32; 3]> = pts.iter().step_by(5).collect();
        let answered = queries
            .iter()
            .filter(|p| grid.nearest(p, 32, &mut out))
            .count();
        // 521 of 757 (the rest, mostly on the sparse far rings, take the tree); on a
        // simulated HDL-32 scan, 944 of the 1024 points sampled for its descriptors.
        assert!(
            answered * 10 >= queries.len() * 6,
            "{answered} of {}",
            queries.len()
        );
        for p in queries.iter().step_by(13) {
            let (got, want) = both(&pts, p, 32);
            assert_eq!(got, want);
        }
    }

    #[test]
    fn points_just_outside_a_searched_block_are_not_missed() {
        // As sparse as the points farthest point sampling picks (their 33rd nearest a
        // few metres off, as far as a searched block's faces), so that many answers
        // end next to a face with points beyond it: every point of a 30 m box asked
        // for its 8 and its 32 nearest.
        let mut r = uniform(0x2545_F491);
        let pts: Vec<[f32; 3]> = (0..3000)
            .map(|_| [r() * 30.0, r() * 30.0, r() * 10.0])
            .collect();
        let knn = Knn::new(&pts);
        let mut out = Vec::new();
        for (i, p) in pts.iter().enumerate() {
            for k in [8, 32] {
                knn.nearest(p, k, &mut out);
                assert_eq!(bits(&out), tree_only(&pts, p, k), "point {i}, k = {k}");
            }
        }
    }

    #[test]
    fn small_and_odd_scans_still_answer() {
        let (got, want) = both(&[[1.0, 2.0, 3.0]], &[0.0; 3], 8);
        assert_eq!(got.len(), 1);
        assert_eq!(got, want);
        assert!(Grid::new(&[[f32::NAN, 0.0, 0.0]; 100]).is_none());
        // Coordinates whose spread overflows f32: one wide cell, still exact.
        let mut wide: Vec<[f32; 3]> = (0..100).map(|i| [i as f32, 0.0, 0.0]).collect();
        wide.extend([[-3e38, 0.0, 0.0], [3e38, 1.0, 2.0]]);
        for k in [1, 8, 40] {
            let (got, want) = both(&wide, &[50.2, 0.1, 0.0], k);
            assert_eq!(got, want);
        }
        let mut out = vec![(7, 1.0)];
        Knn::new(&[]).nearest(&[0.0; 3], 4, &mut out);
        assert!(out.is_empty());
    }
}
