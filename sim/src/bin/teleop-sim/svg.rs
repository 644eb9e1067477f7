//! Small hand-written SVG line plots and heat maps: axes, ticks, legend.
//!
//! Enough for the paper's figures without a plotting crate. Series are
//! decimated to at most [`MAX_POINTS`] points and printed with 4 significant
//! digits, so the files stay small enough to commit.

use std::fmt::Write;

/// Most points drawn per series.
pub const MAX_POINTS: usize = 600;

const COLORS: [&str; 6] = [
    "#1f77b4", "#d62728", "#2ca02c", "#ff7f0e", "#9467bd", "#555555",
];

/// One named line.
#[derive(Clone, Debug, Default)]
pub struct Series {
    /// Legend text.
    pub name: String,
    /// `(x, y)` points.
    pub points: Vec<(f64, f64)>,
    /// Dashed instead of solid.
    pub dashed: bool,
}

impl Series {
    /// A solid series.
    pub fn new(name: impl Into<String>, points: Vec<(f64, f64)>) -> Self {
        Self {
            name: name.into(),
            points,
            dashed: false,
        }
    }

    /// The same, dashed.
    pub fn dashed(mut self) -> Self {
        self.dashed = true;
        self
    }
}

/// One panel: a title, axis labels and its series.
#[derive(Clone, Debug, Default)]
pub struct Panel {
    /// Title above the panel.
    pub title: String,
    /// Label under the x axis.
    pub x_label: String,
    /// Label beside the y axis.
    pub y_label: String,
    /// Lines.
    pub series: Vec<Series>,
    /// Same scale on both axes (for paths in the plane).
    pub equal_aspect: bool,
}

/// A figure of panels stacked in a grid, `columns` wide.
#[derive(Clone, Debug)]
pub struct Figure {
    /// Caption at the top.
    pub caption: String,
    /// Panels, row by row.
    pub panels: Vec<Panel>,
    /// Panels per row.
    pub columns: usize,
}

const PW: f64 = 420.0;
const PH: f64 = 260.0;
const ML: f64 = 58.0;
const MR: f64 = 12.0;
const MT: f64 = 28.0;
const MB: f64 = 40.0;

/// Round numbers for axis ticks covering `[lo, hi]`.
fn ticks(lo: f64, hi: f64) -> Vec<f64> {
    let span = (hi - lo).max(1e-12);
    let raw = span / 5.0;
    let mag = 10f64.powf(raw.log10().floor());
    let step = [1.0, 2.0, 2.5, 5.0, 10.0]
        .iter()
        .map(|m| m * mag)
        .find(|s| span / s <= 6.0)
        .unwrap_or(10.0 * mag);
    let mut t = (lo / step).ceil() * step;
    let mut out = Vec::new();
    while t <= hi + 1e-9 * span {
        out.push(if t.abs() < 1e-12 * step { 0.0 } else { t });
        t += step;
    }
    out
}

fn fmt_num(v: f64) -> String {
    let s = format!("{v:.4}");
    let s = s.trim_end_matches('0').trim_end_matches('.');
    if s == "-0" { "0".into() } else { s.into() }
}

fn esc(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
}

fn decimate(points: &[(f64, f64)]) -> impl Iterator<Item = &(f64, f64)> {
    let step = points.len().div_ceil(MAX_POINTS).max(1);
    points
        .iter()
        .enumerate()
        .filter(move |(i, _)| i % step == 0 || *i + 1 == points.len())
        .map(|(_, p)| p)
}

