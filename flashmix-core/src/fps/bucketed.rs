//! Exact farthest point sampling with bucket pruning (the QuickFPS idea): a fixed-depth
//! kd-tree splits the points into buckets, and every node of the tree keeps its bounding
//! box and the largest nearest-picked distance below it. A new pick can only lower the
//! distances under a node whose box comes closer to it than that largest distance, so
//! every other subtree is skipped whole, and the next pick is the root's best.
//!
//! The picks equal [`farthest_point_sample`](super::farthest_point_sample)'s, index for
//! index and ties included: distances are computed by the same [`SamplePoint::dist2`],
//! a box's distance is never above the computed distance of a point inside it (rounding
//! is monotone), and each bucket keeps its points in ascending index order, so its first
//! largest distance belongs to its lowest index.
//!
//! All memory is the caller's [`BucketScratch`]: a copy of the points in bucket order,
//! their original indices, their distances and the tree's nodes; [`tree_len`] gives the
//! node count to allocate. The tree is built in `O(N log N)`; each pick then visits the
//! nodes near it (a recursion as deep as the tree, `log2(N / 32)` levels).

use super::{Fixed3, FpsError, SamplePoint, check, keep_all};

/// A point type whose boxes sampling can bound.
pub trait Bounded: SamplePoint + Default {
    /// The per-axis minimum of two points.
    fn lower(&self, other: &Self) -> Self;
    /// The per-axis maximum of two points.
    fn upper(&self, other: &Self) -> Self;
    /// Squared distance from `q` to the box `[lo, hi]`: never above `p.dist2(q)` as
    /// computed for any `p` inside the box.
    fn box_dist2(lo: &Self, hi: &Self, q: &Self) -> Self::Dist;
    /// The axis (0, 1 or 2) along which the box `[lo, hi]` is longest.
    fn widest_axis(lo: &Self, hi: &Self) -> usize;
    /// Coordinate `axis` (0, 1 or 2) as a key whose unsigned order is the coordinate's
    /// (a total order, NaN included).
    fn axis_key(&self, axis: usize) -> u32;
}

/// Index of the largest of three extents, the first on ties.
fn widest<T: PartialOrd>(e: [T; 3]) -> usize {
    let mut best = 0;
    for k in 1..3 {
        if e[k] > e[best] {
            best = k;
        }
    }
    best
}

impl Bounded for [f32; 3] {
    fn lower(&self, o: &Self) -> Self {
        core::array::from_fn(|k| self[k].min(o[k]))
    }
    fn upper(&self, o: &Self) -> Self {
        core::array::from_fn(|k| self[k].max(o[k]))
    }
    #[inline]
    fn box_dist2(lo: &Self, hi: &Self, q: &Self) -> f32 {
        let gap = |k: usize| {
            if q[k] < lo[k] {
                lo[k] - q[k]
            } else if q[k] > hi[k] {
                q[k] - hi[k]
            } else {
                0.0
            }
        };
        let (gx, gy, gz) = (gap(0), gap(1), gap(2));
        gx * gx + gy * gy + gz * gz
    }
    fn widest_axis(lo: &Self, hi: &Self) -> usize {
        widest(core::array::from_fn(|k| hi[k] - lo[k]))
    }
    fn axis_key(&self, axis: usize) -> u32 {
        // `f32::total_cmp`'s order as unsigned bits: negative values reversed, the sign
        // bit flipped.
        let b = self[axis].to_bits();
        if b >> 31 == 1 { !b } else { b | 1 << 31 }
    }
}

impl Bounded for Fixed3 {
    fn lower(&self, o: &Self) -> Self {
        Fixed3(core::array::from_fn(|k| self.0[k].min(o.0[k])))
    }
    fn upper(&self, o: &Self) -> Self {
        Fixed3(core::array::from_fn(|k| self.0[k].max(o.0[k])))
    }
    #[inline]
    fn box_dist2(lo: &Self, hi: &Self, q: &Self) -> i32 {
        let gap = |k: usize| {
            let (l, h, c) = (lo.0[k] as i32, hi.0[k] as i32, q.0[k] as i32);
            let g = (l - c).max(c - h).max(0);
            g * g
        };
        gap(0) + gap(1) + gap(2)
    }
    fn widest_axis(lo: &Self, hi: &Self) -> usize {
        widest(core::array::from_fn(|k| hi.0[k] as i32 - lo.0[k] as i32))
    }
    fn axis_key(&self, axis: usize) -> u32 {
        (self.0[axis] as i32 + 32768) as u32
    }
}

