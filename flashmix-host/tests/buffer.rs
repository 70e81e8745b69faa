//! The descriptor buffer: builds of a simulated world and of the real nuScenes sample,
//! resuming after an interruption, bit-identical reloads, and damage detection.

use flashmix_host::io::dataset::{self, Format};
use flashmix_host::io::sim::{self, SimConfig};
use flashmix_host::stages::backbone::{Backbone, Geometric, GeometricConfig};
use flashmix_host::stages::buffer::{self, Buffer, BufferError, BuildConfig};
use flashmix_tests::data;
use indicatif::ProgressBar;
use std::path::{Path, PathBuf};

fn sim_world(dir: &Path, scans: usize) -> PathBuf {
    let mut cfg = SimConfig::outdoor();
    cfg.traversals = 2;
    cfg.max_scans = Some(scans);
    cfg.lidar = sim::lidar::LidarModel::vlp16();
    sim::simulate(&cfg, &dir.join("world"), &ProgressBar::hidden()).unwrap();
    dir.join("world")
}

fn cfg(points: usize, batch: usize) -> BuildConfig {
    BuildConfig {
        points,
        batch,
        ..BuildConfig::default()
    }
}

fn build(world: &Path, out: &Path, c: &BuildConfig) -> Result<buffer::BuildSummary, BufferError> {
    let inputs = dataset::open(world, &Format::Auto).unwrap();
    buffer::build(
        inputs,
        &Geometric::default(),
        c,
        out,
        &ProgressBar::hidden(),
    )
}

#[test]
fn simulated_world_builds_resumes_and_reloads_bit_identically() {
    let d = tempfile::tempdir().unwrap();
    let world = sim_world(d.path(), 9);
    let full = d.path().join("full.fmb");
    let s = build(&world, &full, &cfg(256, 4)).unwrap();
    assert_eq!((s.scans, s.resumed_from), (18, 0));

    // Interrupted after 7 scans, then resumed: the same bytes as one uninterrupted run.
    let step = d.path().join("step.fmb");
    let e = build(
        &world,
        &step,
        &BuildConfig {
            stop_after: Some(7),
            ..cfg(256, 4)
        },
    )
    .unwrap_err();
    assert!(matches!(e, BufferError::Interrupted { done: 7, .. }), "{e}");
    assert!(
        !step.exists(),
        "no finished file before the build completes"
    );
    let s = build(&world, &step, &cfg(256, 3)).unwrap();
    assert_eq!((s.scans, s.resumed_from), (18, 7));
    assert_eq!(std::fs::read(&full).unwrap(), std::fs::read(&step).unwrap());

    // Reloaded records hold what the pipeline produced, poses as the reader gave them.
    let b = Buffer::open(&full).unwrap();
    assert_eq!(b.len(), 18);
    assert_eq!(
        b.footer().sequences,
        vec!["outdoor-0".to_string(), "outdoor-1".into()]
    );
    let scans: Vec<_> = flashmix_host::io::read::kitti::open(&world.join("outdoor-1"))
        .unwrap()
        .collect::<Result<_, _>>()
        .unwrap();
    let r = b.record(9 + 4).unwrap();
    assert_eq!(r.sequence, 1);
    assert_eq!(r.pose, scans[4].pose);
    assert_eq!(r.xyz.len(), 256);
    assert_eq!(r.descriptors.len(), 256 * 32);
    assert!(r.voxel_points > 256);
    // Every sampled point is one of the scan's points.
    assert!(r.xyz.iter().all(|p| scans[4].scan.points.contains(p)));
    // Statistics are per channel over the whole buffer, so standardised values centre on 0.
    let mut z = vec![0f32; 256 * 32];
    let mut sum = [0f64; 32];
    for i in 0..b.len() {
        b.standardized(i, &mut z);
        for (k, v) in z.iter().enumerate() {
            sum[k % 32] += *v as f64;
        }
    }
    assert!(
        sum.iter().all(|s| (s / (18.0 * 256.0)).abs() < 1e-2),
        "{sum:?}"
    );
}

