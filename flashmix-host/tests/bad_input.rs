//! Readers on damaged and inconsistent input: typed errors naming the file, or counted
//! drops; never a panic, never a wrong pairing.

use flashmix_host::ReadError;
use flashmix_host::io::read::{kitti, pcd};
use flashmix_host::io::scan::Scan;
use std::fs;
use std::path::Path;

fn kitti_dir(n: usize) -> tempfile::TempDir {
    let d = tempfile::tempdir().unwrap();
    fs::create_dir(d.path().join("velodyne")).unwrap();
    let mut poses = String::new();
    for i in 0..n {
        let scan = Scan {
            points: vec![[i as f32, 1.0, 2.0], [3.0, 4.0, 5.0]],
            intensity: Some(vec![0.5, 0.25]),
            ..Default::default()
        };
        kitti::write_bin(&d.path().join(format!("velodyne/{i:06}.bin")), &scan).unwrap();
        poses.push_str(&format!("1 0 0 {i} 0 1 0 0 0 0 1 0\n"));
    }
    fs::write(d.path().join("poses.txt"), poses).unwrap();
    d
}

fn err_of(r: Result<flashmix_host::io::read::ScanIter, ReadError>) -> String {
    match r {
        Ok(it) => it
            .filter_map(Result::err)
            .map(|e| e.to_string())
            .next()
            .expect("an error"),
        Err(e) => e.to_string(),
    }
}

#[test]
fn kitti_round_trip_with_calibration() {
    let d = kitti_dir(3);
    // Tr: a 90 degree yaw and an offset; LiDAR poses are Tr^-1 P Tr.
    fs::write(
        d.path().join("calib.txt"),
        "P0: 1 0 0 0 0 1 0 0 0 0 1 0\nTr: 0 -1 0 0.5 1 0 0 0 0 0 1 0\n",
    )
    .unwrap();
    let scans: Vec<_> = kitti::open(d.path())
        .unwrap()
        .collect::<Result<_, _>>()
        .unwrap();
    assert_eq!(scans.len(), 3);
    assert_eq!(scans[2].scan.points[0], [2.0, 1.0, 2.0]);
    assert_eq!(scans[2].scan.intensity.as_deref(), Some(&[0.5, 0.25][..]));
    // Camera moved +2 in x; in the LiDAR frame (x_cam = -y_lidar... ) that is -2 in y.
    let t = scans[2].pose.translation.vector;
    assert!(
        (t - nalgebra::Vector3::new(0.0, -2.0, 0.0)).norm() < 1e-9,
        "{t:?}"
    );
}

#[test]
fn kitti_truncated_scan_names_the_file() {
    let d = kitti_dir(3);
    let f = d.path().join("velodyne/000001.bin");
    let bytes = fs::read(&f).unwrap();
    fs::write(&f, &bytes[..bytes.len() - 3]).unwrap();
    let e = err_of(kitti::open(d.path()));
    assert!(
        e.contains("000001.bin") && e.contains("not a whole number"),
        "{e}"
    );
}

#[test]
fn kitti_nan_points_are_dropped_and_counted() {
    let d = kitti_dir(1);
    let scan = Scan {
        points: vec![
            [f32::NAN, 0.0, 0.0],
            [1.0, 2.0, 3.0],
            [0.0, f32::INFINITY, 0.0],
        ],
        intensity: Some(vec![1.0, 2.0, 3.0]),
        ..Default::default()
    };
    kitti::write_bin(&d.path().join("velodyne/000000.bin"), &scan).unwrap();
    let s = kitti::open(d.path()).unwrap().next().unwrap().unwrap();
    assert_eq!(s.scan.points, vec![[1.0, 2.0, 3.0]]);
    assert_eq!(s.scan.intensity, Some(vec![2.0]));
    assert_eq!(s.scan.dropped_non_finite, 2);
}

#[test]
fn kitti_missing_and_extra_poses() {
    let d = kitti_dir(3);
    fs::write(d.path().join("poses.txt"), "1 0 0 0 0 1 0 0 0 0 1 0\n").unwrap();
    let e = err_of(kitti::open(d.path()));
    assert!(
        e.contains("poses.txt") && e.contains("1 poses for 3 scans"),
        "{e}"
    );
    fs::remove_file(d.path().join("poses.txt")).unwrap();
    assert!(err_of(kitti::open(d.path())).contains("every scan needs a pose"));
}

