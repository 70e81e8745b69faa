//! Farthest point sampling against its brute-force definition.

use flashmix_core::fps::{
    Bounded, BucketScratch, BucketTree, Fixed3, Node, SamplePoint, bucketed_sample,
    farthest_point_sample, quantize_points, scalar_step, two_pass_step,
};
use proptest::prelude::*;

/// The definition, recomputed from scratch at every step: the unpicked point whose
/// nearest picked point is farthest, lowest index on ties. With fewer points than `m`
/// there is nothing to choose: every point in input order, then the sampler's draws with
/// replacement, which only the sampler knows (`pad`).
fn brute_force<P: SamplePoint>(points: &[P], start: usize, m: usize, pad: &[u32]) -> Vec<u32> {
    if points.len() < m {
        let n = points.len() as u32;
        return (0..n).chain(pad[n as usize..].iter().copied()).collect();
    }
    let mut picked = vec![start];
    while picked.len() < m {
        let mut best: Option<(usize, P::Dist)> = None;
        for (i, p) in points.iter().enumerate() {
            if picked.contains(&i) {
                continue;
            }
            let mut nearest = P::FAR;
            for &j in &picked {
                let d = p.dist2(&points[j]);
                if d < nearest {
                    nearest = d;
                }
            }
            if best.is_none_or(|(_, bd)| nearest > bd) {
                best = Some((i, nearest));
            }
        }
        picked.push(best.unwrap().0);
    }
    picked.into_iter().map(|i| i as u32).collect()
}

/// The bucketed sampler with `buckets` buckets of scratch.
fn bucketed<P: Bounded>(points: &[P], start: usize, m: usize, buckets: usize) -> Vec<u32> {
    let n = points.len();
    let mut out = vec![0u32; m];
    let (mut sorted, mut order) = (vec![P::default(); n], vec![0u64; n]);
    let mut md = vec![P::FAR; n];
    let mut b = vec![Node::default(); buckets];
    let scratch = BucketScratch {
        points: &mut sorted,
        order: &mut order,
        min_dist: &mut md,
        nodes: &mut b,
    };
    let k = bucketed_sample(points, start, &mut out, scratch).unwrap();
    assert_eq!(k, m.min(n));
    out
}

/// Continuous coordinates of a LiDAR-like scene: rounding, not ties, is what a box bound
/// could get wrong here.
fn scene() -> impl Strategy<Value = Vec<[f32; 3]>> {
    prop::collection::vec(
        (0.5f32..60.0, 0.0f32..std::f32::consts::TAU, -3.0f32..3.0)
            .prop_map(|(r, a, z)| [r * a.cos(), r * a.sin(), z]),
        1..600,
    )
}

