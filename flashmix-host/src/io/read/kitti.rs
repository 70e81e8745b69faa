//! KITTI odometry layout: `velodyne/NNNNNN.bin` (float32 x, y, z, intensity per point),
//! `poses.txt` (one 3x4 camera pose per scan), `calib.txt` (`Tr:` the velodyne-to-camera
//! transform) and optionally `times.txt` (seconds per scan). The poses may also sit where
//! the odometry dataset ships them, two levels up: `dataset/sequences/NN/` reads
//! `dataset/poses/NN.txt`.
//!
//! LiDAR poses are `Tr⁻¹ · P · Tr`: the camera poses expressed for the LiDAR, in the
//! frame of the first scan's LiDAR. Without `calib.txt`, `Tr` is the identity (poses
//! already belong to the LiDAR, as `flashmix simulate` writes them).

use super::binary::{self, BinLayout};
use super::{ScanIter, list_files};
use crate::io::error::ReadError;
use crate::io::poses::{self, from_matrix_numbers};
use crate::io::scan::{PosedScan, Scan};
use nalgebra::Isometry3;
use std::path::{Path, PathBuf};

/// Reads one KITTI `.bin` scan; a length that is not a multiple of 16 bytes is
/// [`ReadError::Truncated`]. Non-finite points are dropped and counted.
pub fn read_bin(path: &Path) -> Result<Scan, ReadError> {
    binary::read(path, BinLayout::XyziInterleaved)
}

/// Writes a KITTI `.bin` (x, y, z, intensity; intensity 0 where absent).
pub fn write_bin(path: &Path, scan: &Scan) -> Result<(), ReadError> {
    std::fs::write(path, binary::encode(scan, BinLayout::XyziInterleaved))
        .map_err(|e| ReadError::io(path, e))
}

/// The `Tr` of a KITTI `calib.txt`.
pub fn read_calib(path: &Path) -> Result<Isometry3<f64>, ReadError> {
    let text = crate::io::files::read_input_text(path, "a calibration or time file")
        .map_err(|e| ReadError::io(path, e))?;
    for (i, line) in text.lines().enumerate() {
        if let Some(rest) = line.trim().strip_prefix("Tr:") {
            let nums: Result<Vec<f64>, _> = rest.split_whitespace().map(str::parse).collect();
            let bad = |reason: String| ReadError::Pose {
                path: path.into(),
                line: i + 1,
                reason,
            };
            let nums = nums.map_err(|_| bad("Tr: has a value that is not a number".into()))?;
            return from_matrix_numbers(&nums).map_err(bad);
        }
    }
    Err(ReadError::Format {
        path: path.into(),
        reason: "no 'Tr:' line".into(),
    })
}

/// Opens a KITTI sequence folder.
pub fn open(dir: &Path) -> Result<ScanIter, ReadError> {
    let scans = list_files(&dir.join("velodyne"), "bin")?;
    let pose_path = pose_file(dir).ok_or_else(|| ReadError::Pairing {
        path: dir.join("poses.txt"),
        reason: format!(
            "no poses.txt, and no {} as the KITTI odometry dataset ships it: every scan needs a pose",
            shipped_poses(dir).map_or("../../poses/<sequence>.txt".into(), |p| p
                .display()
                .to_string())
        ),
    })?;
    let cam = poses::read_sequence(&pose_path)?;
    if cam.len() != scans.len() {
        return Err(ReadError::Pairing {
            path: pose_path,
            reason: format!("{} poses for {} scans in velodyne/", cam.len(), scans.len()),
        });
    }
    let calib = dir.join("calib.txt");
    let tr = if crate::io::files::present(&calib) {
        read_calib(&calib)?
    } else {
        Isometry3::identity()
    };
    let times = read_times(&dir.join("times.txt"), scans.len())?;
    let tr_inv = tr.inverse();
    let items: Vec<(PathBuf, Isometry3<f64>, f64)> = scans
        .into_iter()
        .zip(cam)
        .enumerate()
        .map(|(i, (p, c))| {
            (
                p,
                tr_inv * c.pose * tr,
                times.as_ref().map_or(i as f64, |t| t[i]),
            )
        })
        .collect();
    Ok(Box::new(items.into_iter().map(|(path, pose, t)| {
        let mut scan = read_bin(&path)?;
        scan.timestamp = t;
        Ok(PosedScan {
            scan,
            pose,
            source: path.display().to_string(),
        })
    })))
}