#[test]
fn kitti_unsorted_timestamps() {
    let d = kitti_dir(3);
    fs::write(d.path().join("times.txt"), "0.0\n0.2\n0.1\n").unwrap();
    let e = err_of(kitti::open(d.path()));
    assert!(
        e.contains("times.txt:3") && e.contains("must not decrease"),
        "{e}"
    );
}

#[test]
fn times_and_pose_entries_must_be_finite_and_messages_stay_short() {
    let d = kitti_dir(3);
    for bad in ["nan", "inf", "-inf"] {
        fs::write(d.path().join("times.txt"), format!("0.0\n{bad}\n0.2\n")).unwrap();
        let e = err_of(kitti::open(d.path()));
        assert!(
            e.contains("times.txt:2") && e.contains("is not a finite number"),
            "{e}"
        );
    }
    fs::remove_file(d.path().join("times.txt")).unwrap();
    // A 100 kB word in a pose line is quoted by its first 40 characters.
    let huge = "7".repeat(50_000) + &"x".repeat(50_000);
    fs::write(
        d.path().join("poses.txt"),
        format!("1 0 0 0 0 1 0 0 0 0 1 0\n1 0 0 {huge} 0 1 0 0 0 0 1 0\n1 0 0 0 0 1 0 0 0 0 1 0\n"),
    )
    .unwrap();
    let e = err_of(kitti::open(d.path()));
    assert!(
        e.contains("poses.txt:2") && e.contains("is not a number") && e.len() < 300,
        "{} bytes: {}",
        e.len(),
        &e[..e.len().min(300)]
    );
}

#[test]
fn a_broken_calibration_link_is_an_error_not_an_identity() {
    let d = kitti_dir(2);
    std::os::unix::fs::symlink(d.path().join("gone.txt"), d.path().join("calib.txt")).unwrap();
    let e = err_of(kitti::open(d.path()));
    assert!(e.contains("calib.txt"), "{e}");
    fs::remove_file(d.path().join("calib.txt")).unwrap();
    let (a, b) = (d.path().join("calib.txt"), d.path().join("loop.txt"));
    std::os::unix::fs::symlink(&b, &a).unwrap();
    std::os::unix::fs::symlink(&a, &b).unwrap();
    let e = err_of(kitti::open(d.path()));
    assert!(e.contains("calib.txt"), "{e}");
}

fn pcd_ascii(path: &Path, header_points: usize, rows: &[&str]) {
    let text = format!(
        "# .PCD v0.7\nVERSION 0.7\nFIELDS x y z intensity\nSIZE 4 4 4 4\nTYPE F F F F\nCOUNT 1 1 1 1\n\
         WIDTH {header_points}\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {header_points}\nDATA ascii\n{}\n",
        rows.join("\n")
    );
    fs::write(path, text).unwrap();
}

#[test]
fn pcd_ascii_with_per_scan_and_sequence_poses() {
    let d = tempfile::tempdir().unwrap();
    pcd_ascii(&d.path().join("0.pcd"), 2, &["1 2 3 0.5", "4 5 6 0.25"]);
    pcd_ascii(&d.path().join("1.pcd"), 1, &["7 8 9 1"]);
    fs::write(
        d.path().join("poses.txt"),
        "0 1 2 3 0 0 0 1\n1 1 2 3 0 0 0 1\n",
    )
    .unwrap();
    let scans: Vec<_> = pcd::open(d.path())
        .unwrap()
        .collect::<Result<_, _>>()
        .unwrap();
    assert_eq!(scans[0].scan.points, vec![[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]]);
    assert_eq!(scans[0].scan.intensity, Some(vec![0.5, 0.25]));
    assert_eq!(scans[1].pose.translation.vector.x, 1.0);

    // Per-scan pose files instead; one missing is named.
    fs::remove_file(d.path().join("poses.txt")).unwrap();
    fs::create_dir(d.path().join("poses")).unwrap();
    fs::write(
        d.path().join("poses/0.txt"),
        "1 0 0 0\n0 1 0 0\n0 0 1 0\n0 0 0 1\n",
    )
    .unwrap();
    let e = err_of(pcd::open(d.path()));
    assert!(e.contains("1.pcd") && e.contains("no pose"), "{e}");
}