/// One node of the kd-tree: a run of positions in bucket order, its bounding box and the
/// largest distance in it, with that distance's position.
#[derive(Clone, Copy, Debug)]
pub struct Node<P: SamplePoint> {
    lo: P,
    hi: P,
    start: u32,
    end: u32,
    best: P::Dist,
    best_at: u32,
}

impl<P: Bounded> Default for Node<P> {
    fn default() -> Self {
        Node {
            lo: P::default(),
            hi: P::default(),
            start: 0,
            end: 0,
            best: P::PICKED,
            best_at: 0,
        }
    }
}

/// The working memory of [`bucketed_sample`] and [`BucketTree`]. `points`, `order` and `min_dist` need one
/// entry per input point; `nodes` at least one entry. On return `order[k]` is the input
/// index of bucket position `k` and `min_dist[k]` its squared distance to the picked set
/// (`P::PICKED` for picked points).
///
/// ```
/// use flashmix_core::fps::{BucketScratch, Node, bucketed_sample, tree_len};
/// let points: Vec<[f32; 3]> = (0..500).map(|i| [i as f32, (i * i % 17) as f32, 0.0]).collect();
/// let n = points.len();
/// let (mut sorted, mut order, mut md) = (vec![[0f32; 3]; n], vec![0u64; n], vec![0f32; n]);
/// let mut nodes = vec![Node::default(); tree_len(n)];
/// let mut picks = [0u32; 8];
/// let scratch = BucketScratch {
///     points: &mut sorted,
///     order: &mut order,
///     min_dist: &mut md,
///     nodes: &mut nodes,
/// };
/// assert_eq!(bucketed_sample(&points, 0, &mut picks, scratch), Ok(8));
/// assert_eq!(picks[1], 499);
/// ```
pub struct BucketScratch<'a, P: Bounded> {
    /// The points in bucket order.
    pub points: &'a mut [P],
    /// Sort keys while the tree is built; then the input index of each bucket position.
    pub order: &'a mut [u64],
    /// Squared distance of each bucket position to its nearest picked point.
    pub min_dist: &'a mut [P::Dist],
    /// The tree, `2 L - 1` nodes for `L` buckets: `L` is the largest power of two that
    /// fits this length and is not above the point count.
    pub nodes: &'a mut [Node<P>],
}

/// Points per bucket that [`tree_len`] aims at: small enough that a pick updates few
/// points, large enough that the tree stays shallow.
pub const BUCKET_POINTS: usize = 32;

/// The node count to allocate for `n` points: `2 L - 1` for `L` buckets, `L` the largest
/// power of two not above `n /` [`BUCKET_POINTS`] (so 32 to 63 points a bucket), at least
/// one.
pub const fn tree_len(n: usize) -> usize {
    let target = n / BUCKET_POINTS;
    if target <= 1 {
        return 1;
    }
    let leaves = 1usize << (usize::BITS - 1 - target.leading_zeros());
    2 * leaves - 1
}

/// Start of bucket `k` of `leaves` over `n` positions, `floor(k n / leaves)`: the
/// boundaries of one tree level are those of the next at even `k`.
fn boundary(n: usize, k: usize, leaves: usize) -> usize {
    ((n as u64 * k as u64) / leaves as u64) as usize
}

/// The bounding box (per-axis minimum and maximum) of a non-empty run of points; the
/// default point for an empty one.
fn bounds<P: Bounded>(mut points: impl Iterator<Item = P>) -> (P, P) {
    let first = points.next().unwrap_or_default();
    points.fold((first, first), |(lo, hi), p| (lo.lower(&p), hi.upper(&p)))
}

/// Splits `order` (the identity on entry) into `leaves` kd-tree leaves of `points`, each
/// leaf's indices ascending. Each split puts the segment's coordinate along its box's
/// widest axis above the index, so one `u64` selection orders by coordinate, then index.
fn split<P: Bounded>(points: &[P], order: &mut [u64], leaves: usize) {
    let n = order.len();
    let mut width = leaves;
    while width > 1 {
        for k in (0..leaves).step_by(width) {
            let (a, mid, b) = (
                boundary(n, k, leaves),
                boundary(n, k + width / 2, leaves),
                boundary(n, k + width, leaves),
            );
            let seg = &mut order[a..b];
            let (lo, hi) = bounds(seg.iter().map(|&i| points[i as u32 as usize]));
            let axis = P::widest_axis(&lo, &hi);
            for i in seg.iter_mut() {
                let index = *i as u32;
                *i = (u64::from(points[index as usize].axis_key(axis)) << 32) | u64::from(index);
            }
            seg.select_nth_unstable(mid - a);
        }
        width /= 2;
    }
    for i in order.iter_mut() {
        *i &= u64::from(u32::MAX);
    }
    for k in 0..leaves {
        order[boundary(n, k, leaves)..boundary(n, k + 1, leaves)].sort_unstable();
    }
}