fn cloud() -> impl Strategy<Value = Vec<[f32; 3]>> {
    // Coarse coordinates make exact ties common, which is where orderings differ.
    prop::collection::vec(
        prop::array::uniform3((-20i32..20).prop_map(|v| v as f32 * 0.5)),
        1..120,
    )
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(200))]

    #[test]
    fn f32_equals_brute_force(pts in cloud(), m in 1usize..40, start_seed in any::<usize>()) {
        let start = start_seed % pts.len();
        let mut out = vec![0u32; m];
        let mut md = vec![0f32; pts.len()];
        let k = farthest_point_sample(&pts, start, &mut out, &mut md).unwrap();
        prop_assert_eq!(k, m.min(pts.len()));
        prop_assert_eq!(&out, &brute_force(&pts, start, m, &out));
        if pts.len() >= m {
            let mut sorted = out.clone();
            sorted.sort_unstable();
            sorted.dedup();
            prop_assert_eq!(sorted.len(), m, "indices must be distinct when N >= M");
        } else {
            prop_assert!(out.iter().all(|&i| (i as usize) < pts.len()), "draws are points");
        }
    }

    #[test]
    fn fixed_point_equals_brute_force(pts in cloud(), m in 1usize..40, start_seed in any::<usize>()) {
        let start = start_seed % pts.len();
        let mut q = vec![Fixed3::default(); pts.len()];
        quantize_points(&pts, 0.01, &mut q).unwrap();
        let mut out = vec![0u32; m];
        let mut md = vec![0i32; q.len()];
        farthest_point_sample(&q, start, &mut out, &mut md).unwrap();
        prop_assert_eq!(&out, &brute_force(&q, start, m, &out));
        // Half-metre grid points are exact in centimetres: same picks as f32.
        let mut out_f = vec![0u32; m];
        let mut md_f = vec![0f32; pts.len()];
        farthest_point_sample(&pts, start, &mut out_f, &mut md_f).unwrap();
        prop_assert_eq!(out, out_f);
    }

    #[test]
    fn bucketed_equals_brute_force(
        pts in cloud(), m in 1usize..40, start_seed in any::<usize>(), buckets in 1usize..70,
    ) {
        let start = start_seed % pts.len();
        // The padding of too few points is the plain sampler's, draw for draw.
        let mut pad = vec![0u32; m];
        farthest_point_sample(&pts, start, &mut pad, &mut vec![0f32; pts.len()]).unwrap();
        prop_assert_eq!(bucketed(&pts, start, m, buckets), brute_force(&pts, start, m, &pad));
        let mut q = vec![Fixed3::default(); pts.len()];
        quantize_points(&pts, 0.01, &mut q).unwrap();
        prop_assert_eq!(bucketed(&q, start, m, buckets), brute_force(&q, start, m, &pad));
    }

    #[test]
    fn bucketed_equals_exact_on_scenes(
        pts in scene(), m in 1usize..200, start_seed in any::<usize>(), buckets in 1usize..40,
    ) {
        let start = start_seed % pts.len();
        let mut out = vec![0u32; m];
        let mut md = vec![0f32; pts.len()];
        farthest_point_sample(&pts, start, &mut out, &mut md).unwrap();
        prop_assert_eq!(&bucketed(&pts, start, m, buckets), &out);
        let mut q = vec![Fixed3::default(); pts.len()];
        quantize_points(&pts, 0.01, &mut q).unwrap();
        let mut mdq = vec![0i32; q.len()];
        farthest_point_sample(&q, start, &mut out, &mut mdq).unwrap();
        prop_assert_eq!(bucketed(&q, start, m, buckets), out);
    }

    #[test]
    fn one_tree_samples_every_start_as_a_fresh_sampling_does(
        pts in prop_oneof![scene(), cloud()],
        m in 1usize..160,
        seeds in prop::collection::vec(any::<usize>(), 1..6),
        buckets in 1usize..40,
    ) {
        // Each sampling leaves the scratch's distances and bests behind: the next start
        // must not see them.
        let n = pts.len();
        let (mut sorted, mut order) = (vec![<[f32; 3]>::default(); n], vec![0u64; n]);
        let (mut md, mut b) = (vec![0f32; n], vec![Node::default(); buckets]);
        let scratch = BucketScratch {
            points: &mut sorted,
            order: &mut order,
            min_dist: &mut md,
            nodes: &mut b,
        };
        let mut tree = BucketTree::build(&pts, scratch).unwrap();
        for seed in seeds {
            let start = seed % n;
            let mut out = vec![0u32; m];
            prop_assert_eq!(tree.sample(start, &mut out), Ok(m.min(n)));
            prop_assert_eq!(out, bucketed(&pts, start, m, buckets), "start {}", start);
        }
        prop_assert!(tree.sample(n, &mut [0u32; 4]).is_err(), "a start past the points");
    }

    #[test]
    fn fixed_point_extremes_do_not_overflow(n in 2usize..50) {
        // Opposite corners of the representable cube: the largest squared distance.
        let pts: Vec<Fixed3> = (0..n)
            .map(|i| if i % 2 == 0 { Fixed3([8191; 3]) } else { Fixed3([-8191; 3]) })
            .collect();
        let mut out = vec![0u32; 2];
        let mut md = vec![0i32; n];
        farthest_point_sample(&pts, 0, &mut out, &mut md).unwrap();
        prop_assert_eq!(&out, &vec![0, 1]);
        prop_assert_eq!(bucketed(&pts, 0, 2, 4), out);
        prop_assert_eq!(pts[0].dist2(&pts[1]), 3 * 16382 * 16382);
    }
}

/// What a step's `md` can hold: picked, not yet reached, or a distance (ties common).
fn distance() -> impl Strategy<Value = f32> {
    prop_oneof![
        Just(<[f32; 3]>::PICKED),
        Just(<[f32; 3]>::FAR),
        Just(0.0f32),
        (0i32..50).prop_map(|v| v as f32 * 0.25),
    ]
}

proptest! {
    #[test]
    fn both_f32_steps_give_the_same_distances_and_pick(
        pts in cloud(),
        md in prop::collection::vec(distance(), 120),
        nan in any::<prop::sample::Index>(),
        last in prop::array::uniform3((-20i32..20).prop_map(|v| v as f32 * 0.5)),
    ) {
        // A NaN coordinate as well: its distance never lowers one.
        let mut pts = pts;
        let at = nan.index(pts.len());
        pts[at][1] = f32::NAN;
        let n = pts.len();
        let (mut a, mut b) = (md[..n].to_vec(), md[..n].to_vec());
        let (ia, ib) = (scalar_step(&pts, &mut a, &last), two_pass_step(&pts, &mut b, &last));
        prop_assert_eq!(ia, ib);
        prop_assert_eq!(
            a.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
            b.iter().map(|v| v.to_bits()).collect::<Vec<_>>()
        );
    }
}