#[test]
fn a_pose_file_without_its_scan_is_named() {
    let d = tempfile::tempdir().unwrap();
    pcd_ascii(&d.path().join("0.pcd"), 1, &["1 2 3 0.5"]);
    fs::create_dir(d.path().join("poses")).unwrap();
    let identity = "1 0 0 0\n0 1 0 0\n0 0 1 0\n0 0 0 1\n";
    fs::write(d.path().join("poses/0.txt"), identity).unwrap();
    assert_eq!(pcd::open(d.path()).unwrap().count(), 1);
    // Scan 1 was deleted; its pose file stayed.
    fs::write(d.path().join("poses/1.txt"), identity).unwrap();
    let e = err_of(pcd::open(d.path()));
    assert!(
        e.contains("1.txt") && e.contains("a pose without its scan"),
        "{e}"
    );
}

#[test]
fn a_pose_path_that_is_a_directory_is_named_as_one() {
    let d = tempfile::tempdir().unwrap();
    pcd_ascii(&d.path().join("0.pcd"), 1, &["1 2 3 0.5"]);
    pcd_ascii(&d.path().join("1.pcd"), 1, &["1 2 3 0.5"]);
    fs::create_dir_all(d.path().join("poses/1.txt")).unwrap();
    fs::write(
        d.path().join("poses/0.txt"),
        "1 0 0 0\n0 1 0 0\n0 0 1 0\n0 0 0 1\n",
    )
    .unwrap();
    let e = err_of(pcd::open(d.path()));
    assert!(
        e.contains("1.txt is a directory, not a file") && !e.contains("does not exist"),
        "{e}"
    );
    fs::remove_dir(d.path().join("poses/1.txt")).unwrap();
    let e = err_of(pcd::open(d.path()));
    assert!(e.contains("1.txt does not exist"), "{e}");
}

#[test]
fn pcd_header_that_lies_about_its_size() {
    let d = tempfile::tempdir().unwrap();
    pcd_ascii(&d.path().join("0.pcd"), 5, &["1 2 3 0.5", "4 5 6 0.25"]);
    fs::write(d.path().join("poses.txt"), "0 0 0 0 0 0 0 1\n").unwrap();
    let e = err_of(pcd::open(d.path()));
    assert!(e.contains("0.pcd"), "{e}");
}

/// A PCD of `held` points (x, y, z as f32) whose header declares `declared`, in `data`
/// (`binary`, or `binary_compressed` with LZF literal runs and, unless given, the
/// true unpacked size).
fn pcd_binary(path: &Path, data: &str, declared: u64, held: usize, unpacked: Option<u32>) {
    let mut out = format!(
        "# .PCD v0.7\nVERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\n\
         WIDTH {declared}\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {declared}\nDATA {data}\n"
    )
    .into_bytes();
    // Binary is point by point; compressed is field by field.
    let value = |field: usize, i: usize| (10 * field + i) as f32;
    let mut raw = Vec::new();
    if data == "binary" {
        (0..held).for_each(|i| (0..3).for_each(|f| raw.extend(value(f, i).to_le_bytes())));
        out.extend(raw);
    } else {
        (0..3).for_each(|f| (0..held).for_each(|i| raw.extend(value(f, i).to_le_bytes())));
        let mut packed = Vec::new();
        for run in raw.chunks(32) {
            packed.push(run.len() as u8 - 1);
            packed.extend(run);
        }
        out.extend((packed.len() as u32).to_le_bytes());
        out.extend(unpacked.unwrap_or(raw.len() as u32).to_le_bytes());
        out.extend(packed);
    }
    fs::write(path, out).unwrap();
}

