//! Plain SVG plots for reports that open anywhere, with no script or network: grouped bars
//! with error bars, box plots, ECG traces and heatmaps.

use std::fmt::Write;

/// The paper's colours: female pink, male cyan.
pub const FEMALE: &str = "#e0457b";
pub const MALE: &str = "#1a9fb5";

/// Escapes text for SVG and HTML.
pub fn escape(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}

/// A diverging colour for `v` in [-1, 1]: blue, white, red.
pub fn diverging(v: f64) -> String {
    let v = if v.is_finite() {
        v.clamp(-1.0, 1.0)
    } else {
        0.0
    };
    let (r, g, b) = if v >= 0.0 {
        (1.0, 1.0 - v, 1.0 - v)
    } else {
        (1.0 + v, 1.0 + v, 1.0)
    };
    let c = |x: f64| (x * 255.0).round() as u8;
    format!("#{:02x}{:02x}{:02x}", c(r), c(g), c(b))
}

/// A short label for a number on an axis.
fn tick(v: f64) -> String {
    let a = v.abs();
    if a == 0.0 {
        "0".into()
    } else if a >= 100.0 {
        format!("{v:.0}")
    } else if a >= 1.0 {
        format!("{v:.1}")
    } else {
        format!("{v:.3}")
    }
}

/// Round axis limits and a step covering [lo, hi].
fn nice_range(lo: f64, hi: f64) -> (f64, f64, f64) {
    let (lo, hi) = if (hi - lo).abs() < 1e-12 {
        (lo - 1.0, hi + 1.0)
    } else {
        (lo, hi)
    };
    let raw = (hi - lo) / 5.0;
    let mag = 10f64.powf(raw.log10().floor());
    let step = [1.0, 2.0, 2.5, 5.0, 10.0]
        .iter()
        .map(|m| m * mag)
        .find(|s| *s >= raw)
        .unwrap_or(10.0 * mag);
    ((lo / step).floor() * step, (hi / step).ceil() * step, step)
}

/// One series of a bar chart: a label, a colour, and per category a mean and SD.
#[derive(Debug)]
pub struct BarSeries<'a> {
    pub label: &'a str,
    pub colour: &'a str,
    pub values: Vec<Option<(f64, f64)>>,
}

fn frame(out: &mut String, w: f64, h: f64, title: &str) {
    let _ = write!(
        out,
        r#"<svg xmlns="http://www.w3.org/2000/svg" viewBox="0 0 {w} {h}" width="{w}" height="{h}" font-family="sans-serif" font-size="11"><rect width="{w}" height="{h}" fill="white"/><text x="{}" y="16" text-anchor="middle" font-size="13" font-weight="bold">{}</text>"#,
        w / 2.0,
        escape(title)
    );
}

/// A plot area and its vertical scale.
#[derive(Debug, Clone, Copy)]
struct Area {
    left: f64,
    top: f64,
    width: f64,
    height: f64,
    /// Axis limits and tick step, from [`nice_range`].
    range: (f64, f64, f64),
}

/// Draws the horizontal grid, ticks and label; returns the value-to-y map.
fn y_axis(out: &mut String, area: Area, label: &str) -> impl Fn(f64) -> f64 + use<> {
    let Area {
        left,
        top,
        width,
        height: plot_h,
        range: (lo, hi, step),
    } = area;
    let y = move |v: f64| top + plot_h * (1.0 - (v - lo) / (hi - lo));
    let mut v = lo;
    while v <= hi + step * 0.01 {
        let yy = y(v);
        let decimals = (-step.log10().floor()).max(0.0) as usize;
        let _ = write!(
            out,
            r##"<line x1="{left}" x2="{}" y1="{yy:.1}" y2="{yy:.1}" stroke="#ddd"/><text x="{}" y="{:.1}" text-anchor="end">{:.*}</text>"##,
            left + width,
            left - 4.0,
            yy + 4.0,
            decimals,
            if v.abs() < step * 1e-6 { 0.0 } else { v }
        );
        v += step;
    }
    let _ = write!(
        out,
        r#"<text transform="translate(12,{:.1}) rotate(-90)" text-anchor="middle">{}</text>"#,
        top + plot_h / 2.0,
        escape(label)
    );
    y
}

