//! SVG plots of experiment results: episodic-return curves (paper Fig. 4), learned
//! aggregation weights (Fig. 5), success-by-episode step curves (Kaplan–Meier style) and the
//! prequential model error (log scale). SVG needs no fonts at render time, so plots look the
//! same on every machine.

use std::path::Path;

use anyhow::{Context, Result};
use plotters::coord::ranged1d::{AsRangedCoord, ValueFormatter};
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

/// The frame every plot shares: a titled 720×460 SVG with described axes and a legend. The
/// y axis is linear (`Range<f64>`) or logarithmic (`LogRangeExt<f64>`).
struct Frame<'a, Y = std::ops::Range<f64>> {
    title: &'a str,
    x: std::ops::Range<f64>,
    y: Y,
    x_desc: &'a str,
    y_desc: &'a str,
    legend: SeriesLabelPosition,
    /// How y tick labels are written (default: plotters' own).
    y_format: Option<fn(&f64) -> String>,
}

type Chart<'a, 'b, Y = RangedCoordf64> =
    ChartContext<'a, SVGBackend<'b>, Cartesian2d<RangedCoordf64, Y>>;
type DrawResult<'b> = Result<(), Box<dyn std::error::Error + 'b>>;

/// Draws `frame` into `path`, with `series` adding the data between the mesh and the legend.
fn draw_svg<Y>(
    path: &Path,
    frame: Frame<'_, Y>,
    series: impl for<'a, 'b> FnOnce(&mut Chart<'a, 'b, Y::CoordDescType>) -> DrawResult<'b>,
) -> Result<()>
where
    Y: AsRangedCoord<Value = f64> + Clone,
    Y::CoordDescType: Ranged<ValueType = f64> + ValueFormatter<f64>,
{
    let root = SVGBackend::new(path, (720, 460)).into_drawing_area();
    let draw = || -> DrawResult<'_> {
        root.fill(&WHITE)?;
        let mut chart = ChartBuilder::on(&root)
            .caption(frame.title, ("sans-serif", 20))
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(60)
            .build_cartesian_2d(frame.x.clone(), frame.y.clone())?;
        let mut mesh = chart.configure_mesh();
        mesh.x_desc(frame.x_desc).y_desc(frame.y_desc);
        if let Some(format) = &frame.y_format {
            mesh.y_label_formatter(format);
        }
        mesh.draw()?;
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

/// A curve's line, labelled in the legend with a short stroke of its colour.
fn labelled_line<'b, Y>(
    chart: &mut Chart<'_, 'b, Y>,
    points: impl IntoIterator<Item = (f64, f64)>,
    color: RGBColor,
    label: &str,
) -> DrawResult<'b>
where
    Y: Ranged<ValueType = f64>,
{
    chart
        .draw_series(LineSeries::new(points, color.stroke_width(2)))?
        .label(label)
        .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(2)));
    Ok(())
}

/// The longest of the curves' lengths (at least 1): the number of episodes on the x axis.
fn episode_count(lengths: impl Iterator<Item = usize>) -> usize {
    lengths.max().unwrap_or(1).max(1)
}

