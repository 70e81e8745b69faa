//! Opening what a user points `--input` at: a dataset folder in any supported layout,
//! or a folder of such folders (one sequence each, as `flashmix simulate` writes).

use crate::io::error::ReadError;
use crate::io::read::{self, ScanIter};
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

/// Keeps of one sequence's scans the first and then each one at least `min_spacing`
/// metres from the last kept (the reference trains on Oxford one scan per metre);
/// errors pass through. `min_spacing <= 0` keeps every scan.
pub fn thin(scans: ScanIter, min_spacing: f64) -> ScanIter {
    if min_spacing <= 0.0 {
        return scans;
    }
    let mut last: Option<nalgebra::Vector3<f64>> = None;
    Box::new(scans.filter(move |r| {
        let Ok(s) = r else { return true };
        let at = s.pose.translation.vector;
        let keep = last.is_none_or(|l| (at - l).norm() >= min_spacing);
        if keep {
            last = Some(at);
        }
        keep
    }))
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

/// What the input files of a build were: one `[name, entry]` pair of hashes per file
/// under the inputs (the path; the path, size and modification time), in walk order.
/// A partial build resumes only on the same files, or, after a failed read, on files
/// that differ only in the one whose read failed ([`InputFiles::differ_only_in`]).
/// Empty: not known.
#[derive(Clone, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct InputFiles(pub Vec<[u64; 2]>);

impl InputFiles {
    /// The name hash of `path` as [`fingerprint`] records it.
    pub fn name_hash(path: &Path) -> u64 {
        crate::io::checksum::hash64(path.display().to_string().as_bytes())
    }

    /// Whether `self` and `other` list the same files but for those named `name` (a
    /// [`InputFiles::name_hash`]): changed, removed or added.
    pub fn differ_only_in(&self, other: &InputFiles, name: u64) -> bool {
        let (a, b): (std::collections::HashSet<_>, std::collections::HashSet<_>) =
            (self.0.iter().collect(), other.0.iter().collect());
        a.symmetric_difference(&b).all(|e| e[0] == name)
    }
}

/// The [`InputFiles`] under `paths` (files, and folders walked in name order; links to
/// folders are not followed). A partial buffer build records it, so that two worlds with
/// the same folder names are never mixed into one buffer.
pub fn fingerprint(paths: &[std::path::PathBuf]) -> Result<InputFiles, ReadError> {
    fn walk(at: &Path, out: &mut Vec<[u64; 2]>) -> Result<(), ReadError> {
        let m = std::fs::symlink_metadata(at).map_err(|e| ReadError::io(at, e))?;
        if m.is_dir() {
            let mut names: Vec<_> = std::fs::read_dir(at)
                .map_err(|e| ReadError::io(at, e))?
                .map(|e| e.map(|e| e.path()).map_err(|e| ReadError::io(at, e)))
                .collect::<Result<_, _>>()?;
            names.sort();
            for n in names {
                walk(&n, out)?;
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
        let name = at.display().to_string();
        let entry = format!("{name} {len} {modified}");
        out.push([
            crate::io::checksum::hash64(name.as_bytes()),
            crate::io::checksum::hash64(entry.as_bytes()),
        ]);
        Ok(())
    }
    let mut files = Vec::new();
    for p in paths {
        walk(p, &mut files)?;
    }
    Ok(InputFiles(files))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::io::scan::{PosedScan, Scan};

    #[test]
    fn thinning_keeps_one_scan_per_spacing_and_passes_errors() {
        // Scans every 0.3 m along x, one unreadable among them.
        let scans = (0..12).map(|i| {
            if i == 5 {
                return Err(ReadError::Format {
                    path: "scan5.bin".into(),
                    reason: "damaged".into(),
                });
            }
            Ok(PosedScan {
                scan: Scan::from_points(vec![[1.0, 0.0, 0.0]], None),
                pose: nalgebra::Isometry3::translation(i as f64 * 0.3, 0.0, 0.0),
                source: format!("scan{i}.bin"),
            })
        });
        let kept: Vec<String> = thin(Box::new(scans), 1.0)
            .map(|r| r.map_or_else(|e| e.to_string(), |s| s.source))
            .collect();
        // 0, 1.2 and 2.4 m: each at least 1 m past the last kept (3.3 m is 0.9 m on).
        assert_eq!(kept.len(), 4, "{kept:?}");
        assert_eq!(kept[0], "scan0.bin");
        assert_eq!(kept[1], "scan4.bin");
        assert!(kept[2].contains("damaged"));
        assert_eq!(kept[3], "scan8.bin");
        let all = (0..3).map(|i| {
            Ok(PosedScan {
                scan: Scan::from_points(vec![[1.0, 0.0, 0.0]], None),
                pose: nalgebra::Isometry3::translation(0.0, 0.0, i as f64 * 0.01),
                source: String::new(),
            })
        });
        assert_eq!(thin(Box::new(all), 0.0).count(), 3);
    }
}