#[test]
fn a_torn_partial_file_resumes_from_its_complete_records() {
    let d = tempfile::tempdir().unwrap();
    let world = sim_world(d.path(), 4);
    let out = d.path().join("b.fmb");
    build(
        &world,
        &out,
        &BuildConfig {
            stop_after: Some(5),
            ..cfg(128, 2)
        },
    )
    .unwrap_err();
    let partial = d.path().join("b.fmb.partial");
    let len = std::fs::metadata(&partial).unwrap().len();
    let f = std::fs::OpenOptions::new()
        .write(true)
        .open(&partial)
        .unwrap();
    f.set_len(len - 100).unwrap(); // the fifth record cut short, as by a crash
    let s = build(&world, &out, &cfg(128, 2)).unwrap();
    assert_eq!((s.scans, s.resumed_from), (8, 4));
    let fresh = d.path().join("c.fmb");
    build(&world, &fresh, &cfg(128, 2)).unwrap();
    assert_eq!(std::fs::read(&out).unwrap(), std::fs::read(&fresh).unwrap());

    // Other settings do not resume a partial build: it starts over.
    build(
        &world,
        &out.with_extension("x.fmb"),
        &BuildConfig {
            stop_after: Some(3),
            ..cfg(128, 2)
        },
    )
    .unwrap_err();
    let s = build(&world, &out.with_extension("x.fmb"), &cfg(64, 2)).unwrap();
    assert_eq!(s.resumed_from, 0);
}

#[test]
fn nuscenes_sample_builds() {
    let Some(data) = data::external("nuscenes_sample_builds", "nuscenes-39") else {
        return;
    };
    let d = tempfile::tempdir().unwrap();
    // Folders above the output that do not exist yet are made.
    let out = d.path().join("new/folder/nuscenes.fmb");
    let inputs = dataset::open(&data, &Format::Auto).unwrap();
    let s = buffer::build(
        inputs,
        &Geometric::default(),
        &cfg(1024, 16),
        &out,
        &ProgressBar::hidden(),
    )
    .unwrap();
    assert_eq!(s.scans, 39);
    let b = Buffer::open(&out).unwrap();
    assert_eq!(b.footer().sequences, vec!["nuscenes-39".to_string()]);
    for i in 0..b.len() {
        let r = b.record(i).unwrap();
        assert!(
            r.voxel_points > 1024,
            "scan {i}: {} voxel points",
            r.voxel_points
        );
        assert!(r.descriptors.iter().all(|v| v.is_finite()));
    }
    assert!(
        b.footer().std.iter().all(|s| *s > 0.0),
        "every channel varies"
    );
}

#[test]
fn damage_and_foreign_buffers_are_named_errors() {
    let d = tempfile::tempdir().unwrap();
    let world = sim_world(d.path(), 3);
    let out = d.path().join("b.fmb");
    build(&world, &out, &cfg(64, 2)).unwrap();
    let good = std::fs::read(&out).unwrap();
    let rs = buffer::format::record_size(64, 32);

    let mut bad = good.clone();
    bad[3 * rs + 500] ^= 0x40;
    std::fs::write(&out, &bad).unwrap();
    let e = Buffer::open(&out).unwrap_err();
    assert!(
        matches!(e, BufferError::RecordChecksum { index: 3, .. }),
        "{e}"
    );
    assert!(e.to_string().contains("b.fmb") && e.to_string().contains("record 3"));

    // A buffer from before the framing: its footer (led by its version, 2), the footer's
    // length and CRC, then FMBF.
    let mut old = good[..rs].to_vec();
    old.extend_from_slice(&[2, 64, 32]);
    old.extend_from_slice(&3u32.to_le_bytes());
    old.extend_from_slice(&0u32.to_le_bytes());
    old.extend_from_slice(b"FMBF");
    std::fs::write(&out, &old).unwrap();
    let e = Buffer::open(&out).unwrap_err().to_string();
    assert!(
        e.contains("buffer footer format version 2") && e.contains("flashmix buffer"),
        "{e}"
    );

    std::fs::write(&out, &good[..good.len() - 1]).unwrap();
    assert!(matches!(
        Buffer::open(&out).unwrap_err(),
        BufferError::NotABuffer { .. }
    ));
    std::fs::write(&out, &good[rs..]).unwrap();
    assert!(matches!(
        Buffer::open(&out).unwrap_err(),
        BufferError::Damaged { .. }
    ));
    let mut bad = good.clone();
    let n = bad.len();
    bad[n - 20] ^= 1; // inside the footer
    std::fs::write(&out, &bad).unwrap();
    assert!(
        Buffer::open(&out)
            .unwrap_err()
            .to_string()
            .contains("buffer footer is damaged: its CRC-32")
    );

    std::fs::write(&out, &good).unwrap();
    let other = Geometric::new(GeometricConfig {
        scales: vec![4, 8, 16],
    });
    let e = Buffer::open_for(&out, other.id(), other.config_hash()).unwrap_err();
    assert!(matches!(e, BufferError::BackboneMismatch { .. }), "{e}");
    let g = Geometric::default();
    assert!(Buffer::open_for(&out, g.id(), g.config_hash()).is_ok());
}

