//! ROS 2 bags in MCAP: `sensor_msgs/msg/PointCloud2` (CDR, either endianness, any field
//! layout and point step) posed by a `nav_msgs/msg/Odometry` or
//! `geometry_msgs/msg/PoseStamped` topic interpolated to each cloud's header stamp, or by
//! an external pose file (TUM lines, matched by time the same way).
//!
//! A bag is one `.mcap` file or the folder `ros2 bag record` writes (`metadata.yaml` and
//! split `.mcap` files, read in the order the metadata lists them, or by the number in
//! their names). Before anything is decoded the topics are checked: a cloud topic that
//! is missing or not a PointCloud2, or a pose topic that is neither Odometry nor
//! PoseStamped, is an error that lists the topics the bag has with their types.
//!
//! The files are memory-mapped; poses are gathered in a first pass and clouds are
//! decoded one at a time on a reader thread, so a long bag is never held decoded in
//! memory.

use super::ScanIter;
use crate::io::error::ReadError;
use crate::io::poses::{self, Trajectory};
use crate::io::scan::{PosedScan, Scan};
use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::sync::Arc;

/// Largest gap (seconds) between two poses that a cloud's stamp may fall into.
pub const MAX_POSE_GAP_S: f64 = 0.5;

/// `builtin_interfaces/msg/Time`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Time {
    /// Seconds.
    pub sec: i32,
    /// Nanoseconds.
    pub nanosec: u32,
}

impl Time {
    /// As seconds.
    pub fn seconds(&self) -> f64 {
        self.sec as f64 + self.nanosec as f64 * 1e-9
    }
}

/// `std_msgs/msg/Header`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Header {
    /// Acquisition time.
    pub stamp: Time,
    /// Frame name.
    pub frame_id: String,
}

/// `sensor_msgs/msg/PointField`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PointField {
    /// Field name (`x`, `y`, `z`, `intensity`, ...).
    pub name: String,
    /// Byte offset in a point.
    pub offset: u32,
    /// 1 INT8, 2 UINT8, 3 INT16, 4 UINT16, 5 INT32, 6 UINT32, 7 FLOAT32, 8 FLOAT64.
    pub datatype: u8,
    /// Elements in the field.
    pub count: u32,
}

/// `sensor_msgs/msg/PointCloud2`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PointCloud2 {
    /// Stamp and frame.
    pub header: Header,
    /// Rows.
    pub height: u32,
    /// Points per row.
    pub width: u32,
    /// Point layout.
    pub fields: Vec<PointField>,
    /// Byte order of `data`.
    pub is_bigendian: bool,
    /// Bytes per point.
    pub point_step: u32,
    /// Bytes per row.
    pub row_step: u32,
    /// The points.
    pub data: Vec<u8>,
    /// Whether there are no invalid points.
    pub is_dense: bool,
}

/// `geometry_msgs/msg/Pose` (position, then orientation x, y, z, w).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Pose {
    /// Position.
    pub position: [f64; 3],
    /// Orientation quaternion x, y, z, w.
    pub orientation: [f64; 4],
}

/// `geometry_msgs/msg/PoseStamped`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct PoseStamped {
    /// Stamp and frame.
    pub header: Header,
    /// The pose.
    pub pose: Pose,
}

/// The leading part of `nav_msgs/msg/Odometry` (header, child frame, pose with
/// covariance); the twist that follows is not needed and not decoded.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct OdometryHead {
    /// Stamp and frame.
    pub header: Header,
    /// Child frame.
    pub child_frame_id: String,
    /// The pose.
    pub pose: Pose,
    /// Row-major 6x6 covariance.
    pub covariance: [[f64; 6]; 6],
}

/// Where the poses come from.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum PoseSource {
    /// A topic in the bag of type Odometry or PoseStamped (told apart by its schema name).
    Topic(String),
    /// A TUM file (`t x y z qx qy qz qw`, seconds on the bag's clock).
    File(PathBuf),
}

fn iso(p: &Pose) -> Result<Isometry3<f64>, String> {
    let [x, y, z, w] = p.orientation;
    let q = Quaternion::new(w, x, y, z);
    let n = q.norm();
    if !n.is_finite() || (n - 1.0).abs() > 0.01 || p.position.iter().any(|v| !v.is_finite()) {
        return Err(format!("pose {p:?} is not a rigid transform"));
    }
    Ok(Isometry3::from_parts(
        Translation3::new(p.position[0], p.position[1], p.position[2]),
        UnitQuaternion::from_quaternion(q),
    ))
}

