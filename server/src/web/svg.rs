//! Inline SVG: the θ_agg heatmap (diverging colour scale centred on 0, values printed in
//! the cells, legend), the return curve with successful episodes marked, and the
//! per-method line charts of the target page ([`line_chart`]).

use std::fmt::Write;

use super::esc;
use crate::runs::Episode;

/// Diverging blue–white–red scale: `t` in [-1, 1].
fn diverging(t: f64) -> (u8, u8, u8) {
    let t = t.clamp(-1.0, 1.0);
    let (neg, mid, pos) = (
        (33.0, 102.0, 172.0),
        (247.0, 247.0, 247.0),
        (178.0, 24.0, 43.0),
    );
    let lerp = |a: (f64, f64, f64), b: (f64, f64, f64), u: f64| {
        (
            (a.0 + (b.0 - a.0) * u).round() as u8,
            (a.1 + (b.1 - a.1) * u).round() as u8,
            (a.2 + (b.2 - a.2) * u).round() as u8,
        )
    };
    if t < 0.0 {
        lerp(mid, neg, -t)
    } else {
        lerp(mid, pos, t)
    }
}

/// A (rows × cols) heatmap with row and column labels.
pub fn heatmap(id: &str, m: &[Vec<f64>], rows: &[String], cols: &[String]) -> String {
    let (cw, ch, left, top) = (72.0, 34.0, 190.0, 44.0);
    let ncols = m.iter().map(Vec::len).max().unwrap_or(0);
    let nrows = m.len();
    let scale = m
        .iter()
        .flatten()
        .fold(0.0f64, |a, v| a.max(v.abs()))
        .max(1e-12);
    let legend_h = 64.0;
    let w = left + cw * ncols as f64 + 20.0;
    let h = top + ch * nrows as f64 + legend_h;
    let mut s = String::new();
    let _ = write!(
        s,
        "<svg id=\"{}\" class=\"heatmap\" xmlns=\"http://www.w3.org/2000/svg\" width=\"{w}\" height=\"{h}\" \
         viewBox=\"0 0 {w} {h}\" font-family=\"system-ui,sans-serif\" font-size=\"12\">",
        esc(id)
    );
    for (j, c) in cols.iter().enumerate().take(ncols) {
        let x = left + cw * j as f64 + cw / 2.0;
        let _ = write!(
            s,
            "<text class=\"col-label\" x=\"{x}\" y=\"{}\" text-anchor=\"middle\">{}</text>",
            top - 10.0,
            esc(c)
        );
    }
    for (i, row) in m.iter().enumerate() {
        let y = top + ch * i as f64;
        let label = rows.get(i).map_or(String::new(), |r| esc(r));
        let _ = write!(
            s,
            "<text class=\"row-label\" x=\"{}\" y=\"{}\" text-anchor=\"end\">{label}</text>",
            left - 8.0,
            y + ch / 2.0 + 4.0
        );
        for (j, v) in row.iter().enumerate() {
            let x = left + cw * j as f64;
            let t = v / scale;
            let (r, g, b) = diverging(t);
            let fg = if t.abs() > 0.6 { "#fff" } else { "#111" };
            let _ = write!(
                s,
                "<g class=\"cell\"><rect x=\"{x}\" y=\"{y}\" width=\"{cw}\" height=\"{ch}\" fill=\"rgb({r},{g},{b})\" stroke=\"#fff\">\
                 <title>{label}, {}: {v:.4}</title></rect><text x=\"{}\" y=\"{}\" text-anchor=\"middle\" fill=\"{fg}\">{v:.2}</text></g>",
                cols.get(j).map_or(String::new(), |c| esc(c)),
                x + cw / 2.0,
                y + ch / 2.0 + 4.0
            );
        }
    }
    // Legend: gradient from -scale to +scale.
    let ly = top + ch * nrows as f64 + 18.0;
    let lw = (cw * ncols as f64).max(180.0);
    let _ = write!(
        s,
        "<defs><linearGradient id=\"{gid}\" x1=\"0\" x2=\"1\" y1=\"0\" y2=\"0\">",
        gid = esc(&format!("{id}-grad"))
    );
    for k in 0..=10 {
        let t = -1.0 + 0.2 * f64::from(k);
        let (r, g, b) = diverging(t);
        let _ = write!(
            s,
            "<stop offset=\"{}\" stop-color=\"rgb({r},{g},{b})\"/>",
            f64::from(k) / 10.0
        );
    }
    let _ = write!(
        s,
        "</linearGradient></defs><g class=\"legend\"><rect x=\"{left}\" y=\"{ly}\" width=\"{lw}\" height=\"12\" fill=\"url(#{gid})\" stroke=\"#999\"/>\
         <text x=\"{left}\" y=\"{ty}\">{neg:.2}</text><text x=\"{mid}\" y=\"{ty}\" text-anchor=\"middle\">0</text>\
         <text x=\"{right}\" y=\"{ty}\" text-anchor=\"end\">{pos:.2}</text>\
         <text x=\"{lx}\" y=\"{ly2}\" text-anchor=\"end\">weight</text></g></svg>",
        gid = esc(&format!("{id}-grad")),
        ty = ly + 28.0,
        mid = left + lw / 2.0,
        right = left + lw,
        neg = -scale,
        pos = scale,
        lx = left - 8.0,
        ly2 = ly + 11.0,
    );
    s
}

