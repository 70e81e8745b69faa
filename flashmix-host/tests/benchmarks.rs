//! The public benchmark layouts, written here in each publisher's documented format and
//! read back.

use flashmix_host::io::read::benchmarks;
use flashmix_host::io::read::binary::{BinLayout, encode};
use flashmix_host::io::scan::Scan;
use std::fs;
use std::path::Path;

fn scan(k: usize) -> Scan {
    Scan {
        points: vec![[k as f32, 1.0, 2.0], [3.5, -4.0, 0.25], [10.0, 0.0, -1.0]],
        intensity: Some(vec![1.0, 2.0, 3.0]),
        ..Default::default()
    }
}

fn write_scans(dir: &Path, stems: &[u64], layout: BinLayout) {
    fs::create_dir_all(dir).unwrap();
    for (k, s) in stems.iter().enumerate() {
        fs::write(dir.join(format!("{s}.bin")), encode(&scan(k), layout)).unwrap();
    }
}

fn all(it: flashmix_host::io::read::ScanIter) -> Vec<flashmix_host::PosedScan> {
    it.collect::<Result<Vec<_>, _>>().unwrap()
}

fn first_error(r: Result<flashmix_host::io::read::ScanIter, flashmix_host::ReadError>) -> String {
    match r {
        Ok(it) => it
            .filter_map(Result::err)
            .next()
            .expect("an error")
            .to_string(),
        Err(e) => e.to_string(),
    }
}

#[test]
fn oxford_planar_scans_and_ins_by_column_name() {
    let d = tempfile::tempdir().unwrap();
    // Scans at 1.05 s and 1.15 s; INS at 1.0, 1.1, 1.2 s (microseconds).
    write_scans(
        &d.path().join("velodyne_left"),
        &[1_050_000, 1_150_000],
        BinLayout::XyziPlanar,
    );
    fs::create_dir(d.path().join("gps")).unwrap();
    fs::write(
        d.path().join("gps/ins.csv"),
        "timestamp,ins_status,latitude,longitude,altitude,northing,easting,down,utm_zone,velocity_north,velocity_east,velocity_down,roll,pitch,yaw\n\
         1000000,INS_SOLUTION_GOOD,51.7,-1.2,100,5735000.0,620000.0,-100.0,30U,0,0,0,0,0,0\n\
         1100000,INS_SOLUTION_GOOD,51.7,-1.2,100,5735001.0,620000.0,-100.0,30U,0,0,0,0,0,0.2\n\
         1200000,INS_SOLUTION_GOOD,51.7,-1.2,100,5735002.0,620000.0,-100.0,30U,0,0,0,0,0,0.4\n",
    )
    .unwrap();
    let s = all(benchmarks::oxford(d.path(), "velodyne_left").unwrap());
    assert_eq!(s.len(), 2);
    assert_eq!(
        s[1].scan.points[0],
        [1.0, 1.0, 2.0],
        "planar layout decoded"
    );
    assert!(
        (s[0].pose.translation.x - 5_735_000.5).abs() < 1e-6,
        "interpolated northing, f64"
    );
    assert!((s[1].pose.rotation.euler_angles().2 - 0.3).abs() < 1e-9);
    assert_eq!(s[0].scan.timestamp, 1.05);

    // With the SDK's extrinsics in the sequence folder (or beside it), the poses are the
    // LiDAR's: here the INS sits 1 m ahead of the camera and the LiDAR 1 m to its left,
    // turned a quarter.
    let ext = d.path().join("extrinsics");
    fs::create_dir_all(&ext).unwrap();
    fs::write(ext.join("ins.txt"), "1 0 0 0 0 0\n").unwrap();
    fs::write(
        ext.join("velodyne_left.txt"),
        format!("0 1 0 0 0 {}\n", std::f64::consts::FRAC_PI_2),
    )
    .unwrap();
    let lidar = all(benchmarks::oxford(d.path(), "velodyne_left").unwrap());
    for (l, i) in lidar.iter().zip(&s) {
        let want = i.pose
            * nalgebra::Isometry3::new(
                nalgebra::Vector3::new(-1.0, 1.0, 0.0),
                nalgebra::Vector3::z() * std::f64::consts::FRAC_PI_2,
            );
        assert!((l.pose.translation.vector - want.translation.vector).norm() < 1e-9);
        assert!(l.pose.rotation.angle_to(&want.rotation) < 1e-9);
    }
    fs::write(ext.join("ins.txt"), "1 0 nan 0 0 0\n").unwrap();
    let e = benchmarks::oxford(d.path(), "velodyne_left")
        .err()
        .unwrap()
        .to_string();
    assert!(
        e.contains("ins.txt") && e.contains("six finite numbers"),
        "{e}"
    );
    fs::remove_dir_all(&ext).unwrap();

    // A scan after the last INS sample has no pose.
    write_scans(
        &d.path().join("velodyne_left"),
        &[1_050_000, 1_150_000, 1_300_000],
        BinLayout::XyziPlanar,
    );
    let e = first_error(benchmarks::oxford(d.path(), "velodyne_left"));
    assert!(
        e.contains("1300000.bin") && e.contains("no pose at time"),
        "{e}"
    );
}