#[test]
fn pcd_binary_headers_that_lie_are_errors_not_aborts() {
    let d = tempfile::tempdir().unwrap();
    fs::write(d.path().join("poses.txt"), "0 0 0 0 0 0 0 1\n").unwrap();
    let path = d.path().join("0.pcd");
    let read = || pcd::read_pcd(&path).map(|s| s.points.len());
    // The honest files read, both encodings.
    pcd_binary(&path, "binary", 20, 20, None);
    assert_eq!(read().unwrap(), 20);
    pcd_binary(&path, "binary_compressed", 20, 20, None);
    assert_eq!(pcd::read_pcd(&path).unwrap().points[3], [3.0, 13.0, 23.0]);
    // More points than the file holds (pcd-rs indexed out of range), fewer (it misread
    // the fields), and four billion (a 48 GB reservation aborted the process).
    for (data, declared, unpacked) in [
        ("binary_compressed", 21, None),
        ("binary_compressed", 19, None),
        ("binary_compressed", 4_000_000_000, None),
        ("binary_compressed", 4_000_000_000, Some(755_359_744)),
        ("binary", 21, None),
        ("binary", 4_000_000_000, None),
    ] {
        pcd_binary(&path, data, declared, 20, unpacked);
        let e = read().unwrap_err().to_string();
        assert!(
            e.contains("0.pcd") && e.contains(&format!("header says {declared} points")),
            "{data} {declared}: {e}"
        );
    }
    // An ascii header of four billion points with two rows: an error, no reservation.
    pcd_ascii(&path, 4_000_000_000, &["1 2 3 0.5", "4 5 6 0.25"]);
    let e = read().unwrap_err().to_string();
    assert!(e.contains("0.pcd"), "{e}");
    // A header without a DATA line.
    fs::write(&path, "# .PCD v0.7\nVERSION 0.7\nFIELDS x y z\nPOINTS 3\n").unwrap();
    let e = read().unwrap_err().to_string();
    assert!(e.contains("0.pcd") && e.contains("no DATA line"), "{e}");
}

#[test]
fn pcd_garbage_and_missing_fields() {
    let d = tempfile::tempdir().unwrap();
    fs::write(d.path().join("0.pcd"), b"\x00\x01 not a pcd").unwrap();
    fs::write(d.path().join("poses.txt"), "0 0 0 0 0 0 0 1\n").unwrap();
    let e = err_of(pcd::open(d.path()));
    assert!(
        e.contains("0.pcd") && e.contains("not a readable PCD"),
        "{e}"
    );
    let text = "VERSION 0.7\nFIELDS a b\nSIZE 4 4\nTYPE F F\nCOUNT 1 1\nWIDTH 1\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS 1\nDATA ascii\n1 2\n";
    fs::write(d.path().join("0.pcd"), text).unwrap();
    assert!(err_of(pcd::open(d.path())).contains("lack x, y or z"));
}

#[test]
fn pcd_binary_compressed_written_by_pcd_rs() {
    use pcd_rs::{DataKind, DynRecord, Field, Schema, ValueKind, WriterInit};
    let d = tempfile::tempdir().unwrap();
    let schema: Schema = [
        ("x", ValueKind::F32, 1),
        ("y", ValueKind::F32, 1),
        ("z", ValueKind::F32, 1),
        ("intensity", ValueKind::U8, 1),
    ]
    .into_iter()
    .collect();
    let pts: Vec<[f32; 3]> = (0..500)
        .map(|i| [i as f32 * 0.1, -(i as f32), 2.0])
        .collect();
    let mut w = WriterInit {
        width: pts.len() as u64,
        height: 1,
        viewpoint: Default::default(),
        data_kind: DataKind::BinaryCompressed,
        schema: Some(schema),
        version: None,
    }
    .create::<DynRecord, _>(d.path().join("0.pcd"))
    .unwrap();
    for (i, p) in pts.iter().enumerate() {
        let rec = DynRecord(vec![
            Field::F32(vec![p[0]]),
            Field::F32(vec![p[1]]),
            Field::F32(vec![p[2]]),
            Field::U8(vec![(i % 256) as u8]),
        ]);
        w.push(&rec).unwrap();
    }
    w.finish().unwrap();
    fs::write(d.path().join("poses.txt"), "1 0 0 0 0 1 0 0 0 0 1 0\n").unwrap();
    let s = pcd::open(d.path()).unwrap().next().unwrap().unwrap();
    assert_eq!(s.scan.points, pts);
    assert_eq!(s.scan.intensity.as_ref().unwrap()[300], 44.0);
}
