//! The nearest stored point to each scan point, step after step of a registration.
//!
//! A registration asks for the nearest stored point of every scan point at every step,
//! and on a town's million stored points each query of the kd-tree is a chain of cache
//! misses (several microseconds). Between steps a scan point moves little: once the
//! registration has locked on, millimetres. So where a point last looked, [`Neighbourhoods`]
//! keeps every stored point within [`Neighbourhoods::RADIUS`] of it (from the stored
//! points' [`Grid`]), and answers from those while they are sure to hold the answer:
//!
//! - a point that moved `d` from there, with a kept point at distance `r` and
//!   `r + d <= RADIUS`, has that kept point as its nearest (every stored point not kept
//!   lies beyond `RADIUS - d`);
//! - a point whose kept points all lie beyond the caller's `reach`, as does
//!   `RADIUS - d`, has no stored point within `reach` ([`Nearest::Beyond`]);
//!
//! and looks again otherwise: in the grid, or where no stored point lies within
//! `RADIUS`, in the kd-tree for the nearest. The answers are the tree's: the same stored
//! point (unless two lie at exactly the same distance) at the same squared distance,
//! computed in f32 as the tree computes it.

use super::grid::Grid;
use flashmix_core::fps::SamplePoint;
use kiddo::{ImmutableKdTree, SquaredEuclidean};

/// The nearest stored point to a scan point, as far as the caller asked.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Nearest {
    /// The nearest stored point's index and squared distance.
    At(usize, f32),
    /// No stored point within the reach asked for.
    Beyond,
}

/// Each scan point's stored points nearby, from where it last looked.
pub struct Neighbourhoods<'t> {
    tree: &'t ImmutableKdTree<f32, 3>,
    /// The same points in columns.
    grid: &'t Grid,
    /// The points the tree and the grid were built from, in their order.
    points: &'t [[f32; 3]],
    /// Where each scan point last looked; NaN where it has not.
    at: Vec<[f32; 3]>,
    /// The stored points within `clear` of `at`, nearest it first.
    near: Vec<Vec<Kept>>,
    /// How far around `at` every stored point is kept (metres): [`Neighbourhoods::RADIUS`],
    /// or where none lies that near, the distance to the nearest (the one kept).
    clear: Vec<f64>,
    /// Queries of the grid and the tree so far.
    lookups: usize,
}

impl<'t> Neighbourhoods<'t> {
    /// How far around a scan point the stored points are kept (metres): a registration's
    /// last steps move a point millimetres, its first ones decimetres.
    pub const RADIUS: f32 = 0.5;

    /// Slack (metres) for the rounding of f32 coordinates and distances in the bounds.
    const SLACK: f64 = 1e-4;

    /// Neighbourhoods of `scan_points` scan points in `tree` and `grid`, both built from
    /// `points`.
    pub fn new(
        tree: &'t ImmutableKdTree<f32, 3>,
        grid: &'t Grid,
        points: &'t [[f32; 3]],
        scan_points: usize,
    ) -> Self {
        Neighbourhoods {
            tree,
            grid,
            points,
            at: vec![[f32::NAN; 3]; scan_points],
            near: vec![Vec::new(); scan_points],
            clear: vec![0.0; scan_points],
            lookups: 0,
        }
    }

    /// Queries of the grid and the tree so far.
    pub fn lookups(&self) -> usize {
        self.lookups
    }

    /// The nearest stored point to scan point `i`, now at `q`, or [`Nearest::Beyond`]
    /// where none lies within `reach` (metres).
    pub fn nearest(&mut self, i: usize, q: [f32; 3], reach: f64) -> Nearest {
        let moved = distance(q, self.at[i]);
        // Every stored point not kept lies at least this far from `q`.
        let outside = self.clear[i] - moved - Self::SLACK;
        if outside > 0.0 {
            let best = nearest_of(&self.near[i], q, moved);
            match best {
                Some((k, d2)) if f64::from(d2).sqrt() <= outside => {
                    return Nearest::At(k, d2);
                }
                _ if outside > reach
                    && best.is_none_or(|(_, d2)| f64::from(d2).sqrt() > reach + Self::SLACK) =>
                {
                    return Nearest::Beyond;
                }
                _ => {}
            }
        }
        // Nothing within RADIUS of `q` either: only the nearest is to be had.
        let empty = outside > f64::from(Self::RADIUS) && self.near[i].len() == 1;
        self.look_up(i, q, empty)
    }

