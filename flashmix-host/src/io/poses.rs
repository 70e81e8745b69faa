//! Pose files: KITTI 3x4 lines, 4x4 matrices (one per line or over four lines) and TUM
//! lines (`t x y z qx qy qz qw`), one file per scan or one per sequence.
//!
//! Every pose is checked to be a rigid transform (orthonormal rotation with determinant
//! +1, bottom row `0 0 0 1`); a bad one is a [`ReadError::Pose`] naming the line.

use crate::io::error::ReadError;
use flashmix_core::pose::Pose;
use nalgebra::{Isometry3, Matrix3, Quaternion, Translation3, UnitQuaternion};
use std::path::Path;

/// Tolerance on `RᵀR = I` and `det R = 1`.
const ORTHO_TOL: f64 = 1e-3;

/// A pose as read, with the timestamp where the format carries one.
#[derive(Clone, Debug, PartialEq)]
pub struct StampedPose {
    /// Seconds, for TUM lines.
    pub timestamp: Option<f64>,
    /// Sensor-to-world.
    pub pose: Isometry3<f64>,
}

/// A rigid transform from 12 (3x4) or 16 (4x4) row-major numbers.
pub fn from_matrix_numbers(v: &[f64]) -> Result<Isometry3<f64>, String> {
    if v.len() != 12 && v.len() != 16 {
        return Err(format!("expected 12 or 16 numbers, found {}", v.len()));
    }
    // NaN would pass the tolerance tests below (comparisons with NaN are false) and
    // then hang the rotation extraction: refuse non-finite entries first.
    if let Some(i) = v.iter().position(|x| !x.is_finite()) {
        return Err(format!(
            "entry {} of the matrix is not a finite number",
            i + 1
        ));
    }
    if v.len() == 16 {
        let bottom = [v[12], v[13], v[14], v[15]];
        if (bottom[0].abs() + bottom[1].abs() + bottom[2].abs()) > 1e-9
            || (bottom[3] - 1.0).abs() > 1e-9
        {
            return Err(format!("bottom row {bottom:?} is not 0 0 0 1"));
        }
    }
    let r = Matrix3::new(v[0], v[1], v[2], v[4], v[5], v[6], v[8], v[9], v[10]);
    let err = (r.transpose() * r - Matrix3::identity()).abs().max();
    if !err.is_finite() || err > ORTHO_TOL {
        return Err(format!(
            "rotation is not orthonormal (|RᵀR - I| = {err:.2e})"
        ));
    }
    let det = r.determinant();
    if (det - 1.0).abs() > ORTHO_TOL {
        return Err(format!("rotation has determinant {det:.4}, not +1"));
    }
    let t = Translation3::new(v[3], v[7], v[11]);
    if !(t.x.is_finite() && t.y.is_finite() && t.z.is_finite()) {
        return Err("translation is not finite".into());
    }
    Ok(Isometry3::from_parts(t, UnitQuaternion::from_matrix(&r)))
}

/// A rigid transform from `x y z qx qy qz qw` (TUM order, quaternion normalised).
pub fn from_tum(v: &[f64]) -> Result<Isometry3<f64>, String> {
    if v.len() != 7 {
        return Err(format!(
            "expected x y z qx qy qz qw, found {} numbers",
            v.len()
        ));
    }
    if let Some(i) = v.iter().position(|x| !x.is_finite()) {
        return Err(format!("value {} is not a finite number", i + 1));
    }
    let q = Quaternion::new(v[6], v[3], v[4], v[5]);
    let n = q.norm();
    if !n.is_finite() || (n - 1.0).abs() > 0.01 {
        return Err(format!("quaternion norm {n:.4} is not 1"));
    }
    Ok(Isometry3::from_parts(
        Translation3::new(v[0], v[1], v[2]),
        UnitQuaternion::from_quaternion(q),
    ))
}

fn numbers(line: &str) -> Result<Vec<f64>, String> {
    line.split(|c: char| c.is_whitespace() || c == ',')
        .filter(|s| !s.is_empty())
        .map(crate::io::words::finite_number)
        .collect()
}

fn read_text(path: &Path) -> Result<String, ReadError> {
    crate::io::files::read_input_text(path, "a pose file").map_err(|e| ReadError::io(path, e))
}

