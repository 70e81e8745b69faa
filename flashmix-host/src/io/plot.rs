//! Trajectory pictures: ground truth against one model's predicted positions seen from
//! above, axes in metres at one scale for both, a legend and a title with the median
//! errors; below it the translation and rotation error of every scan along the
//! sequence. Drawn with plotters' bitmap backend and the DejaVu Sans font built into the
//! binary (`assets/`, Bitstream Vera licence), so no system font is needed.

use plotters::prelude::*;
use plotters::style::{FontStyle, register_font};
use std::path::Path;
use std::sync::Once;

/// The font every label is drawn in.
const FONT: &[u8] = include_bytes!("../../assets/DejaVuSans.ttf");
const FAMILY: &str = "sans-serif";

/// What one picture shows.
#[derive(Clone, Copy, Debug)]
pub struct TrajectoryPlot<'a> {
    /// The title: the sequence, the model and its median errors.
    pub title: &'a str,
    /// The model's name in the legend.
    pub model: &'a str,
    /// Recorded xy positions (metres).
    pub truth: &'a [[f64; 2]],
    /// Predicted xy positions, one per recorded one.
    pub predicted: &'a [[f64; 2]],
    /// Translation error of each scan (metres).
    pub t_err: &'a [f64],
    /// Rotation error of each scan (degrees).
    pub r_err: &'a [f64],
}

fn font() {
    static REGISTER: Once = Once::new();
    REGISTER.call_once(|| {
        // The bytes are the ones built in; a font plotters cannot parse leaves the
        // pictures without text rather than failing them.
        let _ = register_font(FAMILY, FontStyle::Normal, FONT);
    });
}

/// Writes `plot` as a PNG `size` pixels wide (and 1.35 times as high) at `path`.
pub fn trajectory_png(path: &Path, plot: &TrajectoryPlot<'_>, size: u32) -> Result<(), String> {
    font();
    let err = |e: DrawingAreaErrorKind<_>| e.to_string();
    let height = size * 135 / 100;
    let root = BitMapBackend::new(path, (size, height)).into_drawing_area();
    root.fill(&WHITE).map_err(err)?;
    let (top, bottom) = root.split_vertically(size);
    let pts = || {
        plot.truth
            .iter()
            .chain(plot.predicted)
            .filter(|p| p[0].is_finite() && p[1].is_finite())
    };
    let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
    for p in pts() {
        for k in 0..2 {
            lo[k] = lo[k].min(p[k]);
            hi[k] = hi[k].max(p[k]);
        }
    }
    if !lo[0].is_finite() {
        return root.present().map_err(err);
    }
    // One scale on both axes: the square of the larger span, centred.
    let span = (hi[0] - lo[0]).max(hi[1] - lo[1]).max(1.0) * 1.05;
    let mid = [(lo[0] + hi[0]) / 2.0, (lo[1] + hi[1]) / 2.0];
    let mut chart = ChartBuilder::on(&top)
        .caption(plot.title, (FAMILY, 20))
        .margin(12)
        .x_label_area_size(36)
        .y_label_area_size(56)
        .build_cartesian_2d(
            mid[0] - span / 2.0..mid[0] + span / 2.0,
            mid[1] - span / 2.0..mid[1] + span / 2.0,
        )
        .map_err(err)?;
    chart
        .configure_mesh()
        .x_desc("x (m)")
        .y_desc("y (m)")
        .label_style((FAMILY, 13))
        .light_line_style(RGBColor(235, 235, 235))
        .draw()
        .map_err(err)?;
    let miss = RGBColor(255, 190, 190);
    chart
        .draw_series(
            plot.truth
                .iter()
                .zip(plot.predicted)
                .map(|(t, p)| PathElement::new(vec![(t[0], t[1]), (p[0], p[1])], miss)),
        )
        .map_err(err)?;
    let grey = RGBColor(90, 90, 90);
    chart
        .draw_series(LineSeries::new(
            plot.truth.iter().map(|p| (p[0], p[1])),
            grey.stroke_width(2),
        ))
        .map_err(err)?
        .label("ground truth")
        .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], grey.stroke_width(2)));
    chart
        .draw_series(
            plot.predicted
                .iter()
                .map(|p| Circle::new((p[0], p[1]), 2, RED.filled())),
        )
        .map_err(err)?
        .label(plot.model)
        .legend(|(x, y)| Circle::new((x + 9, y), 3, RED.filled()));
    chart
        .configure_series_labels()
        .label_font((FAMILY, 14))
        .background_style(WHITE.mix(0.85))
        .border_style(grey)
        .draw()
        .map_err(err)?;

    // The errors along the sequence: translation on the left axis, rotation on the right.
    let n = plot.t_err.len().max(1);
    let top_of = |v: &[f64]| {
        v.iter()
            .copied()
            .filter(|e| e.is_finite())
            .fold(0.0f64, f64::max)
            .max(1e-3)
            * 1.1
    };
    let mut errs = ChartBuilder::on(&bottom)
        .margin(12)
        .x_label_area_size(32)
        .y_label_area_size(56)
        .right_y_label_area_size(56)
        .build_cartesian_2d(0..n, 0.0..top_of(plot.t_err))
        .map_err(err)?
        .set_secondary_coord(0..n, 0.0..top_of(plot.r_err));
    errs.configure_mesh()
        .x_desc("scan")
        .y_desc("translation error (m)")
        .label_style((FAMILY, 13))
        .light_line_style(RGBColor(235, 235, 235))
        .draw()
        .map_err(err)?;
    errs.configure_secondary_axes()
        .y_desc("rotation error (deg)")
        .label_style((FAMILY, 13))
        .draw()
        .map_err(err)?;
    let blue = RGBColor(40, 90, 200);
    errs.draw_series(LineSeries::new(
        plot.t_err.iter().enumerate().map(|(i, e)| (i, *e)),
        blue,
    ))
    .map_err(err)?
    .label("translation")
    .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], blue));
    let orange = RGBColor(230, 130, 20);
    errs.draw_secondary_series(LineSeries::new(
        plot.r_err.iter().enumerate().map(|(i, e)| (i, *e)),
        orange,
    ))
    .map_err(err)?
    .label("rotation")
    .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], orange));
    errs.configure_series_labels()
        .label_font((FAMILY, 13))
        .background_style(WHITE.mix(0.85))
        .border_style(grey)
        .draw()
        .map_err(err)?;
    root.present().map_err(err)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn writes_a_png_with_text() {
        let d = tempfile::tempdir().unwrap();
        let truth: Vec<[f64; 2]> = (0..50)
            .map(|i| [i as f64, (i as f64 * 0.2).sin() * 10.0])
            .collect();
        let pred: Vec<[f64; 2]> = truth.iter().map(|p| [p[0] + 1.0, p[1] - 1.0]).collect();
        let t: Vec<f64> = (0..50).map(|i| 1.4 + 0.01 * i as f64).collect();
        let r: Vec<f64> = (0..50).map(|i| 0.5 * (i % 5) as f64).collect();
        let draw = |title: &str, name: &str| {
            let path = d.path().join(name);
            let plot = TrajectoryPlot {
                title,
                model: "int8",
                truth: &truth,
                predicted: &pred,
                t_err: &t,
                r_err: &r,
            };
            trajectory_png(&path, &plot, 300).unwrap();
            std::fs::read(path).unwrap()
        };
        let a = draw("seq: int8, median 1.41 m / 1.00 deg", "a.png");
        assert_eq!(&a[1..4], b"PNG");
        // The title is drawn: another title gives another picture.
        assert_ne!(a, draw("another title", "b.png"));
    }
}
