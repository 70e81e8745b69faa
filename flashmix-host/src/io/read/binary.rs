//! Binary point layouts of the public datasets, decoded from bytes.

use crate::io::error::ReadError;
use crate::io::scan::Scan;
use std::path::Path;

/// How points are packed in a binary scan file.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum BinLayout {
    /// Interleaved little-endian f32 `x y z i` per point (KITTI, Mulran Ouster).
    XyziInterleaved,
    /// Planar little-endian f32: all x, then all y, all z, all intensities (Oxford Radar
    /// RobotCar `velodyne_left/*.bin`, and vReLoc frames as the reference reads them).
    XyziPlanar,
    /// NCLT `velodyne_sync`: u16 x, y, z (`value * 0.005 - 100` metres), u8 intensity,
    /// u8 laser id, 8 bytes per point.
    Nclt,
}

impl BinLayout {
    /// Bytes per point (planar: per point over the four planes).
    pub const fn point_bytes(self) -> usize {
        match self {
            BinLayout::XyziInterleaved | BinLayout::XyziPlanar => 16,
            BinLayout::Nclt => 8,
        }
    }
}

fn f32_at(b: &[u8], i: usize) -> f32 {
    f32::from_le_bytes([b[4 * i], b[4 * i + 1], b[4 * i + 2], b[4 * i + 3]])
}

/// Decodes `bytes` (the contents of `path`, named in errors) in `layout`. Non-finite
/// points are dropped and counted.
pub fn decode(path: &Path, bytes: &[u8], layout: BinLayout) -> Result<Scan, ReadError> {
    let pb = layout.point_bytes();
    if bytes.len() % pb != 0 {
        return Err(ReadError::Truncated {
            path: path.into(),
            len: bytes.len() as u64,
            point_bytes: pb,
        });
    }
    let n = bytes.len() / pb;
    let (points, intensity): (Vec<[f32; 3]>, Vec<f32>) = match layout {
        BinLayout::XyziInterleaved => bytes
            .chunks_exact(16)
            .map(|c| {
                let v = |i: usize| f32_at(c, i);
                ([v(0), v(1), v(2)], v(3))
            })
            .unzip(),
        BinLayout::XyziPlanar => (0..n)
            .map(|k| {
                (
                    [
                        f32_at(bytes, k),
                        f32_at(bytes, n + k),
                        f32_at(bytes, 2 * n + k),
                    ],
                    f32_at(bytes, 3 * n + k),
                )
            })
            .unzip(),
        BinLayout::Nclt => bytes
            .chunks_exact(8)
            .map(|c| {
                let v =
                    |i: usize| u16::from_le_bytes([c[2 * i], c[2 * i + 1]]) as f32 * 0.005 - 100.0;
                ([v(0), v(1), v(2)], c[6] as f32)
            })
            .unzip(),
    };
    if layout != BinLayout::Nclt {
        check_intensity(path, &intensity, bytes.len())?;
    }
    let scan = Scan::from_points(points, Some(intensity));
    Ok(scan)
}

/// Share of negative intensities above which a scan is not `x y z i` at all.
pub const MAX_NEGATIVE_INTENSITY: f64 = 0.02;

/// Fails when more than [`MAX_NEGATIVE_INTENSITY`] of the intensities are negative: no
/// sensor returns those, but an `x y z`-only file (12 bytes a point) whose size happens
/// to be a multiple of 16 reads as `x y z i` with other points' coordinates as
/// intensities, about half of them negative.
fn check_intensity(path: &Path, intensity: &[f32], len: usize) -> Result<(), ReadError> {
    let negative = intensity.iter().filter(|v| **v < 0.0).count();
    if intensity.len() >= 16 && negative as f64 > MAX_NEGATIVE_INTENSITY * intensity.len() as f64 {
        return Err(ReadError::Format {
            path: path.into(),
            reason: format!(
                "{negative} of {} intensities are negative: this looks like x y z only (12 bytes a point{}), not x y z intensity (16 bytes a point)",
                intensity.len(),
                if len % 12 == 0 {
                    format!(", {} points", len / 12)
                } else {
                    String::new()
                }
            ),
        });
    }
    Ok(())
}