/// Content lines with their 1-based numbers (blank lines and `#` comments skipped).
fn lines(text: &str) -> impl Iterator<Item = (usize, &str)> {
    text.lines()
        .enumerate()
        .map(|(i, l)| (i + 1, l.trim()))
        .filter(|(_, l)| !l.is_empty() && !l.starts_with('#'))
}

/// One pose from a file holding a single pose: 12 or 16 numbers (over any number of
/// lines), or one TUM line (with or without its timestamp).
pub fn read_single(path: &Path) -> Result<StampedPose, ReadError> {
    let text = read_text(path)?;
    let mut all = Vec::new();
    for (line, l) in lines(&text) {
        all.extend(numbers(l).map_err(|reason| ReadError::Pose {
            path: path.into(),
            line,
            reason,
        })?);
    }
    let bad = |reason| ReadError::Pose {
        path: path.into(),
        line: 1,
        reason,
    };
    match all.len() {
        12 | 16 => Ok(StampedPose {
            timestamp: None,
            pose: from_matrix_numbers(&all).map_err(bad)?,
        }),
        8 => Ok(StampedPose {
            timestamp: Some(all[0]),
            pose: from_tum(&all[1..]).map_err(bad)?,
        }),
        7 => Ok(StampedPose {
            timestamp: None,
            pose: from_tum(&all).map_err(bad)?,
        }),
        n => Err(bad(format!("{n} numbers: not a 3x4, 4x4 or TUM pose"))),
    }
}

/// All poses of a sequence file: one KITTI 3x4 line (12 numbers), one 4x4 line (16) or
/// one TUM line (8) per pose, or 4x4 matrices over four lines of 4. The format is taken
/// from the first line and must hold for every line.
pub fn read_sequence(path: &Path) -> Result<Vec<StampedPose>, ReadError> {
    let text = read_text(path)?;
    let mut rows: Vec<(usize, Vec<f64>)> = Vec::new();
    for (line, l) in lines(&text) {
        let v = numbers(l).map_err(|reason| ReadError::Pose {
            path: path.into(),
            line,
            reason,
        })?;
        rows.push((line, v));
    }
    let width = rows.first().map_or(0, |r| r.1.len());
    let mut out = Vec::with_capacity(rows.len());
    let bad = |line, reason| ReadError::Pose {
        path: path.into(),
        line,
        reason,
    };
    if width == 4 {
        if rows.len() % 4 != 0 {
            return Err(bad(
                rows.last().map_or(1, |r| r.0),
                "4x4 matrices need a multiple of four lines".into(),
            ));
        }
        for chunk in rows.chunks(4) {
            let line = chunk[0].0;
            let mut v = Vec::with_capacity(16);
            for (l, r) in chunk {
                if r.len() != 4 {
                    return Err(bad(*l, format!("expected 4 numbers, found {}", r.len())));
                }
                v.extend_from_slice(r);
            }
            out.push(StampedPose {
                timestamp: None,
                pose: from_matrix_numbers(&v).map_err(|e| bad(line, e))?,
            });
        }
        return Ok(out);
    }
    for (line, v) in rows {
        if v.len() != width {
            return Err(bad(
                line,
                format!(
                    "expected {width} numbers like the first line, found {}",
                    v.len()
                ),
            ));
        }
        let p = match width {
            12 | 16 => StampedPose {
                timestamp: None,
                pose: from_matrix_numbers(&v).map_err(|e| bad(line, e))?,
            },
            8 => StampedPose {
                timestamp: Some(v[0]),
                pose: from_tum(&v[1..]).map_err(|e| bad(line, e))?,
            },
            n => {
                return Err(bad(
                    line,
                    format!("{n} numbers: not a KITTI (12), 4x4 (16) or TUM (8) line"),
                ));
            }
        };
        out.push(p);
    }
    Ok(out)
}

/// Timestamped poses (strictly increasing times), interpolated to scan times: linear in
/// translation, spherical in rotation.
#[derive(Clone, Debug, PartialEq)]
pub struct Trajectory {
    times: Vec<f64>,
    poses: Vec<Isometry3<f64>>,
}