/// Decodes a PointCloud2's points (x, y, z and intensity where present). Fails on a
/// missing field, a field type other than the eight of the message definition, or data
/// shorter than the header states.
pub fn decode_cloud(msg: &PointCloud2) -> Result<Scan, String> {
    let field = |name: &str| msg.fields.iter().find(|f| f.name == name);
    let (Some(fx), Some(fy), Some(fz)) = (field("x"), field("y"), field("z")) else {
        return Err("PointCloud2 lacks an x, y or z field".into());
    };
    let fi = field("intensity");
    let n = msg.width as usize * msg.height as usize;
    let step = msg.point_step as usize;
    let row = msg.row_step as usize;
    let size = |f: &PointField| match f.datatype {
        1 | 2 => Ok(1),
        3 | 4 => Ok(2),
        5..=7 => Ok(4),
        8 => Ok(8),
        t => Err(format!("field '{}' has unknown datatype {t}", f.name)),
    };
    for f in [Some(fx), Some(fy), Some(fz), fi].into_iter().flatten() {
        if f.offset as usize + size(f)? > step {
            return Err(format!(
                "field '{}' ends past the {step}-byte point",
                f.name
            ));
        }
    }
    if msg.height > 0
        && (msg.height as usize - 1) * row + msg.width as usize * step > msg.data.len()
    {
        return Err(format!(
            "{} points of {step} bytes need more than the {} data bytes",
            n,
            msg.data.len()
        ));
    }
    let be = msg.is_bigendian;
    let read = |b: &[u8], f: &PointField| -> f32 {
        let o = f.offset as usize;
        macro_rules! get {
            ($t:ty, $k:expr) => {{
                let mut a = [0u8; $k];
                a.copy_from_slice(&b[o..o + $k]);
                (if be {
                    <$t>::from_be_bytes(a)
                } else {
                    <$t>::from_le_bytes(a)
                }) as f32
            }};
        }
        match f.datatype {
            1 => b[o] as i8 as f32,
            2 => b[o] as f32,
            3 => get!(i16, 2),
            4 => get!(u16, 2),
            5 => get!(i32, 4),
            6 => get!(u32, 4),
            7 => get!(f32, 4),
            _ => get!(f64, 8),
        }
    };
    let mut points = Vec::with_capacity(n);
    let mut intensity = fi.map(|_| Vec::with_capacity(n));
    for r in 0..msg.height as usize {
        for c in 0..msg.width as usize {
            let b = &msg.data[r * row + c * step..r * row + (c + 1) * step];
            points.push([read(b, fx), read(b, fy), read(b, fz)]);
            if let (Some(f), Some(v)) = (fi, intensity.as_mut()) {
                v.push(read(b, f));
            }
        }
    }
    let mut scan = Scan {
        points,
        intensity,
        timestamp: msg.header.stamp.seconds(),
        ..Default::default()
    };
    scan.drop_non_finite();
    Ok(scan)
}

fn map(path: &Path) -> Result<Arc<memmap2::Mmap>, ReadError> {
    let f = std::fs::File::open(path).map_err(|e| ReadError::io(path, e))?;
    // SAFETY: the mapping is only read. Truncating the bag while it is read is undefined
    // behaviour; recorded bags are not written to once closed, which is the case here.
    let m = unsafe { memmap2::Mmap::map(&f) }.map_err(|e| ReadError::io(path, e))?;
    Ok(Arc::new(m))
}

fn bag_error(path: &Path, e: impl std::fmt::Display) -> ReadError {
    ReadError::Format {
        path: path.into(),
        reason: format!("MCAP: {e}"),
    }
}

/// The `.mcap` files of the bag at `path`, in recording order: the file itself, or the
/// files of a `ros2 bag record` folder.
pub fn bag_files(path: &Path) -> Result<Vec<PathBuf>, ReadError> {
    if !path.is_dir() {
        return Ok(vec![path.to_path_buf()]);
    }
    let meta = path.join("metadata.yaml");
    if crate::io::files::present(&meta) {
        let text = crate::io::files::read_input_text(&meta, "a bag's metadata")
            .map_err(|e| ReadError::io(&meta, e))?;
        let listed = listed_files(&text);
        if !listed.is_empty() {
            return Ok(listed.iter().map(|f| path.join(f)).collect());
        }
    }
    let mut files: Vec<PathBuf> = std::fs::read_dir(path)
        .map_err(|e| ReadError::io(path, e))?
        .flatten()
        .map(|e| e.path())
        .filter(|p| {
            p.extension()
                .is_some_and(|x| x.eq_ignore_ascii_case("mcap"))
        })
        .collect();
    // `run_2.mcap` before `run_10.mcap`.
    files.sort_by_key(|p| {
        let stem = p
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_default();
        let digits = stem.len() - stem.trim_end_matches(|c: char| c.is_ascii_digit()).len();
        let (head, num) = stem.split_at(stem.len() - digits);
        (
            head.to_string(),
            num.parse::<u64>().unwrap_or(0),
            stem.clone(),
        )
    });
    if files.is_empty() {
        return Err(ReadError::Format {
            path: path.into(),
            reason: "no .mcap files in this folder (a ros2 bag folder holds metadata.yaml and .mcap files)".into(),
        });
    }
    Ok(files)
}