fn legend(out: &mut String, x: f64, y: f64, items: &[(&str, &str)]) {
    let mut xx = x;
    for (label, colour) in items {
        let _ = write!(
            out,
            r#"<rect x="{xx}" y="{}" width="10" height="10" fill="{colour}"/><text x="{}" y="{}">{}</text>"#,
            y - 9.0,
            xx + 14.0,
            y,
            escape(label)
        );
        xx += 30.0 + 6.5 * label.chars().count() as f64;
    }
}

/// Grouped bars with ±SD whiskers; values may be negative (the zero line is drawn).
pub fn grouped_bars(
    title: &str,
    y_label: &str,
    categories: &[String],
    series: &[BarSeries<'_>],
) -> String {
    let (left, top, bottom) = (60.0, 40.0, 50.0);
    let group_w = (24.0 * series.len() as f64 + 16.0).max(40.0);
    let plot_w = group_w * categories.len().max(1) as f64;
    let plot_h = 200.0;
    let legend_w: f64 = series
        .iter()
        .map(|s| 30.0 + 6.5 * s.label.chars().count() as f64)
        .sum();
    let (w, h) = (
        (left + plot_w + 20.0).max(left + legend_w + 20.0),
        top + plot_h + bottom,
    );
    let mut lo = 0.0_f64;
    let mut hi = 0.0_f64;
    for s in series {
        for (m, sd) in s.values.iter().flatten() {
            lo = lo.min(m - sd);
            hi = hi.max(m + sd);
        }
    }
    let (lo, hi, step) = nice_range(lo, hi);
    let mut out = String::new();
    frame(&mut out, w, h, title);
    let area = Area {
        left,
        top,
        width: plot_w,
        height: plot_h,
        range: (lo, hi, step),
    };
    let y = y_axis(&mut out, area, y_label);
    let bar_w = (group_w - 16.0) / series.len().max(1) as f64;
    for (c, name) in categories.iter().enumerate() {
        let gx = left + group_w * c as f64 + 8.0;
        for (k, s) in series.iter().enumerate() {
            let Some(Some((m, sd))) = s.values.get(c) else {
                continue;
            };
            let x = gx + bar_w * k as f64;
            let (y0, y1) = (y(0.0), y(*m));
            let _ = write!(
                out,
                r#"<rect x="{x:.1}" y="{:.1}" width="{:.1}" height="{:.1}" fill="{}"><title>{}: {} {}</title></rect>"#,
                y0.min(y1),
                bar_w - 2.0,
                (y0 - y1).abs(),
                s.colour,
                escape(s.label),
                escape(name),
                tick(*m)
            );
            if *sd > 0.0 {
                let cx = x + (bar_w - 2.0) / 2.0;
                let _ = write!(
                    out,
                    r#"<line x1="{cx:.1}" x2="{cx:.1}" y1="{:.1}" y2="{:.1}" stroke="black"/>"#,
                    y(m - sd),
                    y(m + sd)
                );
            }
        }
        let _ = write!(
            out,
            r#"<text x="{:.1}" y="{:.1}" text-anchor="middle">{}</text>"#,
            gx + (group_w - 16.0) / 2.0,
            top + plot_h + 14.0,
            escape(name)
        );
    }
    let _ = write!(
        out,
        r#"<line x1="{left}" x2="{}" y1="{:.1}" y2="{:.1}" stroke="black"/>"#,
        left + plot_w,
        y(0.0),
        y(0.0)
    );
    let items: Vec<(&str, &str)> = series.iter().map(|s| (s.label, s.colour)).collect();
    legend(&mut out, left, h - 12.0, &items);
    out.push_str("</svg>");
    out
}

/// Box plots (quartiles, whiskers to the extremes) of each group's values.
pub fn box_plots(title: &str, y_label: &str, groups: &[(String, &str, Vec<f64>)]) -> String {
    let (left, top, bottom) = (60.0, 40.0, 110.0);
    let box_w = 34.0;
    let plot_w = (box_w + 20.0) * groups.len().max(1) as f64;
    let plot_h = 200.0;
    // Room on the right for the last slanted label.
    let (w, h) = (left + plot_w + 140.0, top + plot_h + bottom);
    let all: Vec<f64> = groups
        .iter()
        .flat_map(|g| g.2.iter().copied())
        .filter(|v| v.is_finite())
        .collect();
    let lo = all.iter().copied().fold(f64::MAX, f64::min);
    let hi = all.iter().copied().fold(f64::MIN, f64::max);
    let (lo, hi, step) = if all.is_empty() {
        (0.0, 1.0, 0.2)
    } else {
        nice_range(lo, hi)
    };
    let mut out = String::new();
    frame(&mut out, w, h, title);
    let area = Area {
        left,
        top,
        width: plot_w,
        height: plot_h,
        range: (lo, hi, step),
    };
    let y = y_axis(&mut out, area, y_label);
    for (i, (label, colour, values)) in groups.iter().enumerate() {
        let x = left + (box_w + 20.0) * i as f64 + 10.0;
        let cx = x + box_w / 2.0;
        if let Some(q) = crate::stats::quartiles(values.iter().copied()) {
            let _ = write!(
                out,
                r#"<line x1="{cx:.1}" x2="{cx:.1}" y1="{:.1}" y2="{:.1}" stroke="black"/><rect x="{x:.1}" y="{:.1}" width="{box_w}" height="{:.1}" fill="{colour}" fill-opacity="0.7" stroke="black"><title>{}: median {} (n={})</title></rect><line x1="{x:.1}" x2="{:.1}" y1="{:.1}" y2="{:.1}" stroke="black" stroke-width="2"/>"#,
                y(q[0]),
                y(q[4]),
                y(q[3]),
                (y(q[1]) - y(q[3])).max(1.0),
                escape(label),
                tick(q[2]),
                values.len(),
                x + box_w,
                y(q[2]),
                y(q[2])
            );
        }
        let _ = write!(
            out,
            r#"<text transform="translate({cx:.1},{:.1}) rotate(30)" font-size="10">{}</text>"#,
            top + plot_h + 12.0,
            escape(label)
        );
    }
    out.push_str("</svg>");
    out
}

/// One ECG trace for [`lead_grid`].
#[derive(Debug)]
pub struct Trace<'a> {
    pub label: &'a str,
    pub colour: &'a str,
    pub t0_ms: f64,
    pub sample_rate_hz: f64,
    /// Lead name -> samples, mV.
    pub leads: &'a std::collections::BTreeMap<String, Vec<f32>>,
}