/// Why a trajectory cannot be built or queried.
#[derive(Clone, Debug, PartialEq)]
pub enum TrajectoryError {
    /// Entry `index` is not later than the one before it.
    Unsorted {
        /// Index of the offending entry.
        index: usize,
    },
    /// The time lies outside the trajectory (no pose can be interpolated).
    OutOfRange {
        /// The time asked for.
        t: f64,
        /// First and last times of the trajectory.
        span: (f64, f64),
    },
    /// The gap around the time is longer than the allowed maximum.
    Gap {
        /// The time asked for.
        t: f64,
        /// The gap in seconds.
        gap: f64,
    },
}

impl std::fmt::Display for TrajectoryError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            TrajectoryError::Unsorted { index } => write!(
                f,
                "pose {index} is not later than the one before: timestamps must increase"
            ),
            TrajectoryError::OutOfRange { t, span } => write!(
                f,
                "no pose at time {t}: poses cover {} to {}",
                span.0, span.1
            ),
            TrajectoryError::Gap { t, gap } => write!(
                f,
                "no pose near time {t}: the poses around it are {gap:.3} s apart"
            ),
        }
    }
}

impl Trajectory {
    /// A trajectory from `(time, pose)` pairs in increasing time order.
    pub fn new(entries: Vec<(f64, Isometry3<f64>)>) -> Result<Self, TrajectoryError> {
        if let Some(index) = entries
            .windows(2)
            .position(|w| w[1].0.partial_cmp(&w[0].0) != Some(std::cmp::Ordering::Greater))
        {
            return Err(TrajectoryError::Unsorted { index: index + 1 });
        }
        let (times, poses) = entries.into_iter().unzip();
        Ok(Trajectory { times, poses })
    }

    /// Number of poses.
    pub fn len(&self) -> usize {
        self.times.len()
    }

    /// Whether there are no poses.
    pub fn is_empty(&self) -> bool {
        self.times.is_empty()
    }

    /// The pose at time `t`, interpolated between its neighbours, which must be at most
    /// `max_gap` seconds apart.
    pub fn at(&self, t: f64, max_gap: f64) -> Result<Isometry3<f64>, TrajectoryError> {
        let span = (
            self.times.first().copied().unwrap_or(f64::NAN),
            self.times.last().copied().unwrap_or(f64::NAN),
        );
        if self.times.is_empty() || t.is_nan() || t < span.0 || t > span.1 {
            return Err(TrajectoryError::OutOfRange { t, span });
        }
        let i = self.times.partition_point(|&x| x <= t);
        if i == self.times.len() {
            return Ok(self.poses[i - 1]);
        }
        let (t0, t1) = (self.times[i - 1], self.times[i]);
        if t1 - t0 > max_gap {
            return Err(TrajectoryError::Gap { t, gap: t1 - t0 });
        }
        Ok(self.poses[i - 1].lerp_slerp(&self.poses[i], (t - t0) / (t1 - t0)))
    }
}

/// A pose as a KITTI line: the top 3x4 of the matrix, row-major, full precision.
pub fn write_kitti_line(pose: &Isometry3<f64>) -> String {
    let m = pose.to_homogeneous();
    let mut v = Vec::with_capacity(12);
    for r in 0..3 {
        for c in 0..4 {
            v.push(format!("{:e}", m[(r, c)]));
        }
    }
    v.join(" ")
}

/// A pose as a TUM line: `t x y z qx qy qz qw`.
pub fn write_tum_line(t: f64, pose: &Isometry3<f64>) -> String {
    let p = pose.translation.vector;
    let q = pose.rotation;
    format!(
        "{t:.6} {} {} {} {} {} {} {}",
        p.x, p.y, p.z, q.i, q.j, q.k, q.w
    )
}

