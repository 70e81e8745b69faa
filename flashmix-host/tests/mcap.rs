//! ROS 2 bags: PointCloud2 in either endianness and any layout, posed by Odometry,
//! PoseStamped or a TUM file, written here with the mcap and cdr crates.

use flashmix_host::io::read::mcap::{
    Header, OdometryHead, PointCloud2, PointField, Pose, PoseSource, PoseStamped, Time, open,
};
use serde::Serialize;
use std::collections::BTreeMap;
use std::path::Path;

#[derive(Serialize)]
struct Odometry {
    head: OdometryHead,
    twist: [f64; 6],
    twist_covariance: [[f64; 6]; 6],
}

fn stamp(t: f64) -> Header {
    Header {
        stamp: Time {
            sec: t.floor() as i32,
            nanosec: ((t - t.floor()) * 1e9).round() as u32,
        },
        frame_id: "lidar".into(),
    }
}

/// A cloud of `pts` with an f64 x, f32 y and z, a u16 intensity and 3 padding bytes.
fn cloud(t: f64, pts: &[[f32; 3]], big: bool) -> PointCloud2 {
    let f = |name: &str, offset, datatype| PointField {
        name: name.into(),
        offset,
        datatype,
        count: 1,
    };
    let step = 8 + 4 + 4 + 2 + 3;
    let mut data = Vec::new();
    for (i, p) in pts.iter().enumerate() {
        let mut b = Vec::new();
        if big {
            b.extend((p[0] as f64).to_be_bytes());
            b.extend(p[1].to_be_bytes());
            b.extend(p[2].to_be_bytes());
            b.extend((i as u16 * 5).to_be_bytes());
        } else {
            b.extend((p[0] as f64).to_le_bytes());
            b.extend(p[1].to_le_bytes());
            b.extend(p[2].to_le_bytes());
            b.extend((i as u16 * 5).to_le_bytes());
        }
        b.extend([0u8; 3]);
        data.extend(b);
    }
    PointCloud2 {
        header: stamp(t),
        height: 1,
        width: pts.len() as u32,
        fields: vec![
            f("x", 0, 8),
            f("y", 8, 7),
            f("z", 12, 7),
            f("intensity", 16, 4),
        ],
        is_bigendian: big,
        point_step: step,
        row_step: step * pts.len() as u32,
        data,
        is_dense: true,
    }
}

fn pose(x: f64) -> Pose {
    Pose {
        position: [x, 2.0, 0.0],
        orientation: [0.0, 0.0, 0.0, 1.0],
    }
}

fn write_bag(path: &Path, big_cdr: bool, pose_kind: &str, cloud_times: &[f64]) {
    write_bag_from(path, big_cdr, pose_kind, 100.0, cloud_times)
}