/// Reads and decodes one binary scan file.
pub fn read(path: &Path, layout: BinLayout) -> Result<Scan, ReadError> {
    let bytes = crate::io::files::read_input(path, "a scan").map_err(|e| ReadError::io(path, e))?;
    decode(path, &bytes, layout)
}

/// Encodes a scan in `layout` (intensity 0 where absent), for writing test data and
/// converting datasets.
pub fn encode(scan: &Scan, layout: BinLayout) -> Vec<u8> {
    let n = scan.points.len();
    let int = |i: usize| {
        scan.intensity
            .as_ref()
            .and_then(|v| v.get(i))
            .copied()
            .unwrap_or(0.0)
    };
    let mut out = Vec::with_capacity(n * layout.point_bytes());
    match layout {
        BinLayout::XyziInterleaved => {
            for (i, p) in scan.points.iter().enumerate() {
                for v in [p[0], p[1], p[2], int(i)] {
                    out.extend_from_slice(&v.to_le_bytes());
                }
            }
        }
        BinLayout::XyziPlanar => {
            for c in 0..4 {
                for (i, p) in scan.points.iter().enumerate() {
                    let v = if c < 3 { p[c] } else { int(i) };
                    out.extend_from_slice(&v.to_le_bytes());
                }
            }
        }
        BinLayout::Nclt => {
            for (i, p) in scan.points.iter().enumerate() {
                for v in p {
                    let q = ((v + 100.0) / 0.005).round().clamp(0.0, 65535.0) as u16;
                    out.extend_from_slice(&q.to_le_bytes());
                }
                out.push(int(i).clamp(0.0, 255.0) as u8);
                out.push(0);
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_xyz_only_file_is_not_taken_for_xyz_intensity() {
        // 48 points of x y z (576 bytes, also a multiple of 16), around the sensor.
        let mut bytes = Vec::new();
        for k in 0..48 {
            let a = k as f32 * 0.4;
            for v in [20.0 * a.cos(), 15.0 * a.sin(), -1.5 + 0.1 * k as f32] {
                bytes.extend_from_slice(&v.to_le_bytes());
            }
        }
        for layout in [BinLayout::XyziInterleaved, BinLayout::XyziPlanar] {
            let e = decode(Path::new("x.bin"), &bytes, layout)
                .unwrap_err()
                .to_string();
            assert!(
                e.contains("x.bin") && e.contains("x y z only") && e.contains("48 points"),
                "{e}"
            );
        }
        // Real x y z i with non-negative intensities reads.
        let scan = Scan::from_points(vec![[1.0, -2.0, 3.0]; 40], Some(vec![0.25; 40]));
        let ok = encode(&scan, BinLayout::XyziInterleaved);
        assert_eq!(
            decode(Path::new("k.bin"), &ok, BinLayout::XyziInterleaved)
                .unwrap()
                .points
                .len(),
            40
        );
    }

    #[test]
    fn every_layout_round_trips() {
        let scan = Scan {
            points: vec![[1.5, -2.25, 0.5], [10.0, 20.0, -1.0], [-50.0, 3.0, 2.0]],
            intensity: Some(vec![3.0, 7.0, 200.0]),
            ..Default::default()
        };
        for layout in [
            BinLayout::XyziInterleaved,
            BinLayout::XyziPlanar,
            BinLayout::Nclt,
        ] {
            let bytes = encode(&scan, layout);
            assert_eq!(bytes.len(), 3 * layout.point_bytes());
            let back = decode(Path::new("x.bin"), &bytes, layout).unwrap();
            for (a, b) in back.points.iter().zip(&scan.points) {
                for k in 0..3 {
                    assert!((a[k] - b[k]).abs() <= 0.0025, "{layout:?}: {a:?} vs {b:?}");
                }
            }
            assert_eq!(back.intensity, scan.intensity);
            let e = decode(Path::new("x.bin"), &bytes[..bytes.len() - 1], layout).unwrap_err();
            assert!(e.to_string().contains("x.bin"));
        }
    }

    #[test]
    fn planar_is_not_interleaved() {
        let scan = Scan {
            points: vec![[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]],
            ..Default::default()
        };
        let planar = encode(&scan, BinLayout::XyziPlanar);
        assert_eq!(
            f32_at(&planar, 1),
            4.0,
            "second value is the second point's x"
        );
    }
}