/// A pose of the core (f32) as the host's pose, the one conversion at the core's edge:
/// the position widened, the rotation normalised in f64.
pub fn from_core(p: &Pose) -> Isometry3<f64> {
    let (t, q) = (p.translation, p.rotation);
    Isometry3::from_parts(
        Translation3::new(t[0] as f64, t[1] as f64, t[2] as f64),
        UnitQuaternion::new_normalize(Quaternion::new(
            q.w as f64, q.x as f64, q.y as f64, q.z as f64,
        )),
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::io::Write;

    fn file(text: &str) -> tempfile::NamedTempFile {
        let mut f = tempfile::NamedTempFile::new().unwrap();
        f.write_all(text.as_bytes()).unwrap();
        f
    }

    #[test]
    fn nan_and_infinite_entries_are_refused_not_hung_on() {
        // A NaN in a rotation entry once slipped through the tolerance tests and hung the
        // rotation extraction; every entry of every form is checked first now.
        for text in [
            "1 0 0 0 0 nan 0 0 0 0 1 0\n",
            "1 0 0 0\n0 1 0 0\n0 0 inf 0\n0 0 0 1\n",
            "1 0 0 0 0 1 0 0 0 0 1 0 0 0 0 nan\n",
            "1 0 0 0 0 1 0 0 0 0 1 -inf\n",
        ] {
            let e = read_sequence(file(text).path()).unwrap_err().to_string();
            assert!(e.contains("not a finite number"), "{text}: {e}");
        }
        let e = read_sequence(file("0.0 1 2 3 nan 0 0 1\n").path())
            .unwrap_err()
            .to_string();
        assert!(e.contains("not a finite number"), "{e}");
        assert!(from_matrix_numbers(&[f64::NAN; 12]).is_err());
    }

    #[test]
    fn kitti_tum_and_4x4_agree() {
        // 90 degrees about z, at (1, 2, 3).
        let kitti = file("0 -1 0 1 1 0 0 2 0 0 1 3\n");
        let m4 = file("0 -1 0 1\n1 0 0 2\n0 0 1 3\n0 0 0 1\n");
        let h = std::f64::consts::FRAC_1_SQRT_2;
        let tum = file(&format!("# t x y z qx qy qz qw\n12.5 1 2 3 0 0 {h} {h}\n"));
        let a = read_sequence(kitti.path()).unwrap();
        let b = read_sequence(m4.path()).unwrap();
        let c = read_sequence(tum.path()).unwrap();
        assert_eq!(c[0].timestamp, Some(12.5));
        for p in [&b[0], &c[0]] {
            assert!((p.pose.translation.vector - a[0].pose.translation.vector).norm() < 1e-12);
            assert!(p.pose.rotation.angle_to(&a[0].pose.rotation) < 1e-9);
        }
        assert!(read_single(m4.path()).is_ok() && read_single(kitti.path()).is_ok());
    }

    #[test]
    fn trajectory_interpolates_and_refuses_outside() {
        let a = Isometry3::translation(0.0, 0.0, 0.0);
        let b = Isometry3::new(
            nalgebra::Vector3::new(2.0, 0.0, 0.0),
            nalgebra::Vector3::new(0.0, 0.0, 1.0),
        );
        let tr = Trajectory::new(vec![(10.0, a), (12.0, b)]).unwrap();
        let mid = tr.at(11.0, 5.0).unwrap();
        assert!((mid.translation.x - 1.0).abs() < 1e-12);
        assert!((mid.rotation.angle() - 0.5).abs() < 1e-12);
        assert_eq!(tr.at(12.0, 5.0).unwrap(), b);
        assert!(matches!(
            tr.at(9.0, 5.0),
            Err(TrajectoryError::OutOfRange { .. })
        ));
        assert!(matches!(tr.at(11.0, 1.0), Err(TrajectoryError::Gap { .. })));
        assert_eq!(
            Trajectory::new(vec![(1.0, a), (1.0, b)]),
            Err(TrajectoryError::Unsorted { index: 1 })
        );
    }

    #[test]
    fn bad_poses_name_the_line() {
        let f = file("1 0 0 0 0 1 0 0 0 0 1 0\n1 0 0 0 0 2 0 0 0 0 1 0\n");
        let e = read_sequence(f.path()).unwrap_err().to_string();
        assert!(e.contains(":2:") && e.contains("orthonormal"), "{e}");
        let f = file("1 0 0 0 0 1 0 0 0 0 1 0\n1 0 0 0 0 1 0 0 0 0 1\n");
        assert!(
            read_sequence(f.path())
                .unwrap_err()
                .to_string()
                .contains(":2:")
        );
        let f = file("1 0 0 0 0 1 0 0 0 0 1 x\n");
        assert!(
            read_sequence(f.path())
                .unwrap_err()
                .to_string()
                .contains("'x' is not a number")
        );
        let f = file("-1 0 0 0 0 1 0 0 0 0 1 0\n");
        assert!(
            read_sequence(f.path())
                .unwrap_err()
                .to_string()
                .contains("determinant")
        );
    }
}