fn bounds(panel: &Panel) -> (f64, f64, f64, f64) {
    let mut b = (
        f64::INFINITY,
        f64::NEG_INFINITY,
        f64::INFINITY,
        f64::NEG_INFINITY,
    );
    for s in &panel.series {
        for &(x, y) in &s.points {
            if x.is_finite() && y.is_finite() {
                b = (b.0.min(x), b.1.max(x), b.2.min(y), b.3.max(y));
            }
        }
    }
    if !b.0.is_finite() {
        return (0.0, 1.0, 0.0, 1.0);
    }
    let pad = |lo: f64, hi: f64| {
        if hi - lo < 1e-9 {
            (lo - 0.5, hi + 0.5)
        } else {
            let p = 0.04 * (hi - lo);
            (lo - p, hi + p)
        }
    };
    let (x0, x1) = pad(b.0, b.1);
    let (y0, y1) = pad(b.2, b.3);
    (x0, x1, y0, y1)
}

fn panel_svg(out: &mut String, panel: &Panel, ox: f64, oy: f64) {
    let (mut x0, mut x1, mut y0, mut y1) = bounds(panel);
    let (w, h) = (PW - ML - MR, PH - MT - MB);
    if panel.equal_aspect {
        // Widen the tighter axis so one metre is as long on both.
        let sx = (x1 - x0) / w;
        let sy = (y1 - y0) / h;
        if sx > sy {
            let c = 0.5 * (y0 + y1);
            (y0, y1) = (c - 0.5 * sx * h, c + 0.5 * sx * h);
        } else {
            let c = 0.5 * (x0 + x1);
            (x0, x1) = (c - 0.5 * sy * w, c + 0.5 * sy * w);
        }
    }
    let px = |x: f64| ox + ML + (x - x0) / (x1 - x0) * w;
    let py = |y: f64| oy + MT + (1.0 - (y - y0) / (y1 - y0)) * h;
    let _ = writeln!(
        out,
        r##"<rect x="{:.1}" y="{:.1}" width="{w:.1}" height="{h:.1}" fill="none" stroke="#888"/>"##,
        ox + ML,
        oy + MT
    );
    let _ = writeln!(
        out,
        r#"<text x="{:.1}" y="{:.1}" text-anchor="middle" font-weight="bold">{}</text>"#,
        ox + ML + w / 2.0,
        oy + MT - 9.0,
        esc(&panel.title)
    );
    for t in ticks(x0, x1) {
        let x = px(t);
        let _ = writeln!(
            out,
            r##"<line x1="{x:.1}" y1="{:.1}" x2="{x:.1}" y2="{:.1}" stroke="#eee"/><text x="{x:.1}" y="{:.1}" text-anchor="middle">{}</text>"##,
            oy + MT,
            oy + MT + h,
            oy + MT + h + 14.0,
            fmt_num(t)
        );
    }
    for t in ticks(y0, y1) {
        let y = py(t);
        let _ = writeln!(
            out,
            r##"<line x1="{:.1}" y1="{y:.1}" x2="{:.1}" y2="{y:.1}" stroke="#eee"/><text x="{:.1}" y="{:.1}" text-anchor="end">{}</text>"##,
            ox + ML,
            ox + ML + w,
            ox + ML - 4.0,
            y + 4.0,
            fmt_num(t)
        );
    }
    let _ = writeln!(
        out,
        r#"<text x="{:.1}" y="{:.1}" text-anchor="middle">{}</text>"#,
        ox + ML + w / 2.0,
        oy + PH - 8.0,
        esc(&panel.x_label)
    );
    let _ = writeln!(
        out,
        r#"<text transform="translate({:.1},{:.1}) rotate(-90)" text-anchor="middle">{}</text>"#,
        ox + 13.0,
        oy + MT + h / 2.0,
        esc(&panel.y_label)
    );
    let dash = |s: &Series| {
        if s.dashed {
            r#" stroke-dasharray="5,3""#
        } else {
            ""
        }
    };
    for (i, s) in panel.series.iter().enumerate() {
        let color = COLORS[i % COLORS.len()];
        let mut pts = String::new();
        for &(x, y) in decimate(&s.points) {
            if x.is_finite() && y.is_finite() {
                let _ = write!(pts, "{:.1},{:.1} ", px(x), py(y));
            }
        }
        let _ = writeln!(
            out,
            r#"<polyline fill="none" stroke="{color}" stroke-width="1.4"{} points="{}"/>"#,
            dash(s),
            pts.trim_end()
        );
    }
    // The legend last, on a veil, so lines never hide it.
    let lx = ox + ML + w - 150.0;
    let _ = writeln!(
        out,
        r#"<rect x="{:.1}" y="{:.1}" width="148" height="{:.1}" fill="white" fill-opacity="0.85"/>"#,
        lx - 4.0,
        oy + MT + 2.0,
        13.0 * panel.series.len() as f64 + 4.0
    );
    for (i, s) in panel.series.iter().enumerate() {
        let color = COLORS[i % COLORS.len()];
        let ly = oy + MT + 12.0 + 13.0 * i as f64;
        let _ = writeln!(
            out,
            r#"<line x1="{lx:.1}" y1="{:.1}" x2="{:.1}" y2="{:.1}" stroke="{color}" stroke-width="2"{}/><text x="{:.1}" y="{ly:.1}">{}</text>"#,
            ly - 4.0,
            lx + 16.0,
            ly - 4.0,
            dash(s),
            lx + 20.0,
            esc(&s.name)
        );
    }
}