#[test]
fn oxford_without_a_needed_column() {
    let d = tempfile::tempdir().unwrap();
    write_scans(&d.path().join("velodyne_left"), &[1], BinLayout::XyziPlanar);
    fs::create_dir(d.path().join("gps")).unwrap();
    fs::write(
        d.path().join("gps/ins.csv"),
        "timestamp,northing,easting\n1,2,3\n",
    )
    .unwrap();
    let e = first_error(benchmarks::oxford(d.path(), "velodyne_left"));
    assert!(e.contains("ins.csv:1") && e.contains("'down'"), "{e}");
}

#[test]
fn mulran_ouster_with_global_pose() {
    let d = tempfile::tempdir().unwrap();
    write_scans(
        &d.path().join("sensor_data/Ouster"),
        &[2_000_000_000, 2_500_000_000],
        BinLayout::XyziInterleaved,
    );
    fs::write(
        d.path().join("global_pose.csv"),
        "1900000000,1,0,0,100,0,1,0,200,0,0,1,0\n2600000000,1,0,0,110,0,1,0,200,0,0,1,0\n",
    )
    .unwrap();
    let s = all(benchmarks::mulran(d.path()).unwrap());
    assert_eq!(s.len(), 2);
    assert!((s[0].pose.translation.x - 101.428_571_428).abs() < 1e-6);
    assert_eq!(s[1].scan.points[0], [1.0, 1.0, 2.0]);

    fs::write(
        d.path().join("global_pose.csv"),
        "2600000000,1,0,0,110,0,1,0,200,0,0,1,0\n1900000000,1,0,0,100,0,1,0,200,0,0,1,0\n",
    )
    .unwrap();
    let e = first_error(benchmarks::mulran(d.path()));
    assert!(
        e.contains("global_pose.csv") && e.contains("must increase"),
        "{e}"
    );

    // A NaN time is refused by name (NCLT's reader skips such rows; Mulran's has none).
    fs::write(
        d.path().join("global_pose.csv"),
        "1900000000,1,0,0,100,0,1,0,200,0,0,1,0\nnan,1,0,0,110,0,1,0,200,0,0,1,0\n",
    )
    .unwrap();
    let e = first_error(benchmarks::mulran(d.path()));
    assert!(
        e.contains("global_pose.csv:2") && e.contains("field 1 is not a finite number"),
        "{e}"
    );
}

#[test]
fn nclt_packed_scans_with_ground_truth_and_nan_rows() {
    let d = tempfile::tempdir().unwrap();
    write_scans(
        &d.path().join("velodyne_sync"),
        &[1_326_030_000_500_000],
        BinLayout::Nclt,
    );
    fs::write(
        d.path().join("groundtruth_2012-01-22.csv"),
        "1326030000000000,10,20,-1,0,0,0\n1326030000250000,nan,nan,nan,nan,nan,nan\n1326030001000000,12,20,-1,0,0,0.5\n",
    )
    .unwrap();
    let s = all(benchmarks::nclt(d.path()).unwrap());
    assert_eq!(s.len(), 1);
    assert!((s[0].pose.translation.x - 11.0).abs() < 1e-9);
    let p = s[0].scan.points[1];
    assert!((p[0] - 3.5).abs() < 0.003 && (p[1] + 4.0).abs() < 0.003);
}

#[test]
fn vreloc_frames_with_pose_files() {
    let d = tempfile::tempdir().unwrap();
    let seq = d.path().join("seq-05");
    fs::create_dir(&seq).unwrap();
    for k in 0..2 {
        fs::write(
            seq.join(format!("frame-{k:06}.bin")),
            encode(&scan(k), BinLayout::XyziPlanar),
        )
        .unwrap();
        fs::write(
            seq.join(format!("frame-{k:06}.pose.txt")),
            format!("1 0 0 {k}\n0 1 0 0\n0 0 1 0\n0 0 0 1\n"),
        )
        .unwrap();
    }
    let s = all(benchmarks::vreloc(&seq).unwrap());
    assert_eq!(s.len(), 2);
    assert_eq!(s[1].pose.translation.x, 1.0);
    // Planar, as the reference's `reshape((4, -1))`: the points come back as written.
    assert_eq!(s[1].scan.points, scan(1).points);
    fs::remove_file(seq.join("frame-000001.pose.txt")).unwrap();
    let e = first_error(benchmarks::vreloc(&seq));
    assert!(
        e.contains("frame-000001.bin") && e.contains("no pose"),
        "{e}"
    );
}