/// "Nice" tick step for a range.
fn tick_step(range: f64) -> f64 {
    let raw = (range / 5.0).max(1e-12);
    let mag = 10f64.powf(raw.log10().floor());
    let norm = raw / mag;
    mag * if norm < 1.5 {
        1.0
    } else if norm < 3.5 {
        2.0
    } else if norm < 7.5 {
        5.0
    } else {
        10.0
    }
}

/// The ticks lo, lo + step, … up to hi, at most 64: counted rather than accumulated,
/// since at large magnitudes `v += step` leaves `v` unchanged (a return of 5e16 once
/// made that loop run until the process ran out of memory).
fn tick_values(lo: f64, hi: f64, step: f64) -> impl Iterator<Item = f64> {
    let n = ((hi - lo) / step).round();
    let n = if n.is_finite() {
        n.clamp(0.0, 64.0) as u32
    } else {
        0
    };
    (0..=n).map(move |k| lo + f64::from(k) * step)
}

/// Return per episode; successful episodes drawn as filled green dots.
pub fn return_curve(id: &str, eps: &[Episode]) -> String {
    let (w, h, l, r, t, b) = (640.0, 300.0, 64.0, 16.0, 16.0, 44.0);
    let mut s = String::new();
    let _ = write!(
        s,
        "<svg id=\"{}\" class=\"return-curve\" xmlns=\"http://www.w3.org/2000/svg\" width=\"{w}\" height=\"{h}\" \
         viewBox=\"0 0 {w} {h}\" font-family=\"system-ui,sans-serif\" font-size=\"12\">",
        esc(id)
    );
    if eps.is_empty() {
        let _ = write!(
            s,
            "<text x=\"{}\" y=\"{}\" text-anchor=\"middle\" fill=\"#6b7280\">no episodes yet</text></svg>",
            w / 2.0,
            h / 2.0
        );
        return s;
    }
    let n = eps.last().map_or(1, |e| e.index).max(2) as f64;
    let (mut lo, mut hi) = eps
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), e| {
            (a.min(e.ep_return), b.max(e.ep_return))
        });
    if (hi - lo).abs() < 1e-9 {
        lo -= 1.0;
        hi += 1.0;
    }
    let step = tick_step(hi - lo);
    lo = (lo / step).floor() * step;
    hi = (hi / step).ceil() * step;
    let px = |i: f64| l + (i - 1.0) / (n - 1.0) * (w - l - r);
    let py = |v: f64| t + (hi - v) / (hi - lo) * (h - t - b);
    // Axes and ticks.
    let _ = write!(
        s,
        "<line x1=\"{l}\" y1=\"{}\" x2=\"{}\" y2=\"{}\" stroke=\"#333\"/>",
        h - b,
        w - r,
        h - b
    );
    let _ = write!(
        s,
        "<line x1=\"{l}\" y1=\"{t}\" x2=\"{l}\" y2=\"{}\" stroke=\"#333\"/>",
        h - b
    );
    for v in tick_values(lo, hi, step) {
        let y = py(v);
        let _ = write!(
            s,
            "<line x1=\"{}\" y1=\"{y}\" x2=\"{}\" y2=\"{y}\" stroke=\"#e5e7eb\"/><text x=\"{}\" y=\"{}\" text-anchor=\"end\">{}</text>",
            l + 1.0,
            w - r,
            l - 6.0,
            y + 4.0,
            format_tick(v, step)
        );
    }
    let xstep = tick_step(n - 1.0).max(1.0);
    let mut i = 1.0;
    while i <= n + 1e-9 {
        let _ = write!(
            s,
            "<text x=\"{}\" y=\"{}\" text-anchor=\"middle\">{}</text>",
            px(i),
            h - b + 16.0,
            i
        );
        i += xstep;
    }
    let _ = write!(
        s,
        "<text x=\"{}\" y=\"{}\" text-anchor=\"middle\">episode</text>",
        (l + w - r) / 2.0,
        h - 6.0
    );
    let _ = write!(
        s,
        "<text x=\"14\" y=\"{}\" text-anchor=\"middle\" transform=\"rotate(-90 14 {})\">return</text>",
        (t + h - b) / 2.0,
        (t + h - b) / 2.0
    );
    let pts: Vec<String> = eps
        .iter()
        .map(|e| format!("{:.1},{:.1}", px(f64::from(e.index)), py(e.ep_return)))
        .collect();
    let _ = write!(
        s,
        "<polyline fill=\"none\" stroke=\"#2563eb\" stroke-width=\"2\" points=\"{}\"/>",
        pts.join(" ")
    );
    for e in eps {
        let (x, y) = (px(f64::from(e.index)), py(e.ep_return));
        if e.success {
            let _ = write!(
                s,
                "<circle class=\"success\" cx=\"{x:.1}\" cy=\"{y:.1}\" r=\"6\" fill=\"#16a34a\" stroke=\"#fff\"><title>episode {}: {:.3} (success)</title></circle>",
                e.index, e.ep_return
            );
        } else {
            let _ = write!(
                s,
                "<circle class=\"failure\" cx=\"{x:.1}\" cy=\"{y:.1}\" r=\"3.5\" fill=\"#fff\" stroke=\"#2563eb\" stroke-width=\"1.5\"><title>episode {}: {:.3}</title></circle>",
                e.index, e.ep_return
            );
        }
    }
    let _ = write!(
        s,
        "<g class=\"legend\"><circle cx=\"{}\" cy=\"{}\" r=\"6\" fill=\"#16a34a\"/><text x=\"{}\" y=\"{}\">success</text></g></svg>",
        w - r - 80.0,
        t + 8.0,
        w - r - 70.0,
        t + 12.0
    );
    s
}

