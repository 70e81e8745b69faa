//! A LiDAR scan and its pose.

use nalgebra::Isometry3;

/// One LiDAR sweep in the sensor frame.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Scan {
    /// Points in metres, sensor frame.
    pub points: Vec<[f32; 3]>,
    /// Per-point intensity, where the format has one.
    pub intensity: Option<Vec<f32>>,
    /// Seconds (the dataset's clock), or the scan's index where the format has none.
    pub timestamp: f64,
    /// Points dropped while reading because a coordinate was NaN or infinite.
    pub dropped_non_finite: usize,
}

impl Scan {
    /// A scan of `points` (and `intensity`), non-finite points dropped and counted.
    pub fn from_points(points: Vec<[f32; 3]>, intensity: Option<Vec<f32>>) -> Scan {
        let mut scan = Scan {
            points,
            intensity,
            ..Default::default()
        };
        scan.drop_non_finite();
        scan
    }

    /// Keeps the points (and intensities) whose coordinates are all finite, counting the
    /// rest in `dropped_non_finite`.
    pub fn drop_non_finite(&mut self) {
        // Most scans have none: one pass that allocates nothing.
        if self.points.iter().flatten().all(|v| v.is_finite()) {
            return;
        }
        let keep: Vec<bool> = self
            .points
            .iter()
            .map(|p| p.iter().all(|v| v.is_finite()))
            .collect();
        let before = self.points.len();
        let mut it = keep.iter();
        self.points.retain(|_| *it.next().unwrap_or(&false));
        if let Some(int) = &mut self.intensity {
            let mut it = keep.iter();
            int.retain(|_| *it.next().unwrap_or(&false));
        }
        self.dropped_non_finite += before - self.points.len();
    }
}

/// A scan paired with its sensor-to-world pose (f64: world coordinates such as UTM
/// northings need more than f32's 7 digits).
#[derive(Clone, Debug, PartialEq)]
pub struct PosedScan {
    /// The scan.
    pub scan: Scan,
    /// Sensor-to-world transform.
    pub pose: Isometry3<f64>,
    /// Where the scan came from (file, or file and message index).
    pub source: String,
}
