//! The blind-spot map drawn: the unrolled chest as SVG, coloured by one reading.

use std::fmt::Write as _;

use super::{BlindspotMap, PointReading};
use crate::svg::{diverging, escape};

/// The reading a picture shows.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MapField {
    St,
    Tpte,
    Qrs,
}

impl MapField {
    fn of(self, r: &PointReading) -> Option<f64> {
        match self {
            Self::St => r.st_mv,
            Self::Tpte => r.tpte_ms,
            Self::Qrs => r.qrs_duration_ms,
        }
    }

    fn title(self) -> &'static str {
        match self {
            Self::St => "ST amplitude 20 ms after the J point",
            Self::Tpte => "T peak to T end",
            Self::Qrs => "QRS duration",
        }
    }

    fn unit(self) -> &'static str {
        match self {
            Self::St => "mV",
            Self::Tpte | Self::Qrs => "ms",
        }
    }
}

/// Where the unrolled chest sits on the picture: its extent, the cell size and the margins.
struct ChestFrame {
    /// Pixels per mm.
    px: f64,
    /// Grid step, mm.
    g: f64,
    lo_x: f64,
    hi_x: f64,
    lo_y: f64,
    hi_y: f64,
    /// Left and top margins, px.
    ml: f64,
    mt: f64,
    w: f64,
    h: f64,
}

impl ChestFrame {
    fn of(map: &BlindspotMap) -> Self {
        let px = 2.0;
        let g = map.options.grid_mm;
        let (mut lo_x, mut hi_x, mut lo_y, mut hi_y) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
        for r in &map.points {
            lo_x = lo_x.min(r.point.arc_mm);
            hi_x = hi_x.max(r.point.arc_mm);
            lo_y = lo_y.min(r.point.height_mm);
            hi_y = hi_y.max(r.point.height_mm);
        }
        if map.points.is_empty() {
            (lo_x, hi_x, lo_y, hi_y) = (-100.0, 100.0, -100.0, 100.0);
        }
        let (ml, mt) = (60.0, 80.0);
        Self {
            px,
            g,
            lo_x,
            hi_x,
            lo_y,
            hi_y,
            ml,
            mt,
            w: (hi_x - lo_x + g) * px + ml + 200.0,
            h: (hi_y - lo_y + g) * px + mt + 60.0,
        }
    }

    fn sx(&self, a: f64) -> f64 {
        self.ml + (a - self.lo_x + self.g / 2.0) * self.px
    }

    fn sy(&self, z: f64) -> f64 {
        self.mt + (self.hi_y - z + self.g / 2.0) * self.px
    }
}

/// The colour scale of a field: ST symmetric about zero, durations about their median.
fn colour_scale(field: MapField, values: &[f64]) -> (f64, f64) {
    let (vmin, vmax) = values
        .iter()
        .fold((f64::MAX, f64::MIN), |(a, b), v| (a.min(*v), b.max(*v)));
    match field {
        MapField::St => (0.0, vmin.abs().max(vmax.abs()).max(1e-9)),
        _ => {
            let mut s = values.to_vec();
            s.sort_by(f64::total_cmp);
            let mid = s.get(s.len() / 2).copied().unwrap_or(0.0);
            (mid, (vmax - mid).max(mid - vmin).max(1e-9))
        }
    }
}