    /// Scan point `i`'s nearest stored point, keeping its neighbourhood from the grid;
    /// from the tree where the neighbourhood is empty, or is known to be (`empty`).
    fn look_up(&mut self, i: usize, q: [f32; 3], empty: bool) -> Nearest {
        let near = &mut self.near[i];
        near.clear();
        self.at[i] = q;
        if !empty {
            self.lookups += 1;
            self.grid.within(q, Self::RADIUS, |w| {
                near.push(Kept {
                    index: w.index,
                    point: w.point,
                    from_at: f64::from(w.d2).sqrt(),
                })
            });
            near.sort_unstable_by(|a, b| {
                a.from_at.total_cmp(&b.from_at).then(a.index.cmp(&b.index))
            });
            if let Some((k, d2)) = nearest_of(near, q, 0.0) {
                self.clear[i] = f64::from(Self::RADIUS);
                return Nearest::At(k, d2);
            }
        }
        self.lookups += 1;
        // Without `with_points`: kiddo answers a nearest-one query that asks for the
        // point by scanning every stored point.
        let r = self
            .tree
            .query(&q)
            .nearest_one::<SquaredEuclidean<f32>>()
            .execute();
        let Some(&point) = self.points.get(r.item as usize) else {
            self.clear[i] = 0.0;
            return Nearest::Beyond;
        };
        let from_at = f64::from(r.distance).sqrt();
        near.push(Kept {
            index: r.item,
            point,
            from_at,
        });
        self.clear[i] = from_at;
        Nearest::At(r.item as usize, r.distance)
    }
}

/// A stored point kept near where a scan point last looked.
#[derive(Clone, Copy, Debug)]
struct Kept {
    index: u32,
    point: [f32; 3],
    /// Its distance from there (metres).
    from_at: f64,
}

/// The kept point nearest `q`, which lies `moved` from where they were kept, and its
/// squared distance, computed as the tree does. `near` is in order of distance from
/// there: a point farther from there than the best so far by more than `moved` is
/// farther from `q` too, as is every point after it.
fn nearest_of(near: &[Kept], q: [f32; 3], moved: f64) -> Option<(usize, f32)> {
    let mut best: Option<(usize, f32)> = None;
    let mut best_m = f64::INFINITY;
    for kept in near {
        if kept.from_at - moved > best_m + Neighbourhoods::SLACK {
            break;
        }
        // Summed over the axes in order, as the tree's metric sums them.
        let d2 = q.dist2(&kept.point);
        if best.is_none_or(|(_, b)| d2 < b) {
            best = Some((kept.index as usize, d2));
            best_m = f64::from(d2).sqrt();
        }
    }
    best
}