/// The tree over the scratch: node `i` has children `2 i + 1` and `2 i + 2`; the last
/// `leaves` nodes are the buckets.
struct Tree<'s, P: Bounded> {
    points: &'s [P],
    order: &'s [u64],
    md: &'s mut [P::Dist],
    nodes: &'s mut [Node<P>],
    leaves: usize,
}

impl<P: Bounded> Tree<'_, P> {
    fn is_leaf(&self, i: usize) -> bool {
        i + 1 >= self.leaves
    }

    /// Lowers the distances of bucket `i` against `last` and records its best.
    fn refresh(&mut self, i: usize, last: &P) {
        let (s, e) = (self.nodes[i].start as usize, self.nodes[i].end as usize);
        let k = P::step(&self.points[s..e], &mut self.md[s..e], last);
        self.nodes[i].best_at = (s + k) as u32;
        self.nodes[i].best = self.md[s + k];
    }

    /// Takes node `i`'s best from its children's: the larger distance, the lower input
    /// index on ties.
    fn combine(&mut self, i: usize) {
        let (l, r) = (&self.nodes[2 * i + 1], &self.nodes[2 * i + 2]);
        let right = r.best > l.best
            || (r.best == l.best
                && self.order[r.best_at as usize] < self.order[l.best_at as usize]);
        let w = if right { *r } else { *l };
        self.nodes[i].best = w.best;
        self.nodes[i].best_at = w.best_at;
    }

    /// Applies the pick `last` below node `i`, skipping every subtree whose box is no
    /// closer to it than the subtree's largest distance. The depth is that of the tree.
    fn update(&mut self, i: usize, last: &P) {
        let n = &self.nodes[i];
        // NaN bounds fall through to the exact update.
        if P::box_dist2(&n.lo, &n.hi, last) >= n.best {
            return;
        }
        if self.is_leaf(i) {
            self.refresh(i, last);
        } else {
            self.update(2 * i + 1, last);
            self.update(2 * i + 2, last);
            self.combine(i);
        }
    }

    /// Marks position `at` picked and brings its bucket and the bucket's ancestors up to
    /// date (the bucket with the next step's update, against the picked point itself).
    fn pick(&mut self, at: usize) {
        self.md[at] = P::PICKED;
        let mut i = 0;
        while !self.is_leaf(i) {
            i = if at < self.nodes[2 * i + 1].end as usize {
                2 * i + 1
            } else {
                2 * i + 2
            };
        }
        let last = self.points[at];
        self.refresh(i, &last);
        while i > 0 {
            i = (i - 1) / 2;
            self.combine(i);
        }
    }
}

/// Farthest point sampling of `out.len()` indices from `points`, starting at `start`, with
/// the same picks as [`farthest_point_sample`](super::farthest_point_sample) and the same
/// padding when `points.len() < out.len()`. Returns the number of distinct points picked.
/// Several starts of one scan build the tree once with [`BucketTree`].
pub fn bucketed_sample<P: Bounded>(
    points: &[P],
    start: usize,
    out: &mut [u32],
    scratch: BucketScratch<'_, P>,
) -> Result<usize, FpsError> {
    check(points.len(), start, scratch.shortest())?;
    if scratch.nodes.is_empty() {
        return Err(FpsError::ScratchTooSmall {
            needed: 1,
            given: 0,
        });
    }
    if let Some(all) = keep_all(points.len(), start, out) {
        return Ok(all);
    }
    BucketTree::build(points, scratch)?.sample(start, out)
}

impl<P: Bounded> BucketScratch<'_, P> {
    /// Points the scratch holds: the shortest of its per-point slices.
    fn shortest(&self) -> usize {
        self.points
            .len()
            .min(self.order.len())
            .min(self.min_dist.len())
    }
}

