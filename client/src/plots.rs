//! SVG plots of experiment results: episodic-return curves (paper Fig. 4) and learned
//! aggregation weights (Fig. 5). SVG needs no fonts at render time, so plots look the same
//! on every machine.

use std::path::Path;

use anyhow::{Context, Result};
use plotters::coord::types::RangedCoordf64;
use plotters::prelude::*;

/// One curve: a label and, per episode, (mean, standard error).
pub struct Curve {
    pub label: String,
    pub points: Vec<(f64, f64)>,
}

const PALETTE: [RGBColor; 8] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(127, 127, 127),
];

/// Colour of series `i`; the auxiliary row is always green as in the paper's Fig. 5.
pub fn series_color(i: usize) -> RGBColor {
    PALETTE[i % PALETTE.len()]
}

fn padded_range(lo: f64, hi: f64) -> (f64, f64) {
    if !(lo.is_finite() && hi.is_finite()) {
        return (0.0, 1.0);
    }
    let span = (hi - lo).max(1e-6);
    (lo - 0.05 * span, hi + 0.05 * span)
}

/// The frame every plot shares: a titled 720×460 SVG with described axes and a legend.
struct Frame<'a> {
    title: &'a str,
    x: std::ops::Range<f64>,
    y: std::ops::Range<f64>,
    x_desc: &'a str,
    y_desc: &'a str,
    legend: SeriesLabelPosition,
}

type Chart<'a, 'b> = ChartContext<'a, SVGBackend<'b>, Cartesian2d<RangedCoordf64, RangedCoordf64>>;
type DrawResult<'b> = Result<(), Box<dyn std::error::Error + 'b>>;

/// Draws `frame` into `path`, with `series` adding the data between the mesh and the legend.
fn draw_svg(
    path: &Path,
    frame: Frame<'_>,
    series: impl for<'a, 'b> FnOnce(&mut Chart<'a, 'b>) -> DrawResult<'b>,
) -> Result<()> {
    let root = SVGBackend::new(path, (720, 460)).into_drawing_area();
    let draw = || -> DrawResult<'_> {
        root.fill(&WHITE)?;
        let mut chart = ChartBuilder::on(&root)
            .caption(frame.title, ("sans-serif", 20))
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(60)
            .build_cartesian_2d(frame.x.clone(), frame.y.clone())?;
        chart
            .configure_mesh()
            .x_desc(frame.x_desc)
            .y_desc(frame.y_desc)
            .draw()?;
        series(&mut chart)?;
        chart
            .configure_series_labels()
            .position(frame.legend)
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .draw()?;
        root.present()?;
        Ok(())
    };
    draw()
        .map_err(|e| anyhow::anyhow!("{e}"))
        .with_context(|| format!("drawing {}", path.display()))
}

/// Mean ± standard error of episodic return against episode (1-based), one band per curve.
pub fn return_curves(path: &Path, title: &str, curves: &[Curve]) -> Result<()> {
    let episodes = curves
        .iter()
        .map(|c| c.points.len())
        .max()
        .unwrap_or(1)
        .max(1);
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for (m, se) in curves.iter().flat_map(|c| c.points.iter()) {
        lo = lo.min(m - se);
        hi = hi.max(m + se);
    }
    let (lo, hi) = padded_range(lo, hi);
    let frame = Frame {
        title,
        x: 0.5..episodes as f64 + 0.5,
        y: lo..hi,
        x_desc: "episode",
        y_desc: "episodic return (mean ± s.e.)",
        legend: SeriesLabelPosition::LowerRight,
    };
    draw_svg(path, frame, |chart| {
        for (i, c) in curves.iter().enumerate() {
            let color = series_color(i);
            let upper = c
                .points
                .iter()
                .enumerate()
                .map(|(e, (m, s))| (e as f64 + 1.0, m + s));
            let lower = c
                .points
                .iter()
                .enumerate()
                .rev()
                .map(|(e, (m, s))| (e as f64 + 1.0, m - s));
            let band: Vec<(f64, f64)> = upper.chain(lower).collect();
            chart.draw_series(std::iter::once(Polygon::new(
                band,
                color.mix(0.18).filled(),
            )))?;
            chart
                .draw_series(LineSeries::new(
                    c.points
                        .iter()
                        .enumerate()
                        .map(|(e, (m, _))| (e as f64 + 1.0, *m)),
                    color.stroke_width(2),
                ))?
                .label(c.label.clone())
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(2))
                });
        }
        Ok(())
    })
}