/// Where the dataset ships a sequence folder's poses: `<dataset>/poses/<NN>.txt` for
/// `<dataset>/sequences/<NN>`.
fn shipped_poses(dir: &Path) -> Option<PathBuf> {
    // `00` given from inside `sequences/` has no parents until it is made absolute.
    let dir = dir.canonicalize().unwrap_or_else(|_| dir.to_path_buf());
    let name = dir.file_name()?.to_str()?;
    let dataset = dir.parent()?.parent()?;
    Some(dataset.join("poses").join(format!("{name}.txt")))
}

/// The pose file of the sequence folder `dir`: its own `poses.txt`, else the one the
/// dataset ships two levels up.
fn pose_file(dir: &Path) -> Option<PathBuf> {
    let own = dir.join("poses.txt");
    if crate::io::files::present(&own) {
        return Some(own);
    }
    shipped_poses(dir).filter(|p| crate::io::files::present(p))
}

/// `times.txt`, if present: one time per scan, increasing.
fn read_times(path: &Path, n: usize) -> Result<Option<Vec<f64>>, ReadError> {
    if !crate::io::files::present(path) {
        return Ok(None);
    }
    let text = crate::io::files::read_input_text(path, "a calibration or time file")
        .map_err(|e| ReadError::io(path, e))?;
    let mut out = Vec::with_capacity(n);
    for (i, l) in text
        .lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
    {
        let bad = |reason: String| ReadError::Pose {
            path: path.into(),
            line: i + 1,
            reason,
        };
        let t =
            crate::io::words::finite_number(l.trim()).map_err(|e| bad(format!("{e} (a time)")))?;
        if out.last().is_some_and(|&p| t < p) {
            return Err(bad(format!(
                "time {t} is before the previous one: timestamps must not decrease"
            )));
        }
        out.push(t);
    }
    if out.len() != n {
        return Err(ReadError::Pairing {
            path: path.into(),
            reason: format!("{} times for {n} scans", out.len()),
        });
    }
    Ok(Some(out))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Two scans in `dataset/sequences/00` as the odometry dataset ships them, poses in
    /// `dataset/poses/00.txt` unless `own` puts them in the sequence folder.
    fn shipped(root: &Path) -> PathBuf {
        let seq = root.join("dataset/sequences/00");
        std::fs::create_dir_all(seq.join("velodyne")).unwrap();
        std::fs::create_dir_all(root.join("dataset/poses")).unwrap();
        for i in 0..2 {
            let scan = Scan::from_points(vec![[1.0 + i as f32, 2.0, 0.5]; 3], None);
            write_bin(&seq.join(format!("velodyne/{i:06}.bin")), &scan).unwrap();
        }
        std::fs::write(seq.join("times.txt"), "0.0\n0.1\n").unwrap();
        std::fs::write(
            root.join("dataset/poses/00.txt"),
            "1 0 0 0 0 1 0 0 0 0 1 0\n1 0 0 0 0 1 0 0 0 0 1 2.5\n",
        )
        .unwrap();
        seq
    }

    #[test]
    fn a_sequence_as_the_odometry_dataset_ships_it_reads_its_poses_two_levels_up() {
        let d = tempfile::tempdir().unwrap();
        let seq = shipped(d.path());
        let scans: Vec<_> = open(&seq).unwrap().collect::<Result<_, _>>().unwrap();
        assert_eq!(scans.len(), 2);
        // No calib.txt: the camera poses are the LiDAR's.
        assert_eq!(scans[1].pose.translation.vector.z, 2.5);
        // The folder of sequences reads the same way.
        let all = crate::io::dataset::open(
            &d.path().join("dataset/sequences"),
            &crate::io::dataset::Format::Auto,
        )
        .unwrap();
        assert_eq!(all.len(), 1);
        assert_eq!(all[0].0, "00");
        // So does the dataset root, and --sequences picks by name.
        let auto = crate::io::dataset::Format::Auto;
        let root = d.path().join("dataset");
        let picked =
            crate::io::dataset::open_all(std::slice::from_ref(&root), &auto, &["00".into()])
                .unwrap();
        assert_eq!(picked.len(), 1);
        let e = crate::io::dataset::open_all(&[root], &auto, &["00".into(), "07".into()])
            .err()
            .unwrap()
            .to_string();
        assert!(
            e.contains("no sequence named 07") && e.contains("holds 00"),
            "{e}"
        );
        // Without either pose file, the message names both places.
        std::fs::remove_file(d.path().join("dataset/poses/00.txt")).unwrap();
        let e = open(&seq).err().unwrap().to_string();
        assert!(
            e.contains("poses.txt") && e.contains("dataset/poses/00.txt"),
            "{e}"
        );
    }
}