/// The `relative_file_paths` a rosbag2 `metadata.yaml` lists, in order.
fn listed_files(yaml: &str) -> Vec<String> {
    let mut out = Vec::new();
    let mut inside = None;
    for line in yaml.lines() {
        let indent = line.len() - line.trim_start().len();
        let t = line.trim();
        if t.starts_with("relative_file_paths:") {
            inside = Some(indent);
            continue;
        }
        if let Some(at) = inside {
            match t.strip_prefix("- ") {
                Some(f) if indent >= at => {
                    out.push(f.trim().trim_matches(|c| c == '"' || c == '\'').to_string())
                }
                _ => break,
            }
        }
    }
    out
}

/// The topics of one bag file's bytes and their schema names, in no order.
fn topics(path: &Path, bytes: &[u8]) -> Result<Vec<(String, String)>, ReadError> {
    Ok(match mcap::Summary::read(bytes) {
        Ok(Some(summary)) if !summary.channels.is_empty() => summary
            .channels
            .values()
            .map(|c| (c.topic.clone(), schema_of(c)))
            .collect(),
        // No summary section (a bag cut short): the channels of the messages.
        _ => {
            let mut seen = std::collections::BTreeMap::new();
            for msg in mcap::MessageStream::new(bytes).map_err(|e| bag_error(path, e))? {
                let m = msg.map_err(|e| bag_error(path, e))?;
                seen.entry(m.channel.topic.clone())
                    .or_insert_with(|| schema_of(&m.channel));
            }
            seen.into_iter().collect()
        }
    })
}

fn schema_of(c: &mcap::Channel<'_>) -> String {
    c.schema
        .as_ref()
        .map(|s| s.name.clone())
        .unwrap_or_default()
}

/// The topics of the bag at `path` (a file or a `ros2 bag record` folder) with their
/// schema names, sorted.
pub fn bag_topics(path: &Path) -> Result<Vec<(String, String)>, ReadError> {
    all_topics(&mapped(path)?)
}

/// The files of the bag at `path`, each memory-mapped.
fn mapped(path: &Path) -> Result<Vec<(PathBuf, Arc<memmap2::Mmap>)>, ReadError> {
    bag_files(path)?
        .into_iter()
        .map(|f| map(&f).map(|m| (f, m)))
        .collect()
}

/// The topics of every file of a bag with their schema names, sorted, each once.
fn all_topics(files: &[(PathBuf, Arc<memmap2::Mmap>)]) -> Result<Vec<(String, String)>, ReadError> {
    let mut all = Vec::new();
    for (f, bytes) in files {
        all.extend(topics(f, bytes)?);
    }
    all.sort();
    all.dedup();
    Ok(all)
}

/// `topic`'s schema checked by `fits`; an error naming `what` and listing every topic
/// otherwise.
fn check_topic(
    path: &Path,
    topics: &[(String, String)],
    topic: &str,
    what: &str,
    fits: impl Fn(&str) -> bool,
) -> Result<(), ReadError> {
    let list = || {
        topics
            .iter()
            .map(|(t, s)| format!("{t} ({})", if s.is_empty() { "no schema" } else { s }))
            .collect::<Vec<_>>()
            .join(", ")
    };
    let reason = match topics.iter().find(|(t, _)| t == topic) {
        Some((_, schema)) if fits(schema) => return Ok(()),
        Some((_, schema)) => format!(
            "topic '{topic}' is a {schema}, not {what}; the bag has {}",
            list()
        ),
        None => format!("no topic '{topic}'; the bag has {}", list()),
    };
    Err(ReadError::Pairing {
        path: path.into(),
        reason,
    })
}