impl Figure {
    /// The figure as an SVG document.
    pub fn to_svg(&self) -> String {
        let cols = self.columns.max(1);
        let rows = self.panels.len().div_ceil(cols).max(1);
        let (width, height) = (PW * cols as f64, PH * rows as f64 + 24.0);
        let mut out = String::new();
        let _ = writeln!(
            out,
            r#"<svg xmlns="http://www.w3.org/2000/svg" width="{width}" height="{height}" viewBox="0 0 {width} {height}" font-family="sans-serif" font-size="11">"#
        );
        let _ = writeln!(out, r#"<rect width="100%" height="100%" fill="white"/>"#);
        let _ = writeln!(
            out,
            r#"<text x="{:.1}" y="17" text-anchor="middle" font-size="13">{}</text>"#,
            width / 2.0,
            esc(&self.caption)
        );
        for (i, p) in self.panels.iter().enumerate() {
            let (c, r) = (i % cols, i / cols);
            panel_svg(&mut out, p, c as f64 * PW, 24.0 + r as f64 * PH);
        }
        out.push_str("</svg>\n");
        out
    }
}

/// A grid of cells coloured by value, with a label in each (the sweep).
#[derive(Clone, Debug)]
pub struct HeatMap {
    /// Caption.
    pub caption: String,
    /// Label of the columns' axis.
    pub x_label: String,
    /// Label of the rows' axis.
    pub y_label: String,
    /// Column values.
    pub xs: Vec<f64>,
    /// Row values.
    pub ys: Vec<f64>,
    /// `cells[row][col]`: the value, or `None` for "did not converge" (grey).
    pub cells: Vec<Vec<Option<f64>>>,
    /// Unit shown after each value.
    pub unit: String,
}

impl HeatMap {
    /// The map as an SVG document; green is small, red is large.
    pub fn to_svg(&self) -> String {
        let (cw, ch) = (56.0, 30.0);
        let (ml, mt) = (70.0, 40.0);
        let width = ml + cw * self.xs.len() as f64 + 20.0;
        let height = mt + ch * self.ys.len() as f64 + 50.0;
        let max = self
            .cells
            .iter()
            .flatten()
            .flatten()
            .cloned()
            .fold(0.0_f64, f64::max)
            .max(1e-9);
        let mut out = String::new();
        let _ = writeln!(
            out,
            r#"<svg xmlns="http://www.w3.org/2000/svg" width="{width}" height="{height}" viewBox="0 0 {width} {height}" font-family="sans-serif" font-size="10">"#
        );
        let _ = writeln!(out, r#"<rect width="100%" height="100%" fill="white"/>"#);
        let _ = writeln!(
            out,
            r#"<text x="{:.1}" y="16" text-anchor="middle" font-size="12">{}</text>"#,
            width / 2.0,
            esc(&self.caption)
        );
        for (r, row) in self.cells.iter().enumerate() {
            // Largest row value at the top.
            let y = mt + ch * (self.ys.len() - 1 - r) as f64;
            for (c, cell) in row.iter().enumerate() {
                let x = ml + cw * c as f64;
                let (fill, text) = match cell {
                    Some(v) => {
                        let f = (v / max).clamp(0.0, 1.0).sqrt();
                        let (red, green) = ((255.0 * f) as u8, (200.0 * (1.0 - f) + 40.0) as u8);
                        (
                            format!("rgb({red},{green},80)"),
                            fmt_num((v * 100.0).round() / 100.0),
                        )
                    }
                    None => ("#bbb".to_string(), "no".to_string()),
                };
                let _ = writeln!(
                    out,
                    r#"<rect x="{x:.1}" y="{y:.1}" width="{cw}" height="{ch}" fill="{fill}" stroke="white"/><text x="{:.1}" y="{:.1}" text-anchor="middle">{}</text>"#,
                    x + cw / 2.0,
                    y + ch / 2.0 + 4.0,
                    text
                );
            }
            let _ = writeln!(
                out,
                r#"<text x="{:.1}" y="{:.1}" text-anchor="end">{}</text>"#,
                ml - 5.0,
                y + ch / 2.0 + 4.0,
                fmt_num(self.ys[r])
            );
        }
        let bottom = mt + ch * self.ys.len() as f64;
        for (c, v) in self.xs.iter().enumerate() {
            let _ = writeln!(
                out,
                r#"<text x="{:.1}" y="{:.1}" text-anchor="middle">{}</text>"#,
                ml + cw * c as f64 + cw / 2.0,
                bottom + 13.0,
                fmt_num(*v)
            );
        }
        let _ = writeln!(
            out,
            r#"<text x="{:.1}" y="{:.1}" text-anchor="middle">{} (cells: {}; grey "no": did not converge)</text>"#,
            ml + cw * self.xs.len() as f64 / 2.0,
            bottom + 32.0,
            esc(&self.x_label),
            esc(&self.unit)
        );
        let _ = writeln!(
            out,
            r#"<text transform="translate(14,{:.1}) rotate(-90)" text-anchor="middle">{}</text>"#,
            mt + ch * self.ys.len() as f64 / 2.0,
            esc(&self.y_label)
        );
        out.push_str("</svg>\n");
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ticks_are_round_and_cover_the_range() {
        assert_eq!(ticks(0.0, 10.0), vec![0.0, 2.0, 4.0, 6.0, 8.0, 10.0]);
        let t = ticks(-0.33, 0.71);
        assert!(t.first().unwrap_or(&1.0) >= &-0.33 && t.len() >= 3);
        assert_eq!(fmt_num(2.50), "2.5");
        assert_eq!(fmt_num(-0.0), "0");
    }

    #[test]
    fn figure_is_well_formed_and_decimated() {
        let pts: Vec<(f64, f64)> = (0..10_000).map(|i| (i as f64, (i as f64).sin())).collect();
        let fig = Figure {
            caption: "a <test>".into(),
            panels: vec![Panel {
                title: "p".into(),
                series: vec![
                    Series::new("sin", pts),
                    Series::new("nan", vec![(f64::NAN, 1.0)]),
                ],
                ..Panel::default()
            }],
            columns: 1,
        };
        let svg = fig.to_svg();
        assert!(svg.starts_with("<svg") && svg.ends_with("</svg>\n"));
        assert!(svg.contains("a &lt;test&gt;"));
        let poly = svg
            .lines()
            .find(|l| l.starts_with("<polyline"))
            .unwrap_or("");
        let n = poly.matches(',').count();
        assert!(n <= MAX_POINTS + 1 && n > MAX_POINTS / 2, "{n} points");
        assert!(!svg.contains("NaN"));
    }
}
