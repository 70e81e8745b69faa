//! Training losses. The pose loss of the reference: mean L1 on the centred translation
//! plus a weighted mean L1 on the log-quaternion; with regions, a cross-entropy on the
//! region logits.

use flashmix_core::model::HEAD_OUT;

/// Pose L1 loss of the head outputs `out` (`B x stride`: translation, log-quaternion,
/// then anything else) against `target` (`B x 6`): `mean |t - t*| + w * mean |log q -
/// log q*|`, each mean over `B x 3` values. Returns the loss and its gradient with
/// respect to `out` (zero beyond the pose columns).
pub fn pose_l1(out: &[f32], target: &[f32], stride: usize, rot_weight: f32) -> (f32, Vec<f32>) {
    let b = target.len() / HEAD_OUT;
    let n = (3 * b).max(1) as f32;
    let mut loss = 0.0f32;
    let mut grad = vec![0.0; out.len()];
    for (s, t) in target.chunks_exact(HEAD_OUT).enumerate() {
        for (k, t) in t.iter().enumerate() {
            let w = if k < 3 { 1.0 } else { rot_weight };
            let diff = out[s * stride + k] - t;
            loss += w * diff.abs() / n;
            grad[s * stride + k] = w * diff.signum() / n;
        }
    }
    (loss, grad)
}

/// Mean cross-entropy of the region logits (columns `6..stride` of `out`, `B x stride`)
/// against target distributions `target` (`B x K`, each summing to 1), times `weight`;
/// its gradient is added into `grad` (same layout as `out`).
pub fn region_cross_entropy(
    out: &[f32],
    target: &[f32],
    stride: usize,
    weight: f32,
    grad: &mut [f32],
) -> f32 {
    let k = stride - HEAD_OUT;
    let b = (target.len() / k.max(1)).max(1) as f32;
    let mut loss = 0.0;
    for (s, q) in target.chunks_exact(k).enumerate() {
        let z = &out[s * stride + HEAD_OUT..(s + 1) * stride];
        let top = z.iter().fold(f32::NEG_INFINITY, |a, &v| a.max(v));
        let sum: f32 = z.iter().map(|v| (v - top).exp()).sum();
        let log_sum = top + sum.ln();
        let g = &mut grad[s * stride + HEAD_OUT..(s + 1) * stride];
        for ((gv, &zv), &qv) in g.iter_mut().zip(z).zip(q) {
            loss += weight * qv * (log_sum - zv) / b;
            *gv += weight * ((zv - log_sum).exp() - qv) / b;
        }
    }
    loss
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn value_and_gradient() {
        let out = [1.0, 2.0, 3.0, 0.1, 0.2, 0.3, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0];
        let tgt = [0.0, 2.5, 3.0, 0.0, 0.0, 0.0, 1.0, 1.0, 1.0, 0.1, 0.1, 0.1];
        let (l, g) = pose_l1(&out, &tgt, 6, 10.0);
        // translation |.|: 1 + 0.5 + 0 + 3 = 4.5 over 6; rotation 0.6 + 0.3 over 6, x10
        assert!((l - (4.5 / 6.0 + 10.0 * 0.9 / 6.0)).abs() < 1e-5);
        // Finite differences away from the kinks.
        for k in [0, 1, 3, 6, 9] {
            let mut p = out;
            p[k] += 1e-3;
            let (lp, _) = pose_l1(&p, &tgt, 6, 10.0);
            assert!(((lp - l) / 1e-3 - g[k]).abs() < 1e-2, "component {k}");
        }
    }

    #[test]
    fn pose_loss_skips_the_region_columns() {
        // Stride 8: two region logits after each pose, which the pose loss ignores.
        let out = [1.0, 2.0, 3.0, 0.1, 0.2, 0.3, 5.0, -5.0];
        let tgt = [0.0, 2.0, 3.0, 0.1, 0.2, 0.3];
        let (l, g) = pose_l1(&out, &tgt, 8, 10.0);
        assert!((l - 1.0 / 3.0).abs() < 1e-6);
        assert_eq!(&g[6..], &[0.0, 0.0]);
    }

    #[test]
    fn cross_entropy_value_and_gradient() {
        // Two samples, three regions each after the six pose columns.
        let mut out = vec![0.0f32; 18];
        out[6..9].copy_from_slice(&[1.0, 2.0, 0.5]);
        out[15..18].copy_from_slice(&[-1.0, 0.0, 3.0]);
        let target = [0.0, 1.0, 0.0, 1.0, 0.0, 0.0];
        let mut g = vec![0.0; 18];
        let l = region_cross_entropy(&out, &target, 9, 2.0, &mut g);
        let ce = |z: &[f32], y: usize| {
            let s: f32 = z.iter().map(|v| v.exp()).sum();
            s.ln() - z[y]
        };
        let want = 2.0 * (ce(&out[6..9], 1) + ce(&out[15..18], 0)) / 2.0;
        assert!((l - want).abs() < 1e-5, "{l} vs {want}");
        assert!(g[..6].iter().all(|&v| v == 0.0));
        for k in [6, 7, 8, 15, 16, 17] {
            let mut p = out.clone();
            p[k] += 1e-3;
            let lp = region_cross_entropy(&p, &target, 9, 2.0, &mut [0.0; 18]);
            assert!(((lp - l) / 1e-3 - g[k]).abs() < 1e-2, "logit {k}");
        }
        // The gradient of each sample's logits sums to zero (softmax minus one-hot).
        assert!(g[6..9].iter().sum::<f32>().abs() < 1e-6);
    }
}