/// Fig. 5: for each aggregation row (sources, then aux), the learned weight averaged over
/// state dimensions, against the target's φ; error bars are the standard error over
/// sessions. `rows[r].points` holds (target φ, mean, s.e.).
pub fn weights_vs_target(path: &Path, title: &str, rows: &[Curve3]) -> Result<()> {
    let (mut xlo, mut xhi, mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY, 0.0f64, 1.0f64);
    for (x, m, s) in rows.iter().flat_map(|r| r.points.iter()) {
        xlo = xlo.min(*x);
        xhi = xhi.max(*x);
        lo = lo.min(m - s);
        hi = hi.max(m + s);
    }
    let (xlo, xhi) = padded_range(xlo - 0.1, xhi + 0.1);
    let (lo, hi) = padded_range(lo, hi);
    let frame = Frame {
        title,
        x: xlo..xhi,
        y: lo..hi,
        x_desc: "target hole orientation φ (rad)",
        y_desc: "aggregation weight (row mean, ± s.e.)",
        legend: SeriesLabelPosition::UpperRight,
    };
    draw_svg(path, frame, |chart| {
        let n = rows.len().max(1) as f64;
        for (i, r) in rows.iter().enumerate() {
            let color = r.color.unwrap_or_else(|| series_color(i));
            // Offset the rows a little so error bars do not overlap.
            let dx = (i as f64 - (n - 1.0) / 2.0) * 0.025;
            chart.draw_series(r.points.iter().map(|(x, m, s)| {
                ErrorBar::new_vertical(x + dx, m - s, *m, m + s, color.filled(), 6)
            }))?;
            chart
                .draw_series(
                    r.points
                        .iter()
                        .map(|(x, m, _)| Circle::new((x + dx, *m), 5, color.filled())),
                )?
                .label(r.label.clone())
                .legend(move |(x, y)| Circle::new((x + 10, y), 5, color.filled()));
        }
        Ok(())
    })
}

/// A labelled series of (x, mean, s.e.) points with an optional fixed colour.
pub struct Curve3 {
    pub label: String,
    pub color: Option<RGBColor>,
    pub points: Vec<(f64, f64, f64)>,
}

/// The colour of the auxiliary row in weight plots.
pub const AUX_COLOR: RGBColor = RGBColor(44, 160, 44);

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn plots_are_written_with_their_labels() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("returns.svg");
        return_curves(
            &p,
            "test",
            &[
                Curve {
                    label: "scratch".into(),
                    points: vec![(-5.0, 1.0), (-3.0, 0.5)],
                },
                Curve {
                    label: "transam".into(),
                    points: vec![(-2.0, 0.3), (-1.0, 0.2)],
                },
            ],
        )
        .unwrap();
        let svg = std::fs::read_to_string(&p).unwrap();
        assert!(svg.contains("scratch") && svg.contains("transam") && svg.contains("episode"));
        let p = dir.path().join("weights.svg");
        weights_vs_target(
            &p,
            "weights",
            &[
                Curve3 {
                    label: "φ=-0.6".into(),
                    color: None,
                    points: vec![(0.0, 0.4, 0.05)],
                },
                Curve3 {
                    label: "aux".into(),
                    color: Some(AUX_COLOR),
                    points: vec![(0.0, 0.1, 0.02)],
                },
            ],
        )
        .unwrap();
        let svg = std::fs::read_to_string(&p).unwrap();
        assert!(svg.contains("aux") && svg.contains("φ=-0.6"));
    }
}