/// The title lines and the axes' ticks every 50 mm.
fn svg_header(o: &mut String, map: &BlindspotMap, field: MapField, f: &ChestFrame) {
    let (w, h, ml) = (f.w, f.h, f.ml);
    let _ = writeln!(
        o,
        r##"<svg xmlns="http://www.w3.org/2000/svg" width="{w:.0}" height="{h:.0}" font-family="sans-serif" font-size="12">"##
    );
    let _ = writeln!(o, r##"<rect width="100%" height="100%" fill="white"/>"##);
    let _ = writeln!(
        o,
        r##"<text x="{ml}" y="20" font-size="15">{}: {} ({}, {:.0} y), {}</text>"##,
        field.title(),
        escape(&map.subject_id),
        escape(&map.sex),
        map.age_years,
        escape(&map.scenario)
    );
    let sub = match field {
        MapField::St => format!(
            "outlined: ST at or above {} mV ({:.1}% of the map); ECG scale {}",
            map.options.cut_mv,
            100.0 * map.elevated_fraction,
            map.ecg_scale
        ),
        _ => format!("ECG scale {}", map.ecg_scale),
    };
    let _ = writeln!(o, r##"<text x="{ml}" y="40">{}</text>"##, escape(&sub));
    let _ = writeln!(
        o,
        r##"<text x="{ml}" y="58">the chest unrolled: arc length from the midline (the patient's left to the right) and height above V6, mm</text>"##
    );
    let tick = |v: f64| (v / 50.0).ceil() as i64;
    for k in tick(f.lo_x)..=((f.hi_x / 50.0).floor() as i64) {
        let a = k as f64 * 50.0;
        let _ = writeln!(
            o,
            r##"<text x="{:.1}" y="{:.1}" text-anchor="middle" fill="#444">{a:.0}</text>"##,
            f.sx(a),
            f.sy(f.lo_y) + f.g * f.px / 2.0 + 16.0
        );
    }
    for k in tick(f.lo_y)..=((f.hi_y / 50.0).floor() as i64) {
        let z = k as f64 * 50.0;
        let _ = writeln!(
            o,
            r##"<text x="{:.1}" y="{:.1}" text-anchor="end" fill="#444">{z:.0}</text>"##,
            ml - 6.0,
            f.sy(z) + 4.0
        );
    }
}

/// One square per virtual electrode, coloured by the field; elevated ST outlined.
fn svg_cells(
    o: &mut String,
    map: &BlindspotMap,
    field: MapField,
    f: &ChestFrame,
    scale: (f64, f64),
) {
    let (centre, span) = scale;
    let (g, px) = (f.g, f.px);
    for r in &map.points {
        let fill = field
            .of(r)
            .map_or_else(|| "#bbbbbb".into(), |v| diverging((v - centre) / span));
        let elevated =
            matches!(field, MapField::St) && r.st_mv.is_some_and(|s| s >= map.options.cut_mv);
        let stroke = if elevated {
            r##" stroke="black" stroke-width="1.5""##
        } else {
            ""
        };
        let _ = writeln!(
            o,
            r##"<rect x="{:.1}" y="{:.1}" width="{:.1}" height="{:.1}" fill="{fill}"{stroke} shape-rendering="crispEdges"/>"##,
            f.sx(r.point.arc_mm) - g * px / 2.0,
            f.sy(r.point.height_mm) - g * px / 2.0,
            g * px + 0.5,
            g * px + 0.5
        );
    }
}

/// The study placements' V1-V6 (red where they meet the STEMI criteria) and the standard
/// electrodes, labelled.
fn svg_electrodes(o: &mut String, map: &BlindspotMap, f: &ChestFrame) {
    for p in map.placements.iter().filter(|p| p.set_name != "baseline") {
        for e in &p.electrodes {
            let colour = if p.st_elevation { "#aa0000" } else { "#555555" };
            let _ = writeln!(
                o,
                r##"<circle cx="{:.1}" cy="{:.1}" r="1.6" fill="{colour}" opacity="0.6"><title>{} {}</title></circle>"##,
                f.sx(e.arc_mm),
                f.sy(e.height_mm),
                escape(&p.set_name),
                e.electrode
            );
        }
    }
    for e in &map.standard {
        let (x, y) = (f.sx(e.arc_mm), f.sy(e.height_mm));
        let _ = writeln!(
            o,
            r##"<circle cx="{x:.1}" cy="{y:.1}" r="5" fill="none" stroke="black" stroke-width="2"/><text x="{:.1}" y="{:.1}" font-weight="bold">{}</text>"##,
            x + 6.0,
            y - 6.0,
            e.electrode
        );
    }
}

/// The colour bar with its values, and the legend.
fn svg_colour_bar(o: &mut String, field: MapField, f: &ChestFrame, scale: (f64, f64), empty: bool) {
    let (centre, span) = scale;
    let (bx, mt) = (f.w - 170.0, f.mt);
    for k in 0..=20 {
        let v = 1.0 - f64::from(k) / 10.0;
        let _ = writeln!(
            o,
            r##"<rect x="{bx:.0}" y="{:.1}" width="18" height="10" fill="{}"/>"##,
            mt + f64::from(k) * 10.0,
            diverging(v)
        );
    }
    if empty {
        let _ = writeln!(
            o,
            r##"<text x="{:.0}" y="{:.1}">not found at any point</text>"##,
            bx - 10.0,
            mt - 8.0
        );
    }
    for (k, v) in [(0, 1.0), (10, 0.0), (20, -1.0)]
        .into_iter()
        .filter(|_| !empty)
    {
        let _ = writeln!(
            o,
            r##"<text x="{:.0}" y="{:.1}">{:.3} {}</text>"##,
            bx + 24.0,
            mt + f64::from(k) * 10.0 + 9.0,
            centre + v * span,
            field.unit()
        );
    }
    let _ = writeln!(
        o,
        r##"<text x="{bx:.0}" y="{:.0}">grey dots: the other</text><text x="{bx:.0}" y="{:.0}">placements' V1-V6</text><text x="{bx:.0}" y="{:.0}" fill="#aa0000">red: STEMI there</text>"##,
        mt + 240.0,
        mt + 255.0,
        mt + 270.0
    );
}

/// The unrolled chest (arc length across, height up) coloured by one field; for ST, the
/// points at or above the cut-point outlined; the standard V1-V6 as labelled circles and every
/// other placement's V1-V6 as small dots.
pub fn svg(map: &BlindspotMap, field: MapField) -> String {
    let frame = ChestFrame::of(map);
    let values: Vec<f64> = map.points.iter().filter_map(|r| field.of(r)).collect();
    let scale = colour_scale(field, &values);
    let mut o = String::new();
    svg_header(&mut o, map, field, &frame);
    svg_cells(&mut o, map, field, &frame, scale);
    svg_electrodes(&mut o, map, &frame);
    svg_colour_bar(&mut o, field, &frame, scale, values.is_empty());
    o.push_str("</svg>\n");
    o
}
