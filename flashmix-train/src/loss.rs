//! Training losses. The pose loss of the reference: mean L1 on the centred translation
//! plus a weighted mean L1 on the log-quaternion.

/// Pose L1 loss of `out` (`B x 6`: translation, log-quaternion) against `target` (same
/// layout): `mean |t - t*| + w * mean |log q - log q*|`, each mean over `B x 3` values.
/// Returns the loss and its gradient with respect to `out`.
pub fn pose_l1(out: &[f32], target: &[f32], rot_weight: f32) -> (f32, Vec<f32>) {
    let b = out.len() / 6;
    let n = (3 * b).max(1) as f32;
    let mut loss = 0.0f32;
    let mut grad = vec![0.0; out.len()];
    for (k, (o, t)) in out.iter().zip(target).enumerate() {
        let w = if k % 6 < 3 { 1.0 } else { rot_weight };
        let diff = o - t;
        loss += w * diff.abs() / n;
        grad[k] = w * diff.signum() / n;
    }
    (loss, grad)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn value_and_gradient() {
        let out = [1.0, 2.0, 3.0, 0.1, 0.2, 0.3, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0];
        let tgt = [0.0, 2.5, 3.0, 0.0, 0.0, 0.0, 1.0, 1.0, 1.0, 0.1, 0.1, 0.1];
        let (l, g) = pose_l1(&out, &tgt, 10.0);
        // translation |.|: 1 + 0.5 + 0 + 3 = 4.5 over 6; rotation 0.6 + 0.3 over 6, x10
        assert!((l - (4.5 / 6.0 + 10.0 * 0.9 / 6.0)).abs() < 1e-5);
        // Finite differences away from the kinks.
        for k in [0, 1, 3, 6, 9] {
            let mut p = out;
            p[k] += 1e-3;
            let (lp, _) = pose_l1(&p, &tgt, 10.0);
            assert!(((lp - l) / 1e-3 - g[k]).abs() < 1e-2, "component {k}");
        }
    }
}