#[test]
fn values_a_valid_checksum_does_not_vouch_for_are_named_errors() {
    use buffer::format::{FORMAT, Footer, crc32, encode_footer, footer_frame, record_size};
    let d = tempfile::tempdir().unwrap();
    let world = sim_world(d.path(), 3);
    let out = d.path().join("b.fmb");
    build(&world, &out, &cfg(64, 2)).unwrap();
    let good = std::fs::read(&out).unwrap();
    let rs = record_size(64, 32);
    let count = Buffer::open(&out).unwrap().len();
    let body = count * rs;
    let footer = |bytes: &[u8]| -> Footer {
        let at = footer_frame(bytes).unwrap();
        postcard::from_bytes(FORMAT.open(&bytes[at]).unwrap()).unwrap()
    };
    // Record 1 with one value changed at `at` and its CRC recomputed.
    let record = |at: usize, value: &[u8]| -> Vec<u8> {
        let mut b = good.clone();
        let r = &mut b[rs..2 * rs];
        r[at..at + value.len()].copy_from_slice(value);
        let crc = crc32(&r[..rs - 4]);
        r[rs - 4..].copy_from_slice(&crc.to_le_bytes());
        b
    };
    let with_footer = |f: &Footer| -> Vec<u8> {
        let mut b = good[..body].to_vec();
        b.extend(encode_footer(f).unwrap());
        b
    };
    let mut nan_std = footer(&good);
    nan_std.std[5] = f32::NAN;
    let mut negative_std = footer(&good);
    negative_std.std[2] = -1.0;
    let mut inf_mean = footer(&good);
    inf_mean.mean[0] = f32::INFINITY;
    let pose = 16; // after sequence, voxel points and timestamp
    let cases: Vec<(Vec<u8>, &str)> = vec![
        (
            with_footer(&nan_std),
            "standard deviation of channel 5 is NaN",
        ),
        (
            with_footer(&negative_std),
            "standard deviation of channel 2 is -1",
        ),
        (with_footer(&inf_mean), "mean of channel 0 is inf"),
        (
            record(8, &f64::NAN.to_le_bytes()),
            "record 1: its timestamp is NaN",
        ),
        (
            record(pose + 8, &f64::NAN.to_le_bytes()),
            "record 1: pose value 1 is NaN",
        ),
        (
            record(pose + 24, &5.0f64.to_le_bytes()),
            "record 1: its rotation is no unit quaternion",
        ),
        (
            record(pose + 56 + 12 * 7 + 4, &f32::INFINITY.to_le_bytes()),
            "record 1: coordinate 1 of point 7",
        ),
        (
            record(
                pose + 56 + 12 * 64 + 2 * (32 * 3 + 4),
                &half::f16::NAN.to_bits().to_le_bytes(),
            ),
            "record 1: descriptor channel 4 of point 3 is not finite",
        ),
    ];
    for (bytes, want) in cases {
        std::fs::write(&out, &bytes).unwrap();
        let e = Buffer::open(&out).unwrap_err();
        let text = e.to_string();
        assert!(
            matches!(e, BufferError::Damaged { .. })
                && text.contains("b.fmb")
                && text.contains(want),
            "{want}: {text}"
        );
    }
}