/// Mean ± standard error of episodic return against episode (1-based), one band per curve.
pub fn return_curves(path: &Path, title: &str, curves: &[Curve]) -> Result<()> {
    let episodes = episode_count(curves.iter().map(|c| c.points.len()));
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
        y_format: None,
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
            let means = c.points.iter().enumerate();
            let means = means.map(|(e, (m, _))| (e as f64 + 1.0, *m));
            labelled_line(chart, means, color, &c.label)?;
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
    for start in rows.iter().filter_map(|r| r.start) {
        lo = lo.min(start);
        hi = hi.max(start);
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
        y_format: None,
    };
    draw_svg(path, frame, |chart| {
        let n = rows.len().max(1) as f64;
        for (i, r) in rows.iter().enumerate() {
            let color = r.color.unwrap_or_else(|| series_color(i));
            // Offset the rows a little so error bars do not overlap.
            let dx = (i as f64 - (n - 1.0) / 2.0) * 0.025;
            if let Some(start) = r.start {
                chart.draw_series(DashedLineSeries::new(
                    [(xlo, start), (xhi, start)],
                    8,
                    5,
                    color.stroke_width(1),
                ))?;
            }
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

/// One step curve: a label and its value after each episode 1..=N.
pub struct StepCurve {
    pub label: String,
    pub values: Vec<f64>,
}

/// Kaplan–Meier style success-by-episode curves: for each curve the fraction of sessions
/// whose first success is ≤ e, as a right-continuous step function from 0 before episode 1.
pub fn success_curves(path: &Path, title: &str, curves: &[StepCurve]) -> Result<()> {
    let episodes = episode_count(curves.iter().map(|c| c.values.len()));
    let frame = Frame {
        title,
        x: 0.0..episodes as f64 + 0.5,
        y: -0.02..1.02,
        x_desc: "episode e",
        y_desc: "fraction with first success ≤ e",
        legend: SeriesLabelPosition::LowerRight,
        y_format: None,
    };
    draw_svg(path, frame, |chart| {
        for (i, c) in curves.iter().enumerate() {
            let color = series_color(i);
            let mut points = vec![(0.0, 0.0)];
            let mut last = 0.0;
            for (e, &v) in c.values.iter().enumerate() {
                let x = e as f64 + 1.0;
                points.push((x, last));
                points.push((x, v));
                last = v;
            }
            points.push((episodes as f64 + 0.5, last));
            labelled_line(chart, points, color, &c.label)?;
        }
        Ok(())
    })
}

/// A curve with gaps: per episode, (mean, standard error) or nothing (no data).
pub struct GapCurve {
    pub label: String,
    pub points: Vec<Option<(f64, f64)>>,
}

/// Prequential model error by episode, mean ± s.e. per curve, on a log y axis (errors span
/// orders of magnitude between the first episodes and the last). Episodes without a value
/// (or with a non-positive one) are left out; a band's lower edge is clipped at a tenth of
/// the mean.
pub fn model_error_curves(path: &Path, title: &str, curves: &[GapCurve]) -> Result<()> {
    let episodes = episode_count(curves.iter().map(|c| c.points.len()));
    let valid = |p: &Option<(f64, f64)>| -> Option<(f64, f64)> {
        p.filter(|(m, s)| m.is_finite() && *m > 0.0 && s.is_finite())
    };
    let lower = |m: f64, s: f64| (m - s).max(m / 10.0);
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for (m, s) in curves
        .iter()
        .flat_map(|c| c.points.iter().filter_map(valid))
    {
        lo = lo.min(lower(m, s));
        hi = hi.max(m + s);
    }
    if !(lo.is_finite() && hi.is_finite()) {
        (lo, hi) = (1e-3, 1.0);
    }
    let frame = Frame {
        title,
        x: 0.5..episodes as f64 + 0.5,
        y: (lo / 1.5..hi * 1.5).log_scale(),
        x_desc: "episode (model trained on the episodes before it)",
        y_desc: "one-step MSE on the episode (mean ± s.e.)",
        legend: SeriesLabelPosition::UpperRight,
        y_format: Some(log_tick),
    };
    draw_svg(path, frame, |chart| {
        for (i, c) in curves.iter().enumerate() {
            let color = series_color(i);
            let pts: Vec<(f64, f64, f64)> = c
                .points
                .iter()
                .enumerate()
                .filter_map(|(e, p)| valid(p).map(|(m, s)| (e as f64 + 1.0, m, s)))
                .collect();
            chart.draw_series(pts.iter().map(|&(x, m, s)| {
                ErrorBar::new_vertical(x, lower(m, s), m, m + s, color.mix(0.6).filled(), 4)
            }))?;
            labelled_line(chart, pts.iter().map(|&(x, m, _)| (x, m)), color, &c.label)?;
        }
        Ok(())
    })
}

/// A log-axis tick as "2e-3" (plotters' own label is the raw f64, "0.010000000000001").
fn log_tick(v: &f64) -> String {
    let short = format!("{v:.0e}");
    match short.parse::<f64>() {
        Ok(r) if (r - v).abs() <= 1e-6 * v.abs() => short,
        _ => format!("{v:.1e}"),
    }
}

/// A labelled series of (x, mean, s.e.) points with an optional fixed colour.
pub struct Curve3 {
    pub label: String,
    pub color: Option<RGBColor>,
    pub points: Vec<(f64, f64, f64)>,
    /// Where the row's weight started (drawn as a dashed line in its colour).
    pub start: Option<f64>,
}

/// The colour of the auxiliary row in weight plots.
pub const AUX_COLOR: RGBColor = RGBColor(44, 160, 44);

#[cfg(test)]
mod tests {
    use super::*;

    /// Draws `curves` with `plot` into a fresh file and returns the SVG text.
    fn drawn<C>(plot: fn(&Path, &str, &[C]) -> Result<()>, curves: &[C]) -> String {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("plot.svg");
        plot(&p, "test", curves).unwrap();
        std::fs::read_to_string(&p).unwrap()
    }

    fn curve(label: &str, points: Vec<(f64, f64)>) -> Curve {
        let label = label.into();
        Curve { label, points }
    }

    fn row(label: &str, color: Option<RGBColor>, point: (f64, f64, f64), start: f64) -> Curve3 {
        let label = label.into();
        let (points, start) = (vec![point], Some(start));
        Curve3 {
            label,
            color,
            points,
            start,
        }
    }

    fn steps(label: &str, values: Vec<f64>) -> StepCurve {
        let label = label.into();
        StepCurve { label, values }
    }

    #[test]
    fn plots_are_written_with_their_labels() {
        let curves = [
            curve("scratch", vec![(-5.0, 1.0), (-3.0, 0.5)]),
            curve("transam", vec![(-2.0, 0.3), (-1.0, 0.2)]),
        ];
        let svg = drawn(return_curves, &curves);
        assert!(svg.contains("scratch") && svg.contains("transam") && svg.contains("episode"));
        let rows = [
            row("φ=-0.6", None, (0.0, 0.4, 0.05), 0.5),
            row("aux", Some(AUX_COLOR), (0.0, 0.1, 0.02), 1.0),
        ];
        let svg = drawn(weights_vs_target, &rows);
        assert!(svg.contains("aux") && svg.contains("φ=-0.6"));
        // The two start lines are dashed: a dashed series is many short segments.
        assert!(svg.matches("<polyline").count() > 10, "{svg}");
    }

    #[test]
    fn success_and_model_error_plots_are_written() {
        let curves = [
            steps("baseline", vec![0.0, 0.2, 0.5, 0.5]),
            steps("TRANS-AM", vec![0.3, 0.6, 0.8, 0.9]),
        ];
        let svg = drawn(success_curves, &curves);
        assert!(
            svg.contains("baseline") && svg.contains("TRANS-AM") && svg.contains("first success")
        );
        let gaps = [
            GapCurve {
                label: "scratch".into(),
                points: vec![
                    None,
                    Some((0.5, 0.1)),
                    Some((0.05, 0.08)),
                    Some((0.01, 0.0)),
                ],
            },
            // No data at all still draws a frame.
            GapCurve {
                label: "empty".into(),
                points: vec![None, None],
            },
        ];
        let svg = drawn(model_error_curves, &gaps);
        assert!(svg.contains("scratch") && svg.contains("MSE"));
        assert_eq!(log_tick(&0.010_000_000_000_001), "1e-2");
        assert_eq!(log_tick(&0.0025), "2.5e-3");
    }
}
