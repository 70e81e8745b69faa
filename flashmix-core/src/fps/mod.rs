//! Farthest point sampling: pick `M` of `N` points, each new one the point farthest from
//! those already picked.
//!
//! One algorithm serves two coordinate types through [`SamplePoint`]:
//! - `[f32; 3]` (metres, f32 squared distances) for boards and hosts with an FPU;
//! - [`Fixed3`] (`i16` fixed point, exact `i32` squared distances) for boards without
//!   fast floats; [`quantize_points`] converts, with a resolution such as 1 cm.
//!
//! The result equals, index for index, the brute-force definition: at each step the
//! unpicked point with the largest distance to its nearest picked point, ties going to
//! the lowest index. Picked points are marked, so indices are distinct whenever
//! `N >= M`, even with duplicate points. When `N < M` there is nothing to choose: as in
//! the reference, every point is kept once in input (voxel) order, `out[k] = k` for
//! `k < N`, and the rest of `out` is drawn from them with replacement. The draws come
//! from a small generator seeded by `start` and `N`, so each pass of a scan (each its
//! own start) pads differently and a board pads exactly as the host does.
//!
//! Two samplers give these picks:
//! - [`farthest_point_sample`], the plain loop: its only working memory is the caller's
//!   `min_dist` slice (one entry per point), and its time is `O(N * M)`;
//! - [`bucketed_sample`], which skips whole kd-tree buckets a pick cannot change
//!   ([`bucketed`]): several times faster on LiDAR scans, for four scratch slices of the
//!   caller's. Its tree does not depend on the start: [`BucketTree`] builds it once and
//!   samples one scan from several starts.

pub mod bucketed;

pub use bucketed::{Bounded, BucketScratch, BucketTree, Node, bucketed_sample, tree_len};

/// Why sampling could not run.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum FpsError {
    /// There are no points to sample from.
    Empty,
    /// The start index is not below the number of points.
    StartOutOfRange {
        /// The start index given.
        start: usize,
        /// The number of points.
        points: usize,
    },
    /// `min_dist` is shorter than the point list.
    ScratchTooSmall {
        /// Entries needed.
        needed: usize,
        /// Entries given.
        given: usize,
    },
    /// A point cannot be represented in fixed point at the requested resolution, or is
    /// not finite.
    CoordinateOutOfRange {
        /// Index of the offending point.
        index: usize,
    },
    /// More points than `u32` indices can name.
    TooManyPoints,
}

/// A point type that farthest point sampling can measure.
pub trait SamplePoint: Copy {
    /// Squared-distance type.
    type Dist: Copy + PartialOrd;
    /// Initial "infinitely far" distance of unpicked points.
    const FAR: Self::Dist;
    /// Marker of picked points, below every real distance.
    const PICKED: Self::Dist;
    /// Squared Euclidean distance.
    fn dist2(&self, other: &Self) -> Self::Dist;

    /// One sampling step: lowers each `md[i]` to the distance from `points[i]` to `last`,
    /// and returns the first index of the largest `md`. The default is one scalar pass
    /// ([`scalar_step`]); a type may give a faster loop with the same result.
    #[inline]
    fn step(points: &[Self], md: &mut [Self::Dist], last: &Self) -> usize {
        scalar_step(points, md, last)
    }
}

/// [`SamplePoint::step`] as one scalar pass.
#[inline]
pub fn scalar_step<P: SamplePoint>(points: &[P], md: &mut [P::Dist], last: &P) -> usize {
    let mut best = 0usize;
    let mut best_d = P::PICKED;
    for (i, (p, d)) in points.iter().zip(md.iter_mut()).enumerate() {
        let nd = p.dist2(last);
        if nd < *d {
            *d = nd;
        }
        if *d > best_d {
            best_d = *d;
            best = i;
        }
    }
    best
}

/// [`SamplePoint::step`] for `f32` points as two vectorisable passes, as for [`Fixed3`]:
/// the distances (`PICKED`, zero or more, never NaN: a NaN distance never lowers one)
/// order as their bits do as `i32`, so the largest is an integer maximum. The result
/// equals [`scalar_step`]'s.
#[inline]
pub fn two_pass_step(points: &[[f32; 3]], md: &mut [f32], last: &[f32; 3]) -> usize {
    for (p, d) in points.iter().zip(md.iter_mut()) {
        let nd = p.dist2(last);
        *d = if nd < *d { nd } else { *d };
    }
    let key = |d: &f32| d.to_bits() as i32;
    let best = md.iter().map(key).max().unwrap_or(0);
    md.iter().position(|d| key(d) == best).unwrap_or(0)
}

