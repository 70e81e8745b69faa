//! Trajectory pictures: ground truth against one model's predicted positions seen from
//! above, axes in metres at one scale for both, a legend and a title with the median
//! errors; below it the translation and rotation error of every scan along the
//! sequence. Drawn with plotters' bitmap backend and the DejaVu Sans font built into the
//! binary (`assets/`, Bitstream Vera licence), so no system font is needed.

use plotters::coord::Shift;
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

/// Writes `plot` as a PNG `size` pixels wide (and 1.35 times as high) at `path`: the map
/// on top, the errors along the sequence below (nothing but white when no position is
/// finite).
pub fn trajectory_png(path: &Path, plot: &TrajectoryPlot<'_>, size: u32) -> Result<(), String> {
    font();
    let root = BitMapBackend::new(path, (size, size * 135 / 100)).into_drawing_area();
    root.fill(&WHITE).map_err(text)?;
    let (top, bottom) = root.split_vertically(size);
    if let Some(view) = View::of(plot) {
        draw_map(&top, plot, view)?;
        draw_errors(&bottom, plot)?;
    }
    root.present().map_err(text)
}

/// A drawing error as text.
fn text<E: std::error::Error + Send + Sync>(e: DrawingAreaErrorKind<E>) -> String {
    e.to_string()
}

const GREY: RGBColor = RGBColor(90, 90, 90);
const MESH: RGBColor = RGBColor(235, 235, 235);

/// The square of the map: the larger span of the finite positions, with a margin, and
/// its centre; one scale on both axes.
#[derive(Clone, Copy, Debug)]
struct View {
    mid: [f64; 2],
    span: f64,
}

impl View {
    fn of(plot: &TrajectoryPlot<'_>) -> Option<View> {
        let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
        let finite = |p: &&[f64; 2]| p[0].is_finite() && p[1].is_finite();
        for p in plot.truth.iter().chain(plot.predicted).filter(finite) {
            for k in 0..2 {
                lo[k] = lo[k].min(p[k]);
                hi[k] = hi[k].max(p[k]);
            }
        }
        lo[0].is_finite().then(|| View {
            mid: [(lo[0] + hi[0]) / 2.0, (lo[1] + hi[1]) / 2.0],
            span: (hi[0] - lo[0]).max(hi[1] - lo[1]).max(1.0) * 1.05,
        })
    }

    fn axis(&self, k: usize) -> std::ops::Range<f64> {
        self.mid[k] - self.span / 2.0..self.mid[k] + self.span / 2.0
    }
}

/// The map: each miss as a pale line from the recorded to the predicted position, the
/// recorded path, the predicted points, a legend.
fn draw_map<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    plot: &TrajectoryPlot<'_>,
    view: View,
) -> Result<(), String> {
    let mut chart = ChartBuilder::on(area)
        .caption(plot.title, (FAMILY, 20))
        .margin(12)
        .x_label_area_size(36)
        .y_label_area_size(56)
        .build_cartesian_2d(view.axis(0), view.axis(1))
        .map_err(text)?;
    chart
        .configure_mesh()
        .x_desc("x (m)")
        .y_desc("y (m)")
        .label_style((FAMILY, 13))
        .light_line_style(MESH)
        .draw()
        .map_err(text)?;
    let miss = RGBColor(255, 190, 190);
    chart
        .draw_series(
            plot.truth
                .iter()
                .zip(plot.predicted)
                .map(|(t, p)| PathElement::new(vec![(t[0], t[1]), (p[0], p[1])], miss)),
        )
        .map_err(text)?;
    chart
        .draw_series(LineSeries::new(
            plot.truth.iter().map(|p| (p[0], p[1])),
            GREY.stroke_width(2),
        ))
        .map_err(text)?
        .label("ground truth")
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], GREY.stroke_width(2)));
    chart
        .draw_series(
            plot.predicted
                .iter()
                .map(|p| Circle::new((p[0], p[1]), 2, RED.filled())),
        )
        .map_err(text)?
        .label(plot.model)
        .legend(|(x, y)| Circle::new((x + 9, y), 3, RED.filled()));
    chart
        .configure_series_labels()
        .label_font((FAMILY, 14))
        .background_style(WHITE.mix(0.85))
        .border_style(GREY)
        .draw()
        .map_err(text)
}

/// The errors along the sequence: translation on the left axis, rotation on the right.
fn draw_errors<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    plot: &TrajectoryPlot<'_>,
) -> Result<(), String> {
    let n = plot.t_err.len().max(1);
    let top_of = |v: &[f64]| {
        v.iter()
            .copied()
            .filter(|e| e.is_finite())
            .fold(0.0f64, f64::max)
            .max(1e-3)
            * 1.1
    };
    let mut errs = ChartBuilder::on(area)
        .margin(12)
        .x_label_area_size(32)
        .y_label_area_size(56)
        .right_y_label_area_size(56)
        .build_cartesian_2d(0..n, 0.0..top_of(plot.t_err))
        .map_err(text)?
        .set_secondary_coord(0..n, 0.0..top_of(plot.r_err));
    errs.configure_mesh()
        .x_desc("scan")
        .y_desc("translation error (m)")
        .label_style((FAMILY, 13))
        .light_line_style(MESH)
        .draw()
        .map_err(text)?;
    errs.configure_secondary_axes()
        .y_desc("rotation error (deg)")
        .label_style((FAMILY, 13))
        .draw()
        .map_err(text)?;
    let blue = RGBColor(40, 90, 200);
    errs.draw_series(LineSeries::new(
        plot.t_err.iter().enumerate().map(|(i, e)| (i, *e)),
        blue,
    ))
    .map_err(text)?
    .label("translation")
    .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], blue));
    let orange = RGBColor(230, 130, 20);
    errs.draw_secondary_series(LineSeries::new(
        plot.r_err.iter().enumerate().map(|(i, e)| (i, *e)),
        orange,
    ))
    .map_err(text)?
    .label("rotation")
    .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], orange));
    errs.configure_series_labels()
        .label_font((FAMILY, 13))
        .background_style(WHITE.mix(0.85))
        .border_style(GREY)
        .draw()
        .map_err(text)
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