/// One line of a [`line_chart`]: points (x = episode, y), optionally a band (x, low,
/// high) drawn under it, and `data-*` attributes for the series' group.
pub struct Series {
    /// Legend text, e.g. "transam (n = 5)".
    pub label: String,
    pub colour: &'static str,
    /// SVG `stroke-dasharray`; empty for a solid line.
    pub dash: &'static str,
    pub points: Vec<(f64, f64)>,
    pub band: Vec<(f64, f64, f64)>,
    pub data: Vec<(&'static str, String)>,
}

/// What a [`line_chart`] shows.
pub struct LineChart<'a> {
    pub id: &'a str,
    pub title: &'a str,
    pub y_label: &'a str,
    /// Episodes 1..=x_max on the x axis.
    pub x_max: u32,
    /// Fixed y range (e.g. 0..1 for fractions); `None` fits the data (and bands).
    pub y_range: Option<(f64, f64)>,
    /// Step curve: the value of episode e holds until episode e + 1.
    pub step: bool,
    pub series: &'a [Series],
}

/// A chart of several series over episodes with a legend below the plot. The plot area is
/// the `rect.plot-area`; the svg carries `data-y-min`/`data-y-max`, so y values can be read
/// back from the drawn points.
pub fn line_chart(c: &LineChart<'_>) -> String {
    let (w, l, r, t, plot_h) = (560.0, 64.0, 16.0, 34.0, 230.0);
    let (legend_col, legend_row) = (160.0, 18.0);
    let cols = (((w - l - r) / legend_col) as usize).max(1);
    let rows = c.series.len().div_ceil(cols).max(1);
    let h = t + plot_h + 44.0 + legend_row * rows as f64 + 8.0;
    let n = f64::from(c.x_max.max(2));
    let (lo, hi, step) = match c.y_range {
        Some((lo, hi)) => (lo, hi, tick_step(hi - lo)),
        None => {
            let (mut lo, mut hi) = c
                .series
                .iter()
                .flat_map(|s| {
                    s.points
                        .iter()
                        .map(|p| (p.1, p.1))
                        .chain(s.band.iter().map(|b| (b.1, b.2)))
                })
                .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), (x, y)| {
                    (a.min(x), b.max(y))
                });
            if !lo.is_finite() || !hi.is_finite() {
                (lo, hi) = (0.0, 1.0);
            }
            if (hi - lo).abs() < 1e-9 {
                lo -= 1.0;
                hi += 1.0;
            }
            let step = tick_step(hi - lo);
            ((lo / step).floor() * step, (hi / step).ceil() * step, step)
        }
    };
    let px = |i: f64| l + (i - 1.0) / (n - 1.0) * (w - l - r);
    let py = |v: f64| t + (hi - v) / (hi - lo) * plot_h;
    let mut s = String::new();
    let _ = write!(
        s,
        "<svg id=\"{}\" class=\"line-chart\" xmlns=\"http://www.w3.org/2000/svg\" width=\"{w}\" height=\"{h}\" \
         viewBox=\"0 0 {w} {h}\" font-family=\"system-ui,sans-serif\" font-size=\"12\" data-y-min=\"{lo}\" data-y-max=\"{hi}\">\
         <text x=\"{l}\" y=\"20\" font-size=\"14\" font-weight=\"600\">{}</text>\
         <rect class=\"plot-area\" x=\"{l}\" y=\"{t}\" width=\"{pw}\" height=\"{plot_h}\" fill=\"none\" stroke=\"none\"/>",
        esc(c.id),
        esc(c.title),
        pw = w - l - r,
    );
    let bottom = t + plot_h;
    for v in tick_values(lo, hi, step) {
        let y = py(v);
        let _ = write!(
            s,
            "<line x1=\"{l}\" y1=\"{y}\" x2=\"{}\" y2=\"{y}\" stroke=\"#e5e7eb\"/><text x=\"{}\" y=\"{}\" text-anchor=\"end\">{}</text>",
            w - r,
            l - 6.0,
            y + 4.0,
            format_tick(v, step)
        );
    }
    let _ = write!(
        s,
        "<line x1=\"{l}\" y1=\"{bottom}\" x2=\"{}\" y2=\"{bottom}\" stroke=\"#333\"/>\
         <line x1=\"{l}\" y1=\"{t}\" x2=\"{l}\" y2=\"{bottom}\" stroke=\"#333\"/>",
        w - r
    );
    let xstep = tick_step(n - 1.0).max(1.0).round();
    let mut i = 1.0;
    while i <= n + 1e-9 {
        let _ = write!(
            s,
            "<line x1=\"{x}\" y1=\"{bottom}\" x2=\"{x}\" y2=\"{}\" stroke=\"#333\"/><text x=\"{x}\" y=\"{}\" text-anchor=\"middle\">{i}</text>",
            bottom + 4.0,
            bottom + 16.0,
            x = px(i),
        );
        i += xstep;
    }
    let _ = write!(
        s,
        "<text x=\"{}\" y=\"{}\" text-anchor=\"middle\">episode</text>\
         <text x=\"14\" y=\"{my}\" text-anchor=\"middle\" transform=\"rotate(-90 14 {my})\">{}</text>",
        (l + w - r) / 2.0,
        bottom + 32.0,
        esc(c.y_label),
        my = t + plot_h / 2.0,
    );
    let dash = |d: &str| {
        if d.is_empty() {
            String::new()
        } else {
            format!(" stroke-dasharray=\"{d}\"")
        }
    };
    // Bands first, so that no band covers another method's line.
    for se in c.series {
        if se.band.len() < 2 {
            continue;
        }
        let upper = se.band.iter().map(|b| (b.0, b.2));
        let lower = se.band.iter().rev().map(|b| (b.0, b.1));
        let pts: Vec<String> = upper
            .chain(lower)
            .map(|(x, y)| format!("{:.1},{:.1}", px(x), py(y)))
            .collect();
        let _ = write!(
            s,
            "<polygon class=\"band\" points=\"{}\" fill=\"{}\" fill-opacity=\"0.13\" stroke=\"none\"/>",
            pts.join(" "),
            se.colour
        );
    }
    for se in c.series {
        let mut g = String::from("<g class=\"series\"");
        for (k, v) in &se.data {
            let _ = write!(g, " data-{k}=\"{}\"", esc(v));
        }
        let _ = write!(g, " data-colour=\"{}\">", se.colour);
        s.push_str(&g);
        let mut line: Vec<(f64, f64)> = Vec::with_capacity(se.points.len() * 2);
        for (k, &(x, y)) in se.points.iter().enumerate() {
            if c.step && k > 0 {
                line.push((x, se.points[k - 1].1));
            }
            line.push((x, y));
        }
        let pts: Vec<String> = line
            .iter()
            .map(|&(x, y)| format!("{:.1},{:.1}", px(x), py(y)))
            .collect();
        let _ = write!(
            s,
            "<polyline fill=\"none\" stroke=\"{}\" stroke-width=\"2.2\"{} points=\"{}\"/>",
            se.colour,
            dash(se.dash),
            pts.join(" ")
        );
        for &(x, y) in &se.points {
            let _ = write!(
                s,
                "<circle cx=\"{:.1}\" cy=\"{:.1}\" r=\"2.6\" fill=\"{}\"><title>{}: episode {x}: {y:.3}</title></circle>",
                px(x),
                py(y),
                se.colour,
                esc(&se.label)
            );
        }
        s.push_str("</g>");
    }
    s.push_str("<g class=\"legend\">");
    for (k, se) in c.series.iter().enumerate() {
        let x = l + legend_col * (k % cols) as f64;
        let y = bottom + 50.0 + legend_row * (k / cols) as f64;
        let _ = write!(
            s,
            "<line x1=\"{x}\" y1=\"{y}\" x2=\"{}\" y2=\"{y}\" stroke=\"{}\" stroke-width=\"2.2\"{}/>\
             <text class=\"legend-entry\" x=\"{}\" y=\"{}\">{}</text>",
            x + 26.0,
            se.colour,
            dash(se.dash),
            x + 32.0,
            y + 4.0,
            esc(&se.label)
        );
    }
    s.push_str("</g></svg>");
    s
}

