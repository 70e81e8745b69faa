//! The readers on real recordings written by other tools: the nuScenes and Hilti samples
//! in `shared/data` beside the repository root.

use flashmix_host::PosedScan;
use flashmix_host::preprocess::{PreprocessConfig, preprocess};
use flashmix_host::read::pcd;

mod common;
use common::real_data as data;

fn read_all(name: &str) -> Vec<PosedScan> {
    pcd::open(&data(name))
        .unwrap()
        .collect::<Result<Vec<_>, _>>()
        .unwrap()
}

/// Rotations orthonormal, steps between consecutive poses plausible.
fn check_trajectory(scans: &[PosedScan], max_step_m: f64, total: (f64, f64)) {
    let mut length = 0.0;
    for w in scans.windows(2) {
        let step = (w[1].pose.translation.vector - w[0].pose.translation.vector).norm();
        assert!(step < max_step_m, "{}: step of {step:.2} m", w[1].source);
        length += step;
    }
    for s in scans {
        let r = s.pose.rotation.to_rotation_matrix();
        let e = (r.matrix().transpose() * r.matrix() - nalgebra::Matrix3::identity())
            .abs()
            .max();
        assert!(e < 1e-6);
    }
    assert!(
        length > total.0 && length < total.1,
        "trajectory length {length:.1} m"
    );
}

#[test]
fn nuscenes_sample() {
    let scans = read_all("nuscenes-39");
    assert_eq!(scans.len(), 39);
    assert!(scans[0].source.ends_with("0.pcd") && scans[10].source.ends_with("10.pcd"));
    for s in &scans {
        let n = s.scan.points.len();
        assert!((25_000..45_000).contains(&n), "{}: {n} points", s.source);
        assert!(s.scan.intensity.is_none());
        let max_r = s
            .scan
            .points
            .iter()
            .map(|p| (p[0] * p[0] + p[1] * p[1]).sqrt())
            .fold(0.0, f32::max);
        assert!(
            max_r > 30.0 && max_r < 200.0,
            "{}: max range {max_r}",
            s.source
        );
    }
    // About 91 m at 2 Hz keyframes.
    check_trajectory(&scans, 8.0, (80.0, 100.0));
    let (kept, stats) = preprocess(&scans[0].scan.points, &PreprocessConfig::default());
    assert_eq!(stats.input, scans[0].scan.points.len());
    assert!(
        kept.len() > 3_000 && kept.len() < stats.input,
        "{} voxel points",
        kept.len()
    );
}

#[test]
fn hilti_sample() {
    let scans = read_all("hilti-30");
    assert_eq!(scans.len(), 30);
    // Point counts as the PCD headers state them (22096 in the first, 50943 in the last).
    let count = |s: &PosedScan| s.scan.points.len() + s.scan.dropped_non_finite;
    assert_eq!(count(&scans[0]), 22_096);
    assert_eq!(count(&scans[29]), 50_943);
    for s in &scans {
        assert!(
            (15_000..55_000).contains(&count(s)),
            "{}: {} points",
            s.source,
            count(s)
        );
        // Handheld indoors: everything within 60 m.
        assert!(
            s.scan
                .points
                .iter()
                .all(|p| p.iter().all(|v| v.abs() < 60.0)),
            "{}",
            s.source
        );
    }
    // Handheld, about 3.5 m in all.
    check_trajectory(&scans, 1.0, (2.5, 5.0));
}