/// The kd-tree of one point set over a [`BucketScratch`], built once and sampled from any
/// number of starts: the tree does not depend on the start, so a scan sampled from K
/// starts pays for one build and K pick loops. Each [`BucketTree::sample`] gives what
/// [`bucketed_sample`] gives from the same start.
///
/// ```
/// use flashmix_core::fps::{BucketScratch, BucketTree, Node, bucketed_sample, tree_len};
/// let points: Vec<[f32; 3]> = (0..500).map(|i| [i as f32, (i * i % 17) as f32, 0.0]).collect();
/// let n = points.len();
/// let (mut sorted, mut order, mut md) = (vec![[0f32; 3]; n], vec![0u64; n], vec![0f32; n]);
/// let mut nodes = vec![Node::default(); tree_len(n)];
/// let scratch = BucketScratch {
///     points: &mut sorted,
///     order: &mut order,
///     min_dist: &mut md,
///     nodes: &mut nodes,
/// };
/// let mut tree = BucketTree::build(&points, scratch).unwrap();
/// let (mut from_0, mut from_250) = ([0u32; 8], [0u32; 8]);
/// tree.sample(0, &mut from_0).unwrap();
/// tree.sample(250, &mut from_250).unwrap();
/// assert_eq!((from_0[1], from_250[0]), (499, 250));
/// ```
pub struct BucketTree<'a, P: Bounded> {
    /// The points in bucket order.
    points: &'a mut [P],
    /// The input index of each bucket position.
    order: &'a mut [u64],
    /// Each bucket position's distance to the picked set of the last sampling.
    min_dist: &'a mut [P::Dist],
    /// `2 leaves - 1` nodes; their boxes and runs are the tree, their bests a sampling's.
    nodes: &'a mut [Node<P>],
    leaves: usize,
}

impl<'a, P: Bounded> BucketTree<'a, P> {
    /// Builds the tree of `points` in `scratch` (sized as for [`bucketed_sample`]).
    pub fn build(points: &[P], scratch: BucketScratch<'a, P>) -> Result<Self, FpsError> {
        let n = points.len();
        check(n, 0, scratch.shortest())?;
        if scratch.nodes.is_empty() {
            return Err(FpsError::ScratchTooSmall {
                needed: 1,
                given: 0,
            });
        }
        let cap = scratch.nodes.len().div_ceil(2).min(n);
        let leaves = 1usize << (usize::BITS - 1 - cap.leading_zeros());
        let BucketScratch {
            points: sorted,
            order,
            min_dist,
            nodes,
        } = scratch;
        let (sorted, order) = (&mut sorted[..n], &mut order[..n]);
        for (k, o) in order.iter_mut().enumerate() {
            *o = k as u64;
        }
        split(points, order, leaves);
        for (s, &i) in sorted.iter_mut().zip(order.iter()) {
            *s = points[i as usize];
        }
        let nodes = &mut nodes[..2 * leaves - 1];
        for (k, node) in nodes[leaves - 1..].iter_mut().enumerate() {
            let (s, e) = (boundary(n, k, leaves), boundary(n, k + 1, leaves));
            let (lo, hi) = bounds(sorted[s..e].iter().copied());
            *node = Node {
                lo,
                hi,
                start: s as u32,
                end: e as u32,
                best: P::FAR,
                best_at: s as u32,
            };
        }
        for i in (0..leaves - 1).rev() {
            let (l, r) = (nodes[2 * i + 1], nodes[2 * i + 2]);
            nodes[i] = Node {
                lo: l.lo.lower(&r.lo),
                hi: l.hi.upper(&r.hi),
                start: l.start,
                end: r.end,
                ..l
            };
        }
        Ok(BucketTree {
            points: sorted,
            order,
            min_dist: &mut min_dist[..n],
            nodes,
            leaves,
        })
    }

