//! Opening what a user points `--input` at: a dataset folder in any supported layout,
//! or a folder of such folders (one sequence each, as `flashmix simulate` writes).

use crate::error::ReadError;
use crate::read::{self, ScanIter};
use std::path::Path;

/// Layouts that cannot be told from the files alone, or that the user names.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Format {
    /// Detect: KITTI (`velodyne/`), PCD or PLY folders, or a folder of those.
    Auto,
    /// Oxford Radar RobotCar (`velodyne_left`).
    Oxford,
    /// Mulran.
    Mulran,
    /// NCLT.
    Nclt,
    /// vReLoc (one `seq-XX` folder, or a folder of them).
    Vreloc,
    /// A ROS 2 bag (a `.mcap` file or a `ros2 bag record` folder): cloud topic and where
    /// the poses come from.
    Mcap {
        /// PointCloud2 topic.
        clouds: String,
        /// An Odometry or PoseStamped topic, or a TUM pose file.
        poses: read::mcap::PoseSource,
    },
}

fn has_ext(dir: &Path, ext: &str) -> bool {
    std::fs::read_dir(dir)
        .map(|rd| {
            rd.flatten().any(|e| {
                e.path()
                    .extension()
                    .is_some_and(|x| x.eq_ignore_ascii_case(ext))
            })
        })
        .unwrap_or(false)
}

/// A reader's opener.
type Opener = fn(&Path) -> Result<ScanIter, ReadError>;

fn detect(dir: &Path) -> Option<Opener> {
    if dir.join("velodyne").is_dir() {
        Some(read::kitti::open)
    } else if has_ext(&dir.join("clouds"), "pcd") || has_ext(dir, "pcd") {
        Some(read::pcd::open)
    } else if has_ext(&dir.join("clouds"), "ply") || has_ext(dir, "ply") {
        Some(read::ply::open)
    } else {
        None
    }
}

/// A `.mcap` file, or a folder `ros2 bag record` wrote.
fn is_bag(p: &Path) -> bool {
    if p.is_dir() {
        p.join("metadata.yaml").is_file() && has_ext(p, "mcap")
    } else {
        p.extension()
            .is_some_and(|x| x.eq_ignore_ascii_case("mcap"))
    }
}

fn name_of(p: &Path) -> String {
    p.file_name().map_or_else(
        || p.display().to_string(),
        |n| n.to_string_lossy().into_owned(),
    )
}

/// The named sequences at `path`, each a lazy scan iterator.
pub fn open(path: &Path, format: &Format) -> Result<Vec<(String, ScanIter)>, ReadError> {
    if !path.exists() {
        return Err(ReadError::io(
            path,
            std::io::Error::new(std::io::ErrorKind::NotFound, "no such file or folder"),
        ));
    }
    let single = |it: ScanIter| Ok(vec![(name_of(path), it)]);
    match format {
        Format::Oxford => single(read::benchmarks::oxford(path, "velodyne_left")?),
        Format::Mulran => single(read::benchmarks::mulran(path)?),
        Format::Nclt => single(read::benchmarks::nclt(path)?),
        Format::Mcap { clouds, poses } => single(read::mcap::open(path, clouds, poses)?),
        Format::Vreloc if has_ext(path, "bin") => single(read::benchmarks::vreloc(path)?),
        Format::Vreloc => subfolders(path)?
            .into_iter()
            .map(|d| Ok((name_of(&d), read::benchmarks::vreloc(&d)?)))
            .collect(),
        Format::Auto => {
            if is_bag(path) {
                let topics = read::mcap::bag_topics(path)?
                    .into_iter()
                    .map(|(t, s)| format!("{t} ({s})"))
                    .collect::<Vec<_>>()
                    .join(", ");
                return Err(ReadError::Format {
                    path: path.into(),
                    reason: format!(
                        "a ROS 2 bag: name its topics with --format mcap --cloud-topic <topic> --pose-topic <topic>; it has {topics}"
                    ),
                });
            }
            if let Some(open) = detect(path) {
                return single(open(path)?);
            }
            // The KITTI odometry dataset's root: its sequences are in `sequences/`.
            let sequences = path.join("sequences");
            if sequences.is_dir() && path.join("poses").is_dir() {
                return self::open(&sequences, format);
            }
            let subs: Vec<_> = subfolders(path)?
                .into_iter()
                .filter_map(|d| detect(&d).map(|o| (d, o)))
                .collect();
            if subs.is_empty() {
                return Err(ReadError::Format {
                    path: path.into(),
                    reason: "no dataset found: expected velodyne/ (KITTI), .pcd or .ply scans, or folders of those; name Oxford, Mulran, NCLT, vReLoc or MCAP inputs with --format".into(),
                });
            }
            subs.into_iter()
                .map(|(d, open)| Ok((name_of(&d), open(&d)?)))
                .collect()
        }
    }
}