impl SamplePoint for [f32; 3] {
    type Dist = f32;
    const FAR: f32 = f32::INFINITY;
    const PICKED: f32 = -1.0;
    #[inline(always)]
    fn dist2(&self, o: &Self) -> f32 {
        let (dx, dy, dz) = (self[0] - o[0], self[1] - o[1], self[2] - o[2]);
        dx * dx + dy * dy + dz * dz
    }

    /// [`two_pass_step`] where the CPU has vector units (1.2x faster FPS on x86-64); the
    /// one scalar pass elsewhere, where it takes fewer instructions (2.5 % fewer on a
    /// Cortex-M7).
    #[inline]
    fn step(points: &[Self], md: &mut [f32], last: &Self) -> usize {
        if cfg!(any(target_arch = "x86_64", target_arch = "aarch64")) {
            two_pass_step(points, md, last)
        } else {
            scalar_step(points, md, last)
        }
    }
}

/// Largest absolute fixed-point coordinate: differences then stay within 15 bits and a
/// squared distance (three squares) within `i32`.
pub const FIXED_LIMIT: i16 = 8191;

/// A point in `i16` fixed point (`coordinate / resolution`, within [`FIXED_LIMIT`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Fixed3(pub [i16; 3]);

impl SamplePoint for Fixed3 {
    type Dist = i32;
    const FAR: i32 = i32::MAX;
    const PICKED: i32 = -1;
    #[inline(always)]
    fn dist2(&self, o: &Self) -> i32 {
        let d = |a: i16, b: i16| {
            let x = a as i32 - b as i32;
            x * x
        };
        d(self.0[0], o.0[0]) + d(self.0[1], o.0[1]) + d(self.0[2], o.0[2])
    }

    /// Integer distances allow two vectorisable passes (update, then maximum) and a
    /// search for its first position; the result equals the scalar pass.
    #[inline]
    fn step(points: &[Self], md: &mut [i32], last: &Self) -> usize {
        for (p, d) in points.iter().zip(md.iter_mut()) {
            *d = (*d).min(p.dist2(last));
        }
        let best_d = md.iter().copied().max().unwrap_or(Self::PICKED);
        md.iter().position(|&d| d == best_d).unwrap_or(0)
    }
}

/// Converts points to fixed point, rounding `coordinate / resolution_m`. Fails on a
/// non-finite coordinate or one beyond `FIXED_LIMIT * resolution_m` (81.91 m at 1 cm).
pub fn quantize_points(
    points: &[[f32; 3]],
    resolution_m: f32,
    out: &mut [Fixed3],
) -> Result<(), FpsError> {
    if out.len() < points.len() {
        return Err(FpsError::ScratchTooSmall {
            needed: points.len(),
            given: out.len(),
        });
    }
    let limit = FIXED_LIMIT as f32;
    for (index, (p, o)) in points.iter().zip(out.iter_mut()).enumerate() {
        let mut q = [0i16; 3];
        for (qc, &c) in q.iter_mut().zip(p) {
            let v = libm::roundf(c / resolution_m);
            if !v.is_finite() || v.abs() > limit {
                return Err(FpsError::CoordinateOutOfRange { index });
            }
            *qc = v as i16;
        }
        *o = Fixed3(q);
    }
    Ok(())
}

/// Farthest point sampling of `out.len()` indices from `points`, starting at `start`.
///
/// `min_dist` must hold at least `points.len()` entries; its contents on return are the
/// squared distance of every point to the picked set (`P::PICKED` for picked points).
/// Returns the number of distinct points picked, `min(N, M)`; with fewer points than
/// `out.len()` the rest of `out` draws from them (see the module's documentation).
pub fn farthest_point_sample<P: SamplePoint>(
    points: &[P],
    start: usize,
    out: &mut [u32],
    min_dist: &mut [P::Dist],
) -> Result<usize, FpsError> {
    let n = points.len();
    check(n, start, min_dist.len())?;
    let md = &mut min_dist[..n];
    if let Some(all) = keep_all(n, start, out) {
        md.fill(P::PICKED);
        return Ok(all);
    }
    let Some((first, rest)) = out.split_first_mut() else {
        return Ok(0);
    };
    md.fill(P::FAR);
    md[start] = P::PICKED;
    *first = start as u32;
    let picked = rest.len() + 1;
    let mut last = points[start];
    for slot in rest.iter_mut() {
        let best = P::step(points, md, &last);
        md[best] = P::PICKED;
        last = points[best];
        *slot = best as u32;
    }
    Ok(picked)
}

/// The checks both samplers make of `n` points, a start and `scratch` entries per point.
fn check(n: usize, start: usize, scratch: usize) -> Result<(), FpsError> {
    if n == 0 {
        return Err(FpsError::Empty);
    }
    if start >= n {
        return Err(FpsError::StartOutOfRange { start, points: n });
    }
    if scratch < n {
        return Err(FpsError::ScratchTooSmall {
            needed: n,
            given: scratch,
        });
    }
    if u32::try_from(n).is_err() {
        return Err(FpsError::TooManyPoints);
    }
    Ok(())
}