fn format_tick(v: f64, step: f64) -> String {
    let decimals = if step >= 1.0 {
        0
    } else {
        (-step.log10().floor()) as usize
    };
    format!("{v:.decimals$}")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn scale_is_centred_on_white() {
        assert_eq!(diverging(0.0), (247, 247, 247));
        assert_eq!(diverging(1.0), (178, 24, 43));
        assert_eq!(diverging(-1.0), (33, 102, 172));
    }

    #[test]
    fn heatmap_has_every_cell_and_escapes_labels() {
        let m = vec![vec![0.5, -0.25], vec![0.0, 1.0]];
        let svg = heatmap(
            "h",
            &m,
            &["<a> φ=+0.30".into(), "aux".into()],
            &["s0".into(), "s1".into()],
        );
        assert_eq!(svg.matches("class=\"cell\"").count(), 4);
        assert!(svg.contains("&lt;a&gt;"));
        assert!(svg.contains(">-0.25<"));
    }

    #[test]
    fn step_chart_holds_each_value_until_the_next_episode() {
        let series = [Series {
            label: "a <b> (n = 2)".into(),
            colour: "#000000",
            dash: "",
            points: vec![(1.0, 0.0), (2.0, 0.5), (3.0, 1.0)],
            band: Vec::new(),
            data: vec![("method", "a".into())],
        }];
        let svg = line_chart(&LineChart {
            id: "c",
            title: "t",
            y_label: "y",
            x_max: 3,
            y_range: Some((0.0, 1.0)),
            step: true,
            series: &series,
        });
        // x: 64 + (e − 1) / 2 × 480; y: 34 + (1 − v) × 230.
        assert!(
            svg.contains("points=\"64.0,264.0 304.0,264.0 304.0,149.0 544.0,149.0 544.0,34.0\""),
            "{svg}"
        );
        assert!(svg.contains("a &lt;b&gt; (n = 2)"));
        assert!(svg.contains("data-method=\"a\""));
        assert_eq!(svg.matches("<circle").count(), 3);
    }

    #[test]
    fn fitted_range_includes_the_band() {
        let series = [Series {
            label: "m".into(),
            colour: "#000000",
            dash: "2 3",
            points: vec![(1.0, -10.0), (2.0, -5.0)],
            band: vec![(1.0, -14.0, -6.0), (2.0, -6.0, -4.0)],
            data: Vec::new(),
        }];
        let svg = line_chart(&LineChart {
            id: "c",
            title: "t",
            y_label: "y",
            x_max: 2,
            y_range: None,
            step: false,
            series: &series,
        });
        assert!(
            svg.contains("data-y-min=\"-14\" data-y-max=\"-4\""),
            "{svg}"
        );
        assert_eq!(svg.matches("class=\"band\"").count(), 1);
        assert!(svg.contains("stroke-dasharray=\"2 3\""));
    }

    #[test]
    fn curve_marks_successes() {
        let eps: Vec<Episode> = (1..=5)
            .map(|i| Episode {
                index: i,
                ep_return: -(10.0 - f64::from(i)),
                success: i >= 4,
                steps: 100,
            })
            .collect();
        let svg = return_curve("c", &eps);
        assert_eq!(svg.matches("class=\"success\"").count(), 2);
        assert_eq!(svg.matches("class=\"failure\"").count(), 3);
    }

    #[test]
    fn huge_returns_give_few_ticks_and_finish() {
        let eps = crate::web::compare::tests::eps(&[5e16, 5e16 + 8.0, -1.7e308]);
        for n in [1, 2, 3] {
            let svg = return_curve("c", &eps[..n]);
            assert!(svg.ends_with("</svg>"), "{svg}");
            assert!(svg.matches("<text").count() < 200, "{n}: {}", svg.len());
        }
    }
}