#[test]
fn out_links_are_written_through_and_a_running_build_is_not_joined() {
    let d = tempfile::tempdir().unwrap();
    let world = sim_world(d.path(), 3);
    // A link as `out`: the file it names gets the buffer, the link stays a link.
    std::fs::create_dir(d.path().join("store")).unwrap();
    let target = d.path().join("store/b.fmb");
    let link = d.path().join("b.fmb");
    std::os::unix::fs::symlink("store/b.fmb", &link).unwrap();
    build(&world, &link, &cfg(64, 2)).unwrap();
    assert!(
        std::fs::symlink_metadata(&link)
            .unwrap()
            .file_type()
            .is_symlink()
    );
    assert!(!Buffer::open(&target).unwrap().is_empty());
    // A directory as `out` is refused, and a loop of links.
    let e = build(&world, &d.path().join("store"), &cfg(64, 2)).unwrap_err();
    assert!(e.to_string().contains("not a regular file"), "{e}");
    let (a, b) = (d.path().join("a.fmb"), d.path().join("c.fmb"));
    std::os::unix::fs::symlink(&b, &a).unwrap();
    std::os::unix::fs::symlink(&a, &b).unwrap();
    let e = build(&world, &a, &cfg(64, 2)).unwrap_err();
    assert!(e.to_string().contains("loop"), "{e}");
    // A build that holds the partial file's lock is not joined: the second one stops
    // with a named error and leaves the partial file alone.
    let out = d.path().join("busy.fmb");
    let partial = d.path().join("busy.fmb.partial");
    std::fs::write(&partial, b"a running build's records").unwrap();
    let held = std::fs::File::open(&partial).unwrap();
    fs4::FileExt::try_lock(&held).unwrap();
    let e = build(&world, &out, &cfg(64, 2)).unwrap_err();
    assert!(matches!(e, BufferError::Busy { .. }), "{e}");
    assert!(e.to_string().contains("another process"), "{e}");
    assert_eq!(
        std::fs::read(&partial).unwrap(),
        b"a running build's records"
    );
    drop(held);
    build(&world, &out, &cfg(64, 2)).unwrap();
    assert!(!Buffer::open(&out).unwrap().is_empty());
}

#[test]
fn a_partial_build_resumes_only_on_the_files_it_started_on() {
    let d = tempfile::tempdir().unwrap();
    let world = sim_world(d.path(), 4);
    let out = d.path().join("b.fmb");
    let with = |stop_after| BuildConfig {
        inputs: dataset::fingerprint(std::slice::from_ref(&world)).unwrap(),
        stop_after,
        ..cfg(64, 2)
    };
    build(&world, &out, &with(Some(2))).unwrap_err();
    // The same files: it resumes.
    let s = build(&world, &out, &with(None)).unwrap();
    assert!(s.resumed_from > 0, "{s:?}");
    // Another world under the same folder names (here: one scan file rewritten).
    std::fs::remove_file(&out).unwrap();
    build(&world, &out, &with(Some(2))).unwrap_err();
    let scan = world.join("outdoor-0/velodyne/000000.bin");
    let mut bytes = std::fs::read(&scan).unwrap();
    bytes.truncate(bytes.len() - 16);
    std::fs::write(&scan, bytes).unwrap();
    let s = build(&world, &out, &with(None)).unwrap();
    assert_eq!(s.resumed_from, 0, "{s:?}");
}