/// How many scans `inputs` hold, where every reader knows its count up front (`None`
/// for a stream, such as a bag).
pub fn known_scans(inputs: &[(String, ScanIter)]) -> Option<usize> {
    inputs
        .iter()
        .map(|(_, it)| match it.size_hint() {
            (lo, Some(hi)) if lo == hi => Some(lo),
            _ => None,
        })
        .sum()
}

/// The sequences of every input, in order; with `only` non-empty, just the sequences
/// named there (`--sequences 00,02`), each of which must exist.
pub fn open_all(
    inputs: &[std::path::PathBuf],
    format: &Format,
    only: &[String],
) -> Result<Vec<(String, ScanIter)>, ReadError> {
    let mut out = Vec::new();
    for i in inputs {
        out.extend(open(i, format)?);
    }
    if only.is_empty() {
        return Ok(out);
    }
    if let Some(missing) = only.iter().find(|n| !out.iter().any(|(s, _)| s == *n)) {
        let held: Vec<&str> = out.iter().map(|(s, _)| s.as_str()).collect();
        return Err(ReadError::Format {
            path: inputs.first().cloned().unwrap_or_default(),
            reason: format!(
                "no sequence named {missing} (--sequences); the input holds {}",
                held.join(", ")
            ),
        });
    }
    out.retain(|(s, _)| only.contains(s));
    Ok(out)
}

fn subfolders(path: &Path) -> Result<Vec<std::path::PathBuf>, ReadError> {
    let mut v: Vec<_> = std::fs::read_dir(path)
        .map_err(|e| ReadError::io(path, e))?
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.is_dir())
        .collect();
    v.sort();
    Ok(v)
}

/// Fingerprint of what `paths` hold: every file under them (relative name, size and
/// modification time), in name order, hashed. A partial buffer build records it, so that
/// a build resumes only on the very files it started on (two worlds with the same folder
/// names used to be mixed into one buffer). Links to folders are not followed.
pub fn fingerprint(paths: &[std::path::PathBuf]) -> Result<u64, ReadError> {
    fn walk(root: &Path, at: &Path, out: &mut Vec<String>) -> Result<(), ReadError> {
        let m = std::fs::symlink_metadata(at).map_err(|e| ReadError::io(at, e))?;
        if m.is_dir() {
            let mut names: Vec<_> = std::fs::read_dir(at)
                .map_err(|e| ReadError::io(at, e))?
                .map(|e| e.map(|e| e.path()).map_err(|e| ReadError::io(at, e)))
                .collect::<Result<_, _>>()?;
            names.sort();
            for n in names {
                walk(root, &n, out)?;
            }
            return Ok(());
        }
        // A file, or what a link names (a dangling link is recorded as such).
        let (len, modified) = std::fs::metadata(at).map_or((u64::MAX, 0), |m| {
            let t = m
                .modified()
                .ok()
                .and_then(|t| t.duration_since(std::time::UNIX_EPOCH).ok());
            (m.len(), t.map_or(0, |d| d.as_nanos()))
        });
        let name = at.strip_prefix(root).unwrap_or(at).display();
        out.push(format!("{name} {len} {modified}"));
        Ok(())
    }
    let mut lines = Vec::new();
    for p in paths {
        lines.push(format!("input {}", p.display()));
        walk(p, p, &mut lines)?;
    }
    Ok(crate::backbone::hash64(lines.join("\n").as_bytes()))
}
