//! Trajectory pictures: ground truth against predicted positions, seen from above, as a
//! PNG. Drawn with plotters' bitmap backend and no text, so no font is needed.

use plotters::prelude::*;
use std::path::Path;

/// Writes a `size x size` PNG of the xy positions: ground truth as a grey line, each
/// prediction as a red dot joined to its ground truth by a faint line.
pub fn trajectory_png(
    path: &Path,
    truth: &[[f64; 2]],
    predicted: &[[f64; 2]],
    size: u32,
) -> Result<(), String> {
    let root = BitMapBackend::new(path, (size, size)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| e.to_string())?;
    let all = truth.iter().chain(predicted);
    let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
    for p in all.clone() {
        for k in 0..2 {
            lo[k] = lo[k].min(p[k]);
            hi[k] = hi[k].max(p[k]);
        }
    }
    if !lo[0].is_finite() {
        return root.present().map_err(|e| e.to_string());
    }
    let span = (hi[0] - lo[0]).max(hi[1] - lo[1]).max(1e-6);
    let margin = size as f64 * 0.05;
    let scale = (size as f64 - 2.0 * margin) / span;
    let px = |p: &[f64; 2]| {
        (
            (margin + (p[0] - lo[0]) * scale) as i32,
            (size as f64 - margin - (p[1] - lo[1]) * scale) as i32,
        )
    };
    let err = |e: DrawingAreaErrorKind<_>| e.to_string();
    for (t, p) in truth.iter().zip(predicted) {
        root.draw(&PathElement::new(
            vec![px(t), px(p)],
            RGBColor(255, 190, 190),
        ))
        .map_err(err)?;
    }
    root.draw(&PathElement::new(
        truth.iter().map(px).collect::<Vec<_>>(),
        ShapeStyle::from(&RGBColor(90, 90, 90)).stroke_width(2),
    ))
    .map_err(err)?;
    for p in predicted {
        root.draw(&Circle::new(px(p), 2, RED.filled()))
            .map_err(err)?;
    }
    root.present().map_err(|e| e.to_string())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn writes_a_png() {
        let d = tempfile::tempdir().unwrap();
        let path = d.path().join("t.png");
        let truth: Vec<[f64; 2]> = (0..50)
            .map(|i| [i as f64, (i as f64 * 0.2).sin() * 10.0])
            .collect();
        let pred: Vec<[f64; 2]> = truth.iter().map(|p| [p[0] + 1.0, p[1] - 1.0]).collect();
        trajectory_png(&path, &truth, &pred, 200).unwrap();
        let bytes = std::fs::read(&path).unwrap();
        assert_eq!(&bytes[1..4], b"PNG");
    }
}