/// Opens the clouds of `cloud_topic` in the bag at `path` (a `.mcap` file or a
/// `ros2 bag record` folder), posed by `poses`.
pub fn open(path: &Path, cloud_topic: &str, poses: &PoseSource) -> Result<ScanIter, ReadError> {
    let files = mapped(path)?;
    let all = all_topics(&files)?;
    check_topic(
        path,
        &all,
        cloud_topic,
        "a sensor_msgs/msg/PointCloud2",
        |s| s.ends_with("PointCloud2"),
    )?;
    if let PoseSource::Topic(t) = poses {
        check_topic(path, &all, t, "an Odometry or a PoseStamped", |s| {
            s.ends_with("Odometry") || s.ends_with("PoseStamped")
        })?;
    }
    let trajectory = match poses {
        PoseSource::File(f) => {
            let entries = poses::read_sequence(f)?
                .into_iter()
                .map(|s| s.timestamp.map(|t| (t, s.pose)))
                .collect::<Option<Vec<_>>>()
                .ok_or_else(|| ReadError::Pose {
                    path: f.clone(),
                    line: 1,
                    reason: "pose file needs timestamps (TUM lines)".into(),
                })?;
            Trajectory::new(entries).map_err(|e| ReadError::Pose {
                path: f.clone(),
                line: 0,
                reason: e.to_string(),
            })?
        }
        PoseSource::Topic(topic) => {
            let mut entries = Vec::new();
            for (f, bytes) in &files {
                entries.extend(topic_poses(f, bytes, topic)?);
            }
            if entries.is_empty() {
                return Err(ReadError::Pairing {
                    path: path.into(),
                    reason: format!("no pose messages on topic '{topic}'"),
                });
            }
            Trajectory::new(entries).map_err(|e| ReadError::Pairing {
                path: path.into(),
                reason: format!("{topic}: {e}"),
            })?
        }
    };
    let (tx, rx) = std::sync::mpsc::sync_channel::<Result<PosedScan, ReadError>>(4);
    let (bag, topic) = (path.to_path_buf(), cloud_topic.to_string());
    std::thread::spawn(move || {
        let mut found = 0usize;
        for (path, bytes) in &files {
            let stream = match mcap::MessageStream::new(bytes) {
                Ok(s) => s,
                Err(e) => {
                    let _ = tx.send(Err(bag_error(path, e)));
                    return;
                }
            };
            for msg in stream {
                let item = msg.map_err(|e| bag_error(path, e)).and_then(|m| {
                    if m.channel.topic != topic {
                        return Ok(None);
                    }
                    found += 1;
                    let here = format!("{}#{}@{}", path.display(), topic, m.sequence);
                    let bad = |reason: String| ReadError::Format {
                        path: path.clone(),
                        reason: format!("{topic} message {}: {reason}", m.sequence),
                    };
                    let cloud: PointCloud2 = cdr::deserialize(&m.data)
                        .map_err(|e| bad(format!("not a CDR PointCloud2: {e}")))?;
                    let scan = decode_cloud(&cloud).map_err(bad)?;
                    let pose = trajectory.at(scan.timestamp, MAX_POSE_GAP_S).map_err(|e| {
                        ReadError::Pairing {
                            path: path.clone(),
                            reason: format!("{topic} message {}: {e}", m.sequence),
                        }
                    })?;
                    Ok(Some(PosedScan {
                        scan,
                        pose,
                        source: here,
                    }))
                });
                let stop = item.is_err();
                if let Some(i) = item.transpose() {
                    if tx.send(i).is_err() || stop {
                        return;
                    }
                }
            }
        }
        if found == 0 {
            let _ = tx.send(Err(ReadError::Pairing {
                path: bag,
                reason: format!("no messages on topic '{topic}'"),
            }));
        }
    });
    Ok(Box::new(rx.into_iter()))
}

/// The poses on `topic` in one file of a bag, as `(seconds, pose)`.
fn topic_poses(
    path: &Path,
    bytes: &[u8],
    topic: &str,
) -> Result<Vec<(f64, Isometry3<f64>)>, ReadError> {
    let mut entries = Vec::new();
    for msg in mcap::MessageStream::new(bytes).map_err(|e| bag_error(path, e))? {
        let m = msg.map_err(|e| bag_error(path, e))?;
        if m.channel.topic != topic {
            continue;
        }
        let schema = m
            .channel
            .schema
            .as_ref()
            .map(|s| s.name.clone())
            .unwrap_or_default();
        let bad = |reason: String| ReadError::Format {
            path: path.into(),
            reason: format!("{topic} message {}: {reason}", m.sequence),
        };
        let (stamp, pose) = if schema.ends_with("Odometry") {
            let o: OdometryHead =
                cdr::deserialize(&m.data).map_err(|e| bad(format!("not a CDR Odometry: {e}")))?;
            (o.header.stamp, o.pose)
        } else if schema.ends_with("PoseStamped") {
            let p: PoseStamped = cdr::deserialize(&m.data)
                .map_err(|e| bad(format!("not a CDR PoseStamped: {e}")))?;
            (p.header.stamp, p.pose)
        } else {
            return Err(bad(format!(
                "schema '{schema}' is neither nav_msgs/msg/Odometry nor geometry_msgs/msg/PoseStamped"
            )));
        };
        entries.push((stamp.seconds(), iso(&pose).map_err(bad)?));
    }
    Ok(entries)
}