/// The twelve leads in a 4 x 3 grid, every trace overlaid, one amplitude scale for all.
pub fn lead_grid(title: &str, leads: &[&str], traces: &[Trace<'_>], scale: f64) -> String {
    let (cols, cell_w, cell_h, top) = (4usize, 200.0, 110.0, 30.0);
    let rows = leads.len().div_ceil(cols);
    let (w, h) = (
        cell_w * cols as f64 + 20.0,
        top + cell_h * rows as f64 + 24.0,
    );
    let peak = traces
        .iter()
        .flat_map(|t| t.leads.values().flatten())
        .fold(0.0_f32, |m, v| m.max((f64::from(*v) * scale).abs() as f32))
        .max(1e-9);
    let mut out = String::new();
    frame(&mut out, w, h, title);
    for (i, name) in leads.iter().enumerate() {
        let (cx, cy) = (
            10.0 + cell_w * (i % cols) as f64,
            top + cell_h * (i / cols) as f64,
        );
        let mid = cy + cell_h / 2.0;
        let _ = write!(
            out,
            r##"<rect x="{cx}" y="{cy}" width="{}" height="{}" fill="none" stroke="#eee"/><line x1="{cx}" x2="{}" y1="{mid}" y2="{mid}" stroke="#ccc"/><text x="{}" y="{}" font-weight="bold">{}</text>"##,
            cell_w - 4.0,
            cell_h - 4.0,
            cx + cell_w - 4.0,
            cx + 4.0,
            cy + 12.0,
            escape(name)
        );
        let t_max = traces
            .iter()
            .filter_map(|t| {
                t.leads
                    .get(*name)
                    .map(|v| v.len() as f64 * 1000.0 / t.sample_rate_hz)
            })
            .fold(1.0_f64, f64::max);
        for t in traces {
            let Some(v) = t.leads.get(*name) else {
                continue;
            };
            let step = (v.len() / 400).max(1);
            let mut d = String::new();
            for (k, s) in v.iter().enumerate().step_by(step) {
                let x = cx + 2.0 + (cell_w - 8.0) * (k as f64 * 1000.0 / t.sample_rate_hz) / t_max;
                let y = mid - (cell_h / 2.0 - 8.0) * f64::from(*s) * scale / f64::from(peak);
                let _ = write!(d, "{}{x:.1},{y:.1}", if d.is_empty() { "M" } else { "L" });
            }
            let _ = write!(
                out,
                r#"<path d="{d}" fill="none" stroke="{}" stroke-width="1.2"/>"#,
                t.colour
            );
        }
    }
    let _ = write!(
        out,
        r#"<text x="10" y="{}">full height ±{} mV</text>"#,
        h - 8.0,
        tick(f64::from(peak))
    );
    let items: Vec<(&str, &str)> = traces.iter().map(|t| (t.label, t.colour)).collect();
    legend(&mut out, 200.0, h - 8.0, &items);
    out.push_str("</svg>");
    out
}

/// A heatmap of `values` (rows x columns), coloured on one symmetric scale.
pub fn heatmap(
    title: &str,
    rows: &[String],
    cols: &[String],
    values: &[Vec<Option<f64>>],
    unit: &str,
) -> String {
    let (left, top, cell_w, cell_h) = (70.0, 50.0, 44.0, 20.0);
    let (w, h) = (
        left + cell_w * cols.len() as f64 + 20.0,
        top + cell_h * rows.len() as f64 + 30.0,
    );
    let peak = values
        .iter()
        .flatten()
        .flatten()
        .fold(0.0_f64, |m, v| m.max(v.abs()))
        .max(1e-12);
    let mut out = String::new();
    frame(&mut out, w, h, title);
    for (j, c) in cols.iter().enumerate() {
        let _ = write!(
            out,
            r#"<text x="{:.1}" y="{}" text-anchor="middle">{}</text>"#,
            left + cell_w * (j as f64 + 0.5),
            top - 6.0,
            escape(c)
        );
    }
    for (i, r) in rows.iter().enumerate() {
        let y = top + cell_h * i as f64;
        let _ = write!(
            out,
            r#"<text x="{}" y="{:.1}" text-anchor="end">{}</text>"#,
            left - 6.0,
            y + 14.0,
            escape(r)
        );
        for (j, v) in values.get(i).into_iter().flatten().enumerate() {
            let x = left + cell_w * j as f64;
            let (fill, text) = match v {
                Some(v) => (diverging(v / peak), tick(*v)),
                None => ("#f4f4f4".to_string(), String::new()),
            };
            let _ = write!(
                out,
                r##"<rect x="{x:.1}" y="{y:.1}" width="{cell_w}" height="{cell_h}" fill="{fill}" stroke="#fff"/><text x="{:.1}" y="{:.1}" text-anchor="middle" font-size="9">{text}</text>"##,
                x + cell_w / 2.0,
                y + 14.0
            );
        }
    }
    let _ = write!(
        out,
        r#"<text x="{left}" y="{}">{}: blue lower, red higher; full colour ±{}</text>"#,
        h - 8.0,
        escape(unit),
        tick(peak)
    );
    out.push_str("</svg>");
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nice_ranges_cover_the_data() {
        let (lo, hi, step) = nice_range(-0.03, 0.41);
        assert!(lo <= -0.03 && hi >= 0.41 && step > 0.0, "{lo} {hi} {step}");
        let (lo, hi, _) = nice_range(5.0, 5.0);
        assert!(lo < 5.0 && hi > 5.0);
    }

    #[test]
    fn plots_are_well_formed_and_escape_labels() {
        let bars = grouped_bars(
            "QRS <by> sex",
            "ms",
            &["V1".into(), "V2".into()],
            &[BarSeries {
                label: "F",
                colour: FEMALE,
                values: vec![Some((70.0, 5.0)), None],
            }],
        );
        assert!(bars.starts_with("<svg") && bars.ends_with("</svg>"));
        assert!(bars.contains("QRS &lt;by&gt; sex") && !bars.contains("<by>"));
        let hm = heatmap(
            "h",
            &["tx".into()],
            &["V1".into()],
            &[vec![Some(-1.0)]],
            "ms",
        );
        assert!(hm.contains(&diverging(-1.0)));
        assert_eq!(diverging(f64::NAN), "#ffffff");
    }
}