#[test]
fn a_build_stopped_by_an_unreadable_scan_keeps_the_scans_before_it() {
    let d = tempfile::tempdir().unwrap();
    let world = sim_world(d.path(), 6);
    let clean = d.path().join("clean.fmb");
    build(&world, &clean, &cfg(64, 2)).unwrap();
    let with = || BuildConfig {
        inputs: dataset::fingerprint(std::slice::from_ref(&world)).unwrap(),
        ..cfg(64, 2)
    };
    // The fourth scan is cut mid-point: the build stops there, naming it.
    let scan = world.join("outdoor-0/velodyne/000003.bin");
    let good = std::fs::read(&scan).unwrap();
    std::fs::write(&scan, &good[..good.len() - 5]).unwrap();
    let out = d.path().join("b.fmb");
    let e = build(&world, &out, &with()).unwrap_err();
    assert!(e.to_string().contains("000003.bin"), "{e}");
    assert!(!out.exists());
    // The three scans before it are kept: a rerun on the same files resumes after them
    // and stops at the same scan again.
    let e = build(&world, &out, &with()).unwrap_err();
    assert!(e.to_string().contains("000003.bin"), "{e}");
    // Fixed, the rerun resumes there, and the buffer is the clean build's, byte for byte.
    std::fs::write(&scan, &good).unwrap();
    let s = build(&world, &out, &with()).unwrap();
    assert_eq!((s.resumed_from, s.scans), (3, 12), "{s:?}");
    assert_eq!(std::fs::read(&out).unwrap(), std::fs::read(&clean).unwrap());
    // A failure licenses a change of the failed file only: after another failure, a
    // change of a scan already in the partial file starts over.
    std::fs::remove_file(&out).unwrap();
    std::fs::write(&scan, &good[..good.len() - 5]).unwrap();
    build(&world, &out, &with()).unwrap_err();
    std::fs::write(&scan, &good).unwrap();
    let first = world.join("outdoor-0/velodyne/000000.bin");
    let bytes = std::fs::read(&first).unwrap();
    std::fs::write(&first, &bytes[..bytes.len() - 16]).unwrap();
    let s = build(&world, &out, &with()).unwrap();
    assert_eq!(s.resumed_from, 0, "{s:?}");
}

#[test]
fn an_empty_scan_is_named() {
    let d = tempfile::tempdir().unwrap();
    let k = d.path().join("seq");
    std::fs::create_dir_all(k.join("velodyne")).unwrap();
    let scan = flashmix_host::io::scan::Scan {
        points: vec![[0.0; 3], [200.0, 0.0, 0.0]],
        ..Default::default()
    };
    flashmix_host::io::read::kitti::write_bin(&k.join("velodyne/000000.bin"), &scan).unwrap();
    std::fs::write(k.join("poses.txt"), "1 0 0 0 0 1 0 0 0 0 1 0\n").unwrap();
    let e = build(&k, &d.path().join("e.fmb"), &cfg(16, 2))
        .unwrap_err()
        .to_string();
    // The message says which limit removed the points.
    assert!(
        e.contains("000000.bin")
            && e.contains("no points left")
            && e.contains("all 2 points read lie outside the range band")
            && e.contains("max_range"),
        "{e}"
    );
}

