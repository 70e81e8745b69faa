//! The readers on real recordings written by other tools: the shipped SensorsCalibration
//! frames (`data/sensorscalib-5`, always here), and the nuScenes and Hilti samples we may
//! not ship (found through `flashmix_tests::data::external`, skipped where absent).

use flashmix_host::PosedScan;
use flashmix_host::io::read::pcd;
use flashmix_host::stages::preprocess::{PreprocessConfig, preprocess};
use flashmix_tests::data;
use std::path::Path;

fn read_all(dir: &Path) -> Vec<PosedScan> {
    pcd::open(dir)
        .unwrap()
        .collect::<Result<Vec<_>, _>>()
        .unwrap()
}

/// The published frame as its tool wrote it: `binary_compressed`, fields `x y z
/// intensity ring timestamp` (a u16 and an f64 among the f32s), 80 787 points.
#[test]
fn sensorscalib_binary_compressed_frame() {
    let scan = pcd::read_pcd(&data::shipped("sensorscalib-5/original.pcd")).unwrap();
    assert_eq!(scan.points.len() + scan.dropped_non_finite, 80_787);
    assert!(
        scan.points.len() > 70_000,
        "{} finite points",
        scan.points.len()
    );
    let intensity = scan
        .intensity
        .as_ref()
        .expect("the intensity field is read");
    assert_eq!(intensity.len(), scan.points.len());
    // A car's roof LiDAR: points all round, near ones and far ones, the ground below.
    let ranges: Vec<f32> = scan
        .points
        .iter()
        .map(|p| (p[0] * p[0] + p[1] * p[1]).sqrt())
        .collect();
    let far = ranges.iter().filter(|r| **r > 50.0).count();
    let near = ranges.iter().filter(|r| **r < 10.0).count();
    assert!(far > 20_000 && near > 5_000, "{far} far, {near} near");
    for quadrant in 0..4 {
        let n = scan
            .points
            .iter()
            .filter(|p| (p[1].atan2(p[0]).to_degrees() + 180.0) as usize / 90 == quadrant)
            .count();
        assert!(n > 5_000, "quadrant {quadrant}: {n} points");
    }
    // The thinned copy of this frame keeps points of the original, unchanged.
    let thin = pcd::read_pcd(&data::shipped("sensorscalib-5/clouds/0.pcd")).unwrap();
    let orig: std::collections::HashSet<[u32; 3]> =
        scan.points.iter().map(|p| p.map(f32::to_bits)).collect();
    assert!(
        thin.points
            .iter()
            .all(|p| orig.contains(&p.map(f32::to_bits)))
    );
}

/// The shipped sequence: five frames with their poses (the car stands still: 0.3 mm).
#[test]
fn sensorscalib_sequence() {
    let scans = read_all(&data::shipped("sensorscalib-5"));
    // Point counts as the headers state them.
    let counts: Vec<usize> = scans.iter().map(|s| s.scan.points.len()).collect();
    assert_eq!(counts, [22_328, 22_272, 22_320, 22_318, 22_270]);
    assert!(scans[4].source.ends_with("4.pcd"));
    check_trajectory(&scans, 0.01, (1e-4, 1e-3));
    let (kept, stats) = preprocess(&scans[0].scan.points, &PreprocessConfig::default());
    assert_eq!(stats.input, 22_328);
    assert!(kept.len() > 5_000, "{} voxel points", kept.len());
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
    let Some(dir) = data::external("nuscenes_sample", "nuscenes-39") else {
        return;
    };
    let scans = read_all(&dir);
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
    let Some(dir) = data::external("hilti_sample", "hilti-30") else {
        return;
    };
    let scans = read_all(&dir);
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