    /// Farthest point sampling of `out.len()` indices from input point `start`: the picks
    /// and padding of [`bucketed_sample`] from that start. Returns the number of
    /// distinct points picked.
    pub fn sample(&mut self, start: usize, out: &mut [u32]) -> Result<usize, FpsError> {
        let n = self.points.len();
        check(n, start, n)?;
        if let Some(all) = keep_all(n, start, out) {
            return Ok(all);
        }
        let Some((first, rest)) = out.split_first_mut() else {
            return Ok(0);
        };
        let leaves = self.leaves;
        // A fresh sampling: every distance unknown, each bucket's best its first position.
        self.min_dist.fill(P::FAR);
        for node in &mut self.nodes[leaves - 1..] {
            node.best = P::FAR;
            node.best_at = node.start;
        }
        let mut tree = Tree {
            points: self.points,
            order: self.order,
            md: self.min_dist,
            nodes: self.nodes,
            leaves,
        };
        for i in (0..leaves - 1).rev() {
            tree.combine(i);
        }
        let at = tree
            .order
            .iter()
            .position(|&i| i == start as u64)
            .unwrap_or(0);
        tree.pick(at);
        *first = start as u32;
        let picked = rest.len() + 1;
        let mut last = tree.points[at];
        for slot in rest.iter_mut() {
            tree.update(0, &last);
            let at = tree.nodes[0].best_at as usize;
            tree.pick(at);
            last = tree.points[at];
            *slot = tree.order[at] as u32;
        }
        Ok(picked)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fps::farthest_point_sample;
    use std::vec;
    use std::vec::Vec;

    fn run<P: Bounded>(pts: &[P], start: usize, m: usize, nodes: usize) -> Vec<u32> {
        let n = pts.len();
        let mut out = vec![0u32; m];
        let (mut s, mut o, mut d) = (vec![P::default(); n], vec![0u64; n], vec![P::FAR; n]);
        let mut b = vec![Node::default(); nodes];
        let scratch = BucketScratch {
            points: &mut s,
            order: &mut o,
            min_dist: &mut d,
            nodes: &mut b,
        };
        bucketed_sample(pts, start, &mut out, scratch).unwrap();
        out
    }

    fn exact<P: SamplePoint>(pts: &[P], start: usize, m: usize) -> Vec<u32> {
        let mut out = vec![0u32; m];
        let mut md = vec![P::FAR; pts.len()];
        farthest_point_sample(pts, start, &mut out, &mut md).unwrap();
        out
    }

    #[test]
    fn trees_have_a_power_of_two_of_buckets_of_32_to_63_points() {
        assert_eq!(tree_len(0), 1);
        assert_eq!(tree_len(100), 3);
        assert_eq!(tree_len(30_000), 1023);
        assert_eq!(tree_len(4_186), 255);
        for n in [1, 50, 1000, 12_345, 1 << 20] {
            assert!((tree_len(n) + 1).is_power_of_two());
        }
    }

    #[test]
    fn a_grid_with_many_ties_matches_the_exact_picks() {
        let pts: Vec<[f32; 3]> = (0..400)
            .map(|i| [(i % 20) as f32, (i / 20) as f32, 0.0])
            .collect();
        for buckets in [1, 3, 8, 64, 400, 1000] {
            assert_eq!(run(&pts, 7, 120, buckets), exact(&pts, 7, 120), "{buckets}");
        }
    }

    #[test]
    fn non_finite_points_give_the_exact_picks() {
        let mut pts: Vec<[f32; 3]> = (0..200)
            .map(|i| {
                [
                    (i as f32 * 0.37).sin() * 9.0,
                    (i as f32 * 0.11).cos() * 7.0,
                    0.5,
                ]
            })
            .collect();
        pts[13] = [f32::NAN, 0.0, 0.0];
        pts[77] = [f32::INFINITY, 1.0, 0.0];
        pts[150] = [0.0, f32::NEG_INFINITY, f32::NAN];
        for start in [0, 13, 77] {
            assert_eq!(run(&pts, start, 60, 16), exact(&pts, start, 60));
        }
    }

    #[test]
    fn too_little_scratch_is_an_error() {
        let pts = [[0.0f32; 3]; 4];
        let mut out = [0u32; 2];
        let (mut s, mut o, mut d) = ([[0.0f32; 3]; 4], [0u64; 3], [0f32; 4]);
        let mut b = [Node::default(); 1];
        let scratch = BucketScratch {
            points: &mut s,
            order: &mut o,
            min_dist: &mut d,
            nodes: &mut b,
        };
        assert_eq!(
            bucketed_sample(&pts, 0, &mut out, scratch),
            Err(FpsError::ScratchTooSmall {
                needed: 4,
                given: 3
            })
        );
        let mut o = [0u64; 4];
        let scratch = BucketScratch {
            points: &mut s,
            order: &mut o,
            min_dist: &mut d,
            nodes: &mut [],
        };
        assert_eq!(
            bucketed_sample(&pts, 0, &mut out, scratch),
            Err(FpsError::ScratchTooSmall {
                needed: 1,
                given: 0
            })
        );
    }
}
