//! k-nearest-neighbour queries over one scan, shared by the backbones (kiddo kd-tree).

use kiddo::{ImmutableKdTree, SquaredEuclidean};
use std::num::NonZero;

/// A kd-tree over a scan's points.
pub struct Knn<'a> {
    points: &'a [[f32; 3]],
    tree: Option<ImmutableKdTree<f32, 3>>,
}

impl<'a> Knn<'a> {
    /// Indexes `points`.
    pub fn new(points: &'a [[f32; 3]]) -> Self {
        Knn {
            points,
            tree: ImmutableKdTree::new_from_slice(points).ok(),
        }
    }

    /// The `k` nearest points to `p` (the point itself included when it is in the scan),
    /// nearest first, as `(index, squared distance)`, into `out`.
    pub fn nearest(&self, p: &[f32; 3], k: usize, out: &mut Vec<(u32, f32)>) {
        out.clear();
        let Some(tree) = &self.tree else { return };
        let k = NonZero::new(k.min(self.points.len())).unwrap_or(NonZero::<usize>::MIN);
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