/// A bag with five poses 0.1 s apart from `t0` (x = 0, 1, 2, ... m from `t0 - 100` s on)
/// and one cloud per time of `cloud_times`.
fn write_bag_from(path: &Path, big_cdr: bool, pose_kind: &str, t0: f64, cloud_times: &[f64]) {
    let mut w = mcap::Writer::new(std::io::BufWriter::new(
        std::fs::File::create(path).unwrap(),
    ))
    .unwrap();
    let meta = BTreeMap::new();
    let cs = w
        .add_schema("sensor_msgs/msg/PointCloud2", "ros2msg", b"")
        .unwrap();
    let cc = w.add_channel(cs, "/points", "cdr", &meta).unwrap();
    let ps = w
        .add_schema(&format!("x_msgs/msg/{pose_kind}"), "ros2msg", b"")
        .unwrap();
    let pc = w.add_channel(ps, "/pose", "cdr", &meta).unwrap();
    let ser = |v: &dyn erased::Ser| v.ser(big_cdr);
    let mut seq = 0;
    for k in 0..=4 {
        let t = t0 + k as f64 * 0.1;
        let x = (t - 100.0) * 10.0;
        let bytes = if pose_kind == "Odometry" {
            let o = Odometry {
                head: OdometryHead {
                    header: stamp(t),
                    child_frame_id: "base".into(),
                    pose: pose(x),
                    covariance: [[0.0; 6]; 6],
                },
                twist: [0.0; 6],
                twist_covariance: [[0.0; 6]; 6],
            };
            ser(&o)
        } else {
            ser(&PoseStamped {
                header: stamp(t),
                pose: pose(x),
            })
        };
        let h = mcap::records::MessageHeader {
            channel_id: pc,
            sequence: seq,
            log_time: (t * 1e9) as u64,
            publish_time: (t * 1e9) as u64,
        };
        w.write_to_known_channel(&h, &bytes).unwrap();
        seq += 1;
    }
    for (k, &t) in cloud_times.iter().enumerate() {
        let c = cloud(
            t,
            &[
                [1.0 + k as f32, 2.0, 3.0],
                [-4.0, 5.5, 0.5],
                [f32::NAN, 0.0, 0.0],
            ],
            k % 2 == 1,
        );
        let h = mcap::records::MessageHeader {
            channel_id: cc,
            sequence: seq,
            log_time: (t * 1e9) as u64,
            publish_time: (t * 1e9) as u64,
        };
        w.write_to_known_channel(&h, &ser(&c)).unwrap();
        seq += 1;
    }
    w.finish().unwrap();
}

mod erased {
    /// CDR in either byte order for any serialisable message.
    pub trait Ser {
        fn ser(&self, big: bool) -> Vec<u8>;
    }
    impl<T: serde::Serialize> Ser for T {
        fn ser(&self, big: bool) -> Vec<u8> {
            if big {
                cdr::serialize::<_, _, cdr::CdrBe>(self, cdr::Infinite).unwrap()
            } else {
                cdr::serialize::<_, _, cdr::CdrLe>(self, cdr::Infinite).unwrap()
            }
        }
    }
}

#[test]
fn odometry_and_pose_stamped_in_both_cdr_byte_orders() {
    for (big, kind) in [
        (false, "Odometry"),
        (true, "Odometry"),
        (false, "PoseStamped"),
        (true, "PoseStamped"),
    ] {
        let d = tempfile::tempdir().unwrap();
        let bag = d.path().join("run.mcap");
        write_bag(&bag, big, kind, &[100.05, 100.25]);
        let scans: Vec<_> = open(&bag, "/points", &PoseSource::Topic("/pose".into()))
            .unwrap()
            .collect::<Result<_, _>>()
            .unwrap();
        assert_eq!(scans.len(), 2, "{kind} big={big}");
        assert_eq!(
            scans[0].scan.points,
            vec![[1.0, 2.0, 3.0], [-4.0, 5.5, 0.5]]
        );
        assert_eq!(
            scans[1].scan.points[0],
            [2.0, 2.0, 3.0],
            "big-endian point data"
        );
        assert_eq!(scans[0].scan.intensity, Some(vec![0.0, 5.0]));
        assert_eq!(scans[0].scan.dropped_non_finite, 1);
        assert!(
            (scans[0].pose.translation.x - 0.5).abs() < 1e-6,
            "interpolated to the stamp"
        );
        assert!((scans[1].pose.translation.x - 2.5).abs() < 1e-6);
    }
}

#[test]
fn external_tum_poses() {
    let d = tempfile::tempdir().unwrap();
    let bag = d.path().join("run.mcap");
    write_bag(&bag, false, "PoseStamped", &[100.05]);
    let tum = d.path().join("gt.txt");
    std::fs::write(&tum, "100.0 10 0 0 0 0 0 1\n100.1 20 0 0 0 0 0 1\n").unwrap();
    let s: Vec<_> = open(&bag, "/points", &PoseSource::File(tum))
        .unwrap()
        .collect::<Result<_, _>>()
        .unwrap();
    assert!((s[0].pose.translation.x - 15.0).abs() < 1e-6);
}

