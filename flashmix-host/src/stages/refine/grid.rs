//! The stored points binned in vertical columns, for the "every stored point within
//! 0.5 m" queries of [`super::near`].
//!
//! A kd-tree answers such a query by descending to every leaf the ball touches, each a
//! cache miss on a town's million points (about 2.3 us a query). Here the points are
//! cut into square columns at least [`Grid::CELL`] wide on a dense grid over the points'
//! extent, stored column after column (by x, then y), each column's points from low to
//! high. A ball of radius up to 0.5 m touches at most 3 x 3 columns; the three of one x
//! are neighbours in the grid's table of column starts (one cache line), and in each
//! column only the stretch of heights the ball spans is read.
//!
//! The backbone's neighbour search ([`crate::stages::backbone::knn`]) keeps a grid of
//! cubes over one scan; a town's stored points span kilometres, where cubes of 0.5 m
//! would cost gigabytes, columns a few megabytes. Where even columns would outnumber
//! [`Grid::COLUMNS_PER_POINT`] times the points (a long drive), the columns widen,
//! doubling until they do not: still correct, with more points read a query.

use crate::stages::bins::counting_sort;
use flashmix_core::fps::SamplePoint;

/// The stored points in columns.
pub struct Grid {
    /// The corner of column (0, 0) (metres).
    origin: [f32; 2],
    /// Column width (metres).
    cell: f32,
    /// Columns along x and along y.
    dims: [usize; 2],
    /// Column `(x, y)`'s points are `points[starts[c]..starts[c + 1]]`, `c = x * dims[1] + y`.
    starts: Vec<u32>,
    /// The points, column by column, each column's from low to high.
    points: Vec<[f32; 3]>,
    /// Each of `points`' index among the points the grid was built from.
    index: Vec<u32>,
}

/// A stored point within the radius asked for.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Within {
    /// Its index among the points the grid was built from.
    pub index: u32,
    /// The point.
    pub point: [f32; 3],
    /// Its squared distance from the query, as [`SamplePoint::dist2`] computes it.
    pub d2: f32,
}

impl Grid {
    /// The narrowest column (metres): a query of radius 0.5 m spans at most three.
    pub const CELL: f32 = 0.51;

    /// Most columns a grid may have per stored point.
    pub const COLUMNS_PER_POINT: usize = 4;

    /// Margin (metres) around a query's box, for the rounding of f32 coordinates; it
    /// grows with the coordinates' size ([`Grid::within`]).
    const MARGIN: f32 = 1e-3;

    /// `points` binned; points that are not finite are left out (no finite query is
    /// within any distance of them).
    pub fn new(points: &[[f32; 3]]) -> Grid {
        let finite = |p: &&[f32; 3]| p.iter().all(|v| v.is_finite());
        let (mut lo, mut hi) = ([f32::INFINITY; 2], [f32::NEG_INFINITY; 2]);
        for p in points.iter().filter(finite) {
            for i in 0..2 {
                lo[i] = lo[i].min(p[i]);
                hi[i] = hi[i].max(p[i]);
            }
        }
        if lo[0] > hi[0] {
            (lo, hi) = ([0.0; 2], [0.0; 2]);
        }
        let most = Self::COLUMNS_PER_POINT
            .saturating_mul(points.len())
            .max(1024);
        let mut cell = Self::CELL;
        let dims = loop {
            // In f64, and saturating: a span of 1e38 m over 0.51 m columns overflows
            // neither the float nor the count (the columns then widen until they fit).
            let n = |i: usize| {
                let span = (f64::from(hi[i]) - f64::from(lo[i])) / f64::from(cell);
                (span as usize).saturating_add(1)
            };
            let dims = [n(0), n(1)];
            if dims[0].checked_mul(dims[1]).is_some_and(|c| c <= most) {
                break dims;
            }
            cell *= 2.0;
        };
        let mut grid = Grid {
            origin: lo,
            cell,
            dims,
            starts: Vec::new(),
            points: Vec::new(),
            index: Vec::new(),
        };
        // Into columns, then each column by height (then index).
        let columns: Vec<(u32, u32)> = points
            .iter()
            .enumerate()
            .filter(|(_, p)| finite(p))
            .map(|(i, p)| (grid.column(grid.coords(p[0], p[1])) as u32, i as u32))
            .collect();
        let (starts, mut index) = counting_sort(dims[0] * dims[1], &columns);
        grid.starts = starts;
        for c in grid.starts.windows(2) {
            index[c[0] as usize..c[1] as usize].sort_unstable_by(|&a, &b| {
                points[a as usize][2]
                    .total_cmp(&points[b as usize][2])
                    .then(a.cmp(&b))
            });
        }
        grid.points = index.iter().map(|&i| points[i as usize]).collect();
        grid.index = index;
        grid
    }