#[test]
fn cli_buffer_and_inspect() {
    let d = tempfile::tempdir().unwrap();
    let world = sim_world(d.path(), 3);
    let out = d.path().join("cli.fmb");
    let run = |args: &[&str]| {
        std::process::Command::new(env!("CARGO_BIN_EXE_flashmix"))
            .args(args)
            .output()
            .unwrap()
    };
    let o = run(&[
        "buffer",
        "--input",
        world.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--points",
        "128",
        "--test",
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    // The demo's eight sampling starts of each scan.
    assert!(String::from_utf8_lossy(&o.stdout).contains("buffer scans=6 records_per_scan=8"));
    let o = run(&["inspect", out.to_str().unwrap()]);
    let text = String::from_utf8_lossy(&o.stdout);
    assert!(
        o.status.success()
            && text.contains("6 scans (48 records: sampling starts of each), M=128 d=32")
            && text.contains("sequence outdoor-1: 3 scans"),
        "{text}"
    );
    let o = run(&[
        "inspect",
        world.join("outdoor-0/poses.txt").to_str().unwrap(),
    ]);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("not a file FlashMix writes"));
}

#[test]
fn a_test_buffer_keeps_each_scan_from_several_starts_unchanged() {
    let d = tempfile::tempdir().unwrap();
    let world = sim_world(d.path(), 4);
    let settings = buffer::settings::BufferSettings {
        points: 64,
        starts: 3,
        // A test buffer's records are never turned or shifted.
        augment_yaw_deg: 30.0,
        augment_shift_m: 0.5,
        ..Default::default()
    };
    let test = |starts| BuildConfig {
        batch: 3,
        ..buffer::settings::BufferSettings {
            starts,
            ..settings.clone()
        }
        .build_config(Default::default(), false)
    };
    let (one, three) = (d.path().join("one.fmb"), d.path().join("three.fmb"));
    build(&world, &one, &test(1)).unwrap();
    build(&world, &three, &test(3)).unwrap();
    let (a, b) = (Buffer::open(&one).unwrap(), Buffer::open(&three).unwrap());
    assert_eq!((a.len(), b.len()), (8, 24));
    let scans = b.scans();
    assert_eq!(scans, (0..8).map(|i| 3 * i..3 * i + 3).collect::<Vec<_>>());
    assert_eq!(a.scans().len(), 8);
    for (i, scan) in scans.into_iter().enumerate() {
        // The first start is a one-start build's; the others sample other points of the
        // same scan, at the same pose.
        let first = b.record(scan.start).unwrap();
        assert_eq!(first, a.record(i).unwrap());
        for k in scan.skip(1) {
            let r = b.record(k).unwrap();
            assert_eq!((r.pose, r.timestamp), (first.pose, first.timestamp));
            assert_ne!(r.xyz, first.xyz, "scan {i} record {k}");
        }
    }
}

#[test]
fn extra_passes_turn_the_scan_and_its_pose_together_and_resume() {
    use flashmix_host::stages::frontend::PointAugment;
    let d = tempfile::tempdir().unwrap();
    let world = sim_world(d.path(), 4);
    let one = d.path().join("one.fmb");
    build(&world, &one, &cfg(64, 3)).unwrap();
    let passes = BuildConfig {
        passes: 3,
        augment: PointAugment {
            yaw_deg: 30.0,
            shift_m: 0.5,
        },
        ..cfg(64, 3)
    };
    let three = d.path().join("three.fmb");
    let s = build(&world, &three, &passes).unwrap();
    assert_eq!(s.scans, 24);
    let (a, b) = (Buffer::open(&one).unwrap(), Buffer::open(&three).unwrap());
    assert_eq!((a.len(), b.len()), (8, 24));
    // A turned or shifted pass is a scan of its own.
    assert_eq!(b.scans().len(), 24);
    for i in 0..a.len() {
        // Pass 0 is the scan as recorded.
        let (r1, r3) = (a.record(i).unwrap(), b.record(3 * i).unwrap());
        assert_eq!(r1.xyz, r3.xyz);
        assert_eq!(r1.pose, r3.pose);
        // The other passes: other poses, within the drawn turn and shift.
        for p in 1..3 {
            let r = b.record(3 * i + p).unwrap();
            assert_ne!(r.pose, r1.pose);
            let dt = (r.pose.translation.vector - r1.pose.translation.vector).norm();
            assert!(dt <= 0.5 * 2f64.sqrt() + 1e-6, "shift {dt}");
            let yaw = r.pose.rotation.angle_to(&r1.pose.rotation).to_degrees();
            assert!(yaw <= 30.0 + 1e-3, "yaw {yaw}");
        }
    }
    // Interrupted and resumed with passes: the same bytes.
    let step = d.path().join("step.fmb");
    let e = build(
        &world,
        &step,
        &BuildConfig {
            stop_after: Some(3),
            ..passes.clone()
        },
    )
    .unwrap_err();
    assert!(matches!(e, BufferError::Interrupted { .. }), "{e}");
    let s = build(&world, &step, &passes).unwrap();
    assert_eq!(s.resumed_from, 3);
    assert_eq!(
        std::fs::read(&step).unwrap(),
        std::fs::read(&three).unwrap()
    );
}

#[test]
fn a_build_counts_what_each_scan_held_and_lost() {
    let d = tempfile::tempdir().unwrap();
    let k = d.path().join("seq");
    std::fs::create_dir_all(k.join("velodyne")).unwrap();
    // Per scan: 3 points in range on distinct voxels, one beyond 100 m, one non-finite.
    for i in 0..2 {
        let scan = flashmix_host::io::scan::Scan {
            points: vec![
                [5.0, 0.0, 1.0],
                [0.0, 7.0, 1.0],
                [-6.0, -6.0, 1.0],
                [150.0, 0.0, 1.0],
                [f32::NAN, 0.0, 0.0],
            ],
            ..Default::default()
        };
        let path = k.join(format!("velodyne/{i:06}.bin"));
        flashmix_host::io::read::kitti::write_bin(&path, &scan).unwrap();
    }
    std::fs::write(
        k.join("poses.txt"),
        "1 0 0 0 0 1 0 0 0 0 1 0\n1 0 0 1 0 1 0 0 0 0 1 0\n",
    )
    .unwrap();
    let s = build(&k, &d.path().join("c.fmb"), &cfg(8, 2)).unwrap();
    let c = s.counts;
    assert_eq!(
        (c.scans, c.read, c.non_finite, c.range, c.voxels),
        (2, 8, 2, 2, 6),
        "{c:?}"
    );
    // Three voxel points for M = 8: both scans are sparse.
    assert_eq!(c.sparse, 2);
}

#[test]
fn a_zero_spread_is_a_constant_channel_and_all_zero_spreads_are_refused() {
    // A channel whose standard deviation is 0 was constant over the training records:
    // the exported blob stores a spread of 1 for it (the core refuses a smaller one),
    // so that whatever it holds at run time is not multiplied by a million. A buffer
    // whose every channel has zero spread has nothing to train on and is refused.
    use buffer::format::{FORMAT, Footer, encode_footer, footer_frame, record_size};
    let d = tempfile::tempdir().unwrap();
    let world = sim_world(d.path(), 12);
    let out = d.path().join("b.fmb");
    build(&world, &out, &cfg(64, 4)).unwrap();
    let good = std::fs::read(&out).unwrap();
    let count = Buffer::open(&out).unwrap().len();
    let at = footer_frame(&good).unwrap();
    let footer: Footer = postcard::from_bytes(FORMAT.open(&good[at]).unwrap()).unwrap();
    let with_std = |std: Vec<f32>, name: &str| -> PathBuf {
        let mut b = good[..count * record_size(64, 32)].to_vec();
        b.extend(
            encode_footer(&Footer {
                std,
                ..footer.clone()
            })
            .unwrap(),
        );
        let p = d.path().join(name);
        std::fs::write(&p, b).unwrap();
        p
    };
    let train = |buf: &Path, model: &Path| {
        std::process::Command::new(env!("CARGO_BIN_EXE_flashmix"))
            .args([
                "train",
                "--config",
                "compact",
                "--epochs",
                "1",
                "--min-steps",
                "1",
            ])
            .arg("--buffer")
            .arg(buf)
            .arg("--out")
            .arg(model)
            .output()
            .unwrap()
    };
    let mut one = footer.std.clone();
    one[3] = 0.0;
    let model = d.path().join("m");
    let o = train(&with_std(one, "one.fmb"), &model);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let bytes = std::fs::read(model.join("model.f32.fmx")).unwrap();
    let blob = flashmix_core::Blob::new_checked(&bytes).unwrap();
    let cfg = blob.config;
    let mut at = 0;
    let mut stored = None;
    cfg.for_each_tensor::<()>(|id, spec| {
        if id == flashmix_core::model::TensorId::InputStd {
            stored = Some(f32::from_le_bytes(
                blob.payload[at + 12..at + 16].try_into().unwrap(),
            ));
        }
        at += spec.stored_len(blob.precision);
        Ok(())
    })
    .unwrap();
    assert_eq!(stored, Some(1.0), "channel 3's spread as exported");

    let o = train(&with_std(vec![0.0; 32], "flat.fmb"), &d.path().join("m2"));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        !o.status.success()
            && err.contains("flat.fmb")
            && err.contains("every descriptor channel has zero spread"),
        "{err}"
    );
}