#[test]
fn clouds_without_a_pose_and_missing_topics_are_errors() {
    let d = tempfile::tempdir().unwrap();
    let bag = d.path().join("run.mcap");
    write_bag(&bag, false, "Odometry", &[100.05, 101.0]);
    let results: Vec<_> = open(&bag, "/points", &PoseSource::Topic("/pose".into()))
        .unwrap()
        .collect();
    assert!(results[0].is_ok());
    let e = results[1].as_ref().unwrap_err().to_string();
    assert!(
        e.contains("run.mcap") && e.contains("no pose at time 101"),
        "{e}"
    );

    // A missing or mistyped topic is refused before anything is decoded, with the list
    // of the bag's topics and their types.
    let listed = "the bag has /points (sensor_msgs/msg/PointCloud2), /pose (x_msgs/msg/Odometry)";
    for (clouds, poses, want) in [
        ("/points", "/nope", "no topic '/nope'"),
        ("/nope", "/pose", "no topic '/nope'"),
        (
            "/pose",
            "/pose",
            "topic '/pose' is a x_msgs/msg/Odometry, not a sensor_msgs/msg/PointCloud2",
        ),
        (
            "/points",
            "/points",
            "topic '/points' is a sensor_msgs/msg/PointCloud2, not an Odometry or a PoseStamped",
        ),
    ] {
        let e = open(&bag, clouds, &PoseSource::Topic(poses.into()))
            .err()
            .unwrap()
            .to_string();
        assert!(
            e.contains("run.mcap") && e.contains(want) && e.contains(listed),
            "{e}"
        );
    }
    // Without --format, a bag is named as one, with its topics.
    let e = flashmix_host::io::dataset::open(&bag, &flashmix_host::io::dataset::Format::Auto)
        .err()
        .unwrap()
        .to_string();
    assert!(
        e.contains("a ROS 2 bag") && e.contains("--format mcap") && e.contains("/points"),
        "{e}"
    );

    std::fs::write(&bag, b"not an mcap file at all").unwrap();
    let e = open(&bag, "/points", &PoseSource::Topic("/pose".into()))
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("run.mcap") && e.contains("MCAP"), "{e}");
}

#[test]
fn a_ros2_bag_folder_reads_its_split_files_in_recording_order() {
    for with_metadata in [true, false] {
        let d = tempfile::tempdir().unwrap();
        let bag = d.path().join("rosbag2_run");
        std::fs::create_dir(&bag).unwrap();
        // Recorded first: run_2 (poses 100.0-100.4 s), then run_10 (100.5-100.9 s); by
        // name alone run_10 would sort first.
        write_bag_from(&bag.join("run_2.mcap"), false, "Odometry", 100.0, &[100.05]);
        write_bag_from(&bag.join("run_10.mcap"), true, "Odometry", 100.5, &[100.65]);
        if with_metadata {
            std::fs::write(
                bag.join("metadata.yaml"),
                "rosbag2_bagfile_information:\n  version: 8\n  storage_identifier: mcap\n  relative_file_paths:\n    - run_2.mcap\n    - run_10.mcap\n  duration:\n    nanoseconds: 900000000\n",
            )
            .unwrap();
        }
        let scans: Vec<_> = open(&bag, "/points", &PoseSource::Topic("/pose".into()))
            .unwrap()
            .collect::<Result<_, _>>()
            .unwrap();
        assert_eq!(scans.len(), 2, "metadata {with_metadata}");
        assert!((scans[0].pose.translation.x - 0.5).abs() < 1e-6);
        assert!((scans[1].pose.translation.x - 6.5).abs() < 1e-6);
        assert!(
            scans[1].source.contains("run_10.mcap"),
            "{}",
            scans[1].source
        );
    }
    let empty = tempfile::tempdir().unwrap();
    let e = open(empty.path(), "/points", &PoseSource::Topic("/pose".into()))
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("no .mcap files"), "{e}");
}