    /// Calls `visit` for every stored point within `radius` of `q` (squared distance
    /// at most `radius^2`), in no particular order.
    pub fn within(&self, q: [f32; 3], radius: f32, mut visit: impl FnMut(Within)) {
        let r2 = radius * radius;
        let size = q.iter().fold(0f32, |m, v| m.max(v.abs()));
        let reach = radius + Self::MARGIN + size * 1e-6;
        let [x0, y0] = self.coords(q[0] - reach, q[1] - reach);
        let [x1, y1] = self.coords(q[0] + reach, q[1] + reach);
        let (z0, z1) = (q[2] - reach, q[2] + reach);
        for x in x0..=x1 {
            for y in y0..=y1 {
                let c = self.column([x, y]);
                let start = self.starts[c] as usize;
                let column = &self.points[start..self.starts[c + 1] as usize];
                // Short columns (the ground's) are read from the bottom: a search would
                // cost more.
                let from = if column.len() <= 16 {
                    column.iter().take_while(|p| p[2] < z0).count()
                } else {
                    column.partition_point(|p| p[2] < z0)
                };
                for (k, p) in column[from..].iter().enumerate() {
                    if p[2] > z1 {
                        break;
                    }
                    let d2 = q.dist2(p);
                    if d2 <= r2 {
                        visit(Within {
                            index: self.index[start + from + k],
                            point: *p,
                            d2,
                        });
                    }
                }
            }
        }
    }

    /// The column of a point at `x`, `y`, clamped into the grid (every stored point
    /// lies within it, so a clamped query reads no column it should not).
    fn coords(&self, x: f32, y: f32) -> [usize; 2] {
        [(0, x), (1, y)].map(|(i, v)| {
            let c = ((v - self.origin[i]) / self.cell).max(0.0) as usize;
            c.min(self.dims[i] - 1)
        })
    }

    /// Column `(x, y)`'s place in `starts`.
    fn column(&self, [x, y]: [usize; 2]) -> usize {
        x * self.dims[1] + y
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(64))]

        /// The points a query finds are exactly those a scan of all the points finds,
        /// with the same squared distances, for clouds from sparse to denser than a
        /// column and queries near and beyond them, at radii up to three columns.
        #[test]
        fn within_finds_exactly_the_points_a_full_scan_finds(
            points in prop::collection::vec((-3f32..3.0, -3f32..3.0, -1f32..1.0), 1..400),
            queries in prop::collection::vec((-3.5f32..3.5, -3.5f32..3.5, -1.5f32..1.5), 1..20),
            radius in 0.01f32..1.6,
        ) {
            let points: Vec<[f32; 3]> = points.iter().map(|&(x, y, z)| [x, y, z]).collect();
            let grid = Grid::new(&points);
            for &(x, y, z) in &queries {
                let q = [x, y, z];
                let mut got = Vec::new();
                grid.within(q, radius, |w| got.push((w.index, w.d2.to_bits())));
                got.sort_unstable();
                let mut want: Vec<(u32, u32)> = points
                    .iter()
                    .enumerate()
                    .filter(|(_, p)| q.dist2(p) <= radius * radius)
                    .map(|(i, p)| (i as u32, q.dist2(p).to_bits()))
                    .collect();
                want.sort_unstable();
                prop_assert_eq!(got, want);
            }
        }
    }

    #[test]
    fn points_on_column_edges_and_far_away_are_found_and_bad_ones_left_out() {
        let points = [
            [0.5, 0.5, 0.0],
            [-0.5, 0.0, 0.0],
            [0.0, -0.5, 0.5],
            [f32::NAN, 0.0, 0.0],
            [1e12, -1e12, 3.0],
            [3e38, -3e38, 0.0],
        ];
        let grid = Grid::new(&points);
        let mut got = Vec::new();
        grid.within([0.0, 0.0, 0.0], 0.5, |w| got.push(w.index));
        got.sort_unstable();
        assert_eq!(got, vec![1]);
        got.clear();
        grid.within([-0.25, -0.25, 0.25], 0.5, |w| got.push(w.index));
        got.sort_unstable();
        assert_eq!(got, vec![1, 2]);
        got.clear();
        grid.within([1e12, -1e12, 3.0], 0.5, |w| got.push(w.index));
        assert_eq!(got, vec![4]);
        got.clear();
        // At the edge of what f32 holds: the columns widen until they fit, and a query
        // there still finds its point.
        grid.within([3e38, -3e38, 0.0], 0.5, |w| got.push(w.index));
        assert_eq!(got, vec![5]);
    }
}