/// For `n` points fewer than `out.len()`: every point once in input order, then draws
/// with replacement (see the module's documentation). `None` when there are enough
/// points to sample.
fn keep_all(n: usize, start: usize, out: &mut [u32]) -> Option<usize> {
    if n >= out.len() {
        return None;
    }
    let (all, extra) = out.split_at_mut(n);
    for (k, o) in all.iter_mut().enumerate() {
        *o = k as u32;
    }
    let mut state = (start as u64) << 32 | n as u64;
    for o in extra {
        // SplitMix64: a well-mixed 64-bit draw from a counter; the multiply-shift maps
        // its high 32 bits onto 0..n without a division.
        state = state.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = state;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^= z >> 31;
        *o = (((z >> 32) * n as u64) >> 32) as u32;
    }
    Some(n)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn picks_the_far_corner_second() {
        // After the far corner (2), point 3 (5 from the start, 25 from 2) beats point 1 (1).
        let pts = [
            [0.0, 0.0, 0.0],
            [1.0, 0.0, 0.0],
            [5.0, 5.0, 0.0],
            [2.0, 1.0, 0.0],
        ];
        let mut out = [0u32; 3];
        let mut md = [0f32; 4];
        assert_eq!(farthest_point_sample(&pts, 0, &mut out, &mut md), Ok(3));
        assert_eq!(out, [0, 2, 3]);
    }

    #[test]
    fn too_few_points_keep_input_order_then_draw_with_replacement() {
        let pts: [[f32; 3]; 5] = core::array::from_fn(|i| [i as f32, 0.0, 0.0]);
        let mut md = [0f32; 5];
        let mut seen = [0usize; 5];
        let mut pads = [[0u32; 59]; 2];
        for (start, pad) in pads.iter_mut().enumerate() {
            let mut out = [u32::MAX; 64];
            assert_eq!(farthest_point_sample(&pts, start, &mut out, &mut md), Ok(5));
            assert_eq!(out[..5], [0, 1, 2, 3, 4]);
            assert!(md.iter().all(|&d| d == <[f32; 3] as SamplePoint>::PICKED));
            for &i in &out[5..] {
                seen[i as usize] += 1;
            }
            pad.copy_from_slice(&out[5..]);
            // The same start pads the same way.
            let mut again = [0u32; 64];
            farthest_point_sample(&pts, start, &mut again, &mut md).unwrap();
            assert_eq!(again, out);
        }
        // Draws cover every point (118 draws of 5: each expected 23.6 times), and
        // another start draws another padding.
        assert!(seen.iter().all(|&c| (10..=40).contains(&c)), "{seen:?}");
        assert_ne!(pads[0], pads[1]);
    }

    #[test]
    fn duplicates_still_give_distinct_indices() {
        let pts = [[1.0f32, 1.0, 1.0]; 4];
        let mut out = [0u32; 4];
        let mut md = [0f32; 4];
        farthest_point_sample(&pts, 2, &mut out, &mut md).unwrap();
        assert_eq!(out, [2, 0, 1, 3]);
    }

    #[test]
    fn errors_instead_of_panics() {
        let mut out = [0u32; 2];
        let mut md = [0f32; 1];
        let none: [[f32; 3]; 0] = [];
        assert_eq!(
            farthest_point_sample(&none, 0, &mut out, &mut md),
            Err(FpsError::Empty)
        );
        let one = [[0.0f32; 3]];
        assert_eq!(
            farthest_point_sample(&one, 1, &mut out, &mut md),
            Err(FpsError::StartOutOfRange {
                start: 1,
                points: 1
            })
        );
        let two = [[0.0f32; 3]; 2];
        assert_eq!(
            farthest_point_sample(&two, 0, &mut out, &mut md),
            Err(FpsError::ScratchTooSmall {
                needed: 2,
                given: 1
            })
        );
    }

    #[test]
    fn fixed_point_rejects_far_and_nan_points() {
        let mut out = [Fixed3::default(); 2];
        assert!(quantize_points(&[[81.0, 0.0, 0.0]], 0.01, &mut out).is_ok());
        assert_eq!(
            quantize_points(&[[0.0; 3], [90.0, 0.0, 0.0]], 0.01, &mut out),
            Err(FpsError::CoordinateOutOfRange { index: 1 })
        );
        assert_eq!(
            quantize_points(&[[f32::NAN, 0.0, 0.0]], 0.01, &mut out),
            Err(FpsError::CoordinateOutOfRange { index: 0 })
        );
    }
}
