//! Log/exp quaternion maps and the error measures.

use flashmix_core::pose::{Pose, Quat};
use proptest::prelude::*;

fn unit_quat() -> impl Strategy<Value = Quat> {
    prop::array::uniform4(-1.0f32..1.0)
        .prop_filter("not too short", |v| {
            v.iter().map(|x| x * x).sum::<f32>() > 0.05
        })
        .prop_map(|v| Quat::new(v[0], v[1], v[2], v[3]).normalized())
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(500))]

    #[test]
    fn exp_inverts_log(q in unit_quat()) {
        let u = q.log();
        let n = (u[0] * u[0] + u[1] * u[1] + u[2] * u[2]).sqrt();
        prop_assert!(n <= std::f32::consts::FRAC_PI_2 + 1e-6, "log on the w >= 0 hemisphere");
        let back = Quat::exp(u);
        prop_assert!(back.w >= 0.0);
        // Same rotation, and the same canonical components to f32 precision.
        prop_assert!(back.angle_deg(&q) < 0.05, "angle {}", back.angle_deg(&q));
        let c = q.canonical();
        for (a, b) in [(back.w, c.w), (back.x, c.x), (back.y, c.y), (back.z, c.z)] {
            prop_assert!((a - b).abs() < 2e-4, "{back:?} vs {c:?}");
        }
    }

    #[test]
    fn log_inverts_exp_on_the_hemisphere(u in prop::array::uniform3(-0.9f32..0.9)) {
        let back = Quat::exp(u).log();
        for k in 0..3 {
            prop_assert!((back[k] - u[k]).abs() < 1e-4, "{u:?} -> {back:?}");
        }
    }

    #[test]
    fn q_and_minus_q_share_log(q in unit_quat()) {
        prop_assert_eq!(q.log(), Quat::new(-q.w, -q.x, -q.y, -q.z).log());
    }

    #[test]
    fn rotation_error_is_symmetric_and_zero_on_equal(a in unit_quat(), b in unit_quat(),
                                                     t in prop::array::uniform3(-50.0f32..50.0)) {
        let (pa, pb) = (Pose::new(t, a), Pose::new([0.0; 3], b));
        prop_assert_eq!(pa.rotation_error_deg(&pb), pb.rotation_error_deg(&pa));
        prop_assert_eq!(pa.translation_error(&pb), pb.translation_error(&pa));
        prop_assert!(pa.rotation_error_deg(&pa) < 0.05);
        prop_assert_eq!(pa.translation_error(&pa), 0.0);
        prop_assert!(pa.rotation_error_deg(&pb) <= 180.0);
    }

    #[test]
    fn rotation_error_matches_the_relative_angle(q in unit_quat(), angle in 0.0f32..3.1) {
        // Rotating by `angle` about any axis gives an error of exactly `angle`.
        let half = angle / 2.0;
        let r = Quat::new(half.cos(), half.sin(), 0.0, 0.0);
        let rq = Quat::from_nalgebra(&(r.to_nalgebra() * q.to_nalgebra()));
        let err = q.angle_deg(&rq);
        prop_assert!((err - angle.to_degrees()).abs() < 0.1, "{err} vs {}", angle.to_degrees());
    }
}

#[test]
fn zero_vector_part_logs_to_zero() {
    assert_eq!(Quat::new(-1.0, 0.0, 0.0, 0.0).log(), [0.0; 3]);
    assert_eq!(Quat::new(1.0, 0.0, 0.0, 0.0).log(), [0.0; 3]);
}