/// Distance in f64; NaN (never below a bound) where `b` is NaN.
fn distance(a: [f32; 3], b: [f32; 3]) -> f64 {
    let d: [f64; 3] = std::array::from_fn(|k| f64::from(a[k]) - f64::from(b[k]));
    (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt()
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    /// Stored points on a floor and two walls every 0.1 m, and a few loose ones above.
    fn stored() -> Vec<[f32; 3]> {
        let mut out = Vec::new();
        for a in 0..80 {
            for b in 0..60 {
                let (x, y) = (a as f32 * 0.1, b as f32 * 0.1);
                out.push([x, y, 0.0]);
                if b < 30 {
                    out.push([x, 0.0, y]);
                    out.push([0.0, x, y]);
                }
            }
        }
        out.extend([[4.0, 3.0, 2.5], [6.5, 1.0, 3.7], [2.0, 5.0, 1.2]]);
        out
    }

    /// The tree's own answer: the nearest stored point and its squared distance.
    fn truth(tree: &ImmutableKdTree<f32, 3>, q: [f32; 3]) -> (usize, f32) {
        let r = tree
            .query(&q)
            .nearest_one::<SquaredEuclidean<f32>>()
            .execute();
        (r.item as usize, r.distance)
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(64))]

        /// Scan points walking in steps from decimetres down to tenths of a millimetre, as
        /// a registration moves them, asked at reaches from 6 m to 0.1 m: every answer is
        /// the tree's, and small steps seldom go to the tree.
        #[test]
        fn every_answer_is_the_trees_and_small_steps_keep_to_the_neighbourhood(
            starts in prop::collection::vec((0.2f32..7.8, 0.2f32..5.8, 0.05f32..3.5), 1..12),
            steps in prop::collection::vec((-1f32..1.0, -1f32..1.0, -1f32..1.0), 20),
            reaches in prop::collection::vec(0.1f64..6.0, 20),
        ) {
            let points = stored();
            let tree = ImmutableKdTree::new_from_slice(&points).unwrap();
            let grid = Grid::new(&points);
            let mut near = Neighbourhoods::new(&tree, &grid, &points, starts.len());
            let mut at: Vec<[f32; 3]> = starts.iter().map(|&(x, y, z)| [x, y, z]).collect();
            for (s, (&(dx, dy, dz), &reach)) in steps.iter().zip(&reaches).enumerate() {
                // Steps shrink geometrically, 0.3 m to 0.1 mm.
                let size = 0.3 * 0.66f32.powi(s as i32);
                for (i, q) in at.iter_mut().enumerate() {
                    *q = [q[0] + size * dx, q[1] + size * dy, q[2] + size * dz];
                    let (k, d2) = truth(&tree, *q);
                    let looked = near.lookups();
                    match near.nearest(i, *q, reach) {
                        Nearest::At(got, got_d2) => {
                            prop_assert_eq!(got_d2.to_bits(), d2.to_bits());
                            prop_assert!(got == k || points[got] == points[k]);
                        }
                        Nearest::Beyond => prop_assert!(f64::from(d2).sqrt() > reach),
                    }
                    // The last steps (a millimetre in all) of a point a quarter metre or
                    // less from a stored one keep to its neighbourhood.
                    if s >= 15 && d2 < 0.25 * 0.25 {
                        prop_assert_eq!(near.lookups(), looked, "step {} of {:?}", s, q);
                    }
                }
            }
        }
    }

    #[test]
    fn a_point_far_from_every_stored_point_is_beyond_a_short_reach_and_found_at_a_long_one() {
        let points = stored();
        let tree = ImmutableKdTree::new_from_slice(&points).unwrap();
        let grid = Grid::new(&points);
        let mut near = Neighbourhoods::new(&tree, &grid, &points, 1);
        let q = [4.0, 3.0, 1.8];
        let (k, d2) = truth(&tree, q);
        // 0.7 m above the floor's nearest point and below the loose point at 2.5 m.
        assert!(f64::from(d2).sqrt() > 0.6);
        assert_eq!(near.nearest(0, q, 6.0), Nearest::At(k, d2));
        let looked = near.lookups();
        // Moved a millimetre: nothing within 0.1 m, and the tree is not asked.
        assert_eq!(near.nearest(0, [4.0, 3.0, 1.801], 0.1), Nearest::Beyond);
        assert_eq!(near.lookups(), looked);
        // Asked again at a long reach, it has to go to the tree.
        let q = [4.0, 3.0, 1.802];
        let (k, d2) = truth(&tree, q);
        assert_eq!(near.nearest(0, q, 6.0), Nearest::At(k, d2));
        assert!(near.lookups() > looked);
    }
}
