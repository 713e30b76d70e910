//! Small, dependency-free SVG plots: time series with limit lines, and 3-D paths seen in an
//! isometric view. Enough for a person to look at a plan, a flight or a dataset sample.

use std::fmt::Write;

use nalgebra::Point3;

/// Colours for successive series (colour-blind-safe palette).
pub const PALETTE: [&str; 10] = [
    "#0072B2", "#D55E00", "#009E73", "#CC79A7", "#E69F00", "#56B4E9", "#F0E442", "#000000",
    "#999999", "#882255",
];

/// One line of a time plot.
pub struct Series<'a> {
    /// Legend text.
    pub label: &'a str,
    /// x values.
    pub x: &'a [f64],
    /// y values, same length.
    pub y: &'a [f64],
    /// Stroke colour.
    pub colour: &'a str,
}

/// A panel: a title, series, and optional horizontal limit lines.
pub struct Panel<'a> {
    /// Title above the panel (with unit).
    pub title: String,
    /// The lines.
    pub series: Vec<Series<'a>>,
    /// Horizontal reference lines (value, label), drawn dashed red.
    pub limits: Vec<(f64, String)>,
}

/// A 3-D path to draw: points and one colour per segment between them.
pub struct Path3<'a> {
    /// The points.
    pub points: &'a [Point3<f64>],
    /// Colour per point (the segment ending at the point uses it).
    pub colours: Vec<&'a str>,
    /// Stroke width.
    pub width: f64,
}

/// A heatmap: a value and a sample count per cell (`None`: no sample).
pub struct Heatmap {
    /// Title above it (with unit).
    pub title: String,
    /// Labels of the rows (bottom to top).
    pub row_labels: Vec<String>,
    /// Labels of the columns (left to right).
    pub col_labels: Vec<String>,
    /// What the rows are.
    pub row_title: String,
    /// What the columns are.
    pub col_title: String,
    /// `cells[row][col]` = (value, samples).
    pub cells: Vec<Vec<Option<(f64, usize)>>>,
    /// Values mapped to the ends of the colour ramp.
    pub range: (f64, f64),
    /// Whether larger values are better (green) or worse.
    pub higher_is_better: bool,
}

/// An SVG document being built, with a fixed canvas size.
pub struct Svg {
    body: String,
    width: f64,
    height: f64,
}

impl Svg {
    /// A blank canvas.
    pub fn new(width: f64, height: f64) -> Self {
        Self {
            body: String::new(),
            width,
            height,
        }
    }

    /// Draws text at (x, y).
    pub fn text(&mut self, x: f64, y: f64, size: f64, anchor: &str, text: &str) {
        let _ = writeln!(
            self.body,
            r#"<text x="{x:.1}" y="{y:.1}" font-size="{size}" text-anchor="{anchor}" font-family="sans-serif">{}</text>"#,
            escape(text)
        );
    }

    fn polyline(&mut self, pts: &[(f64, f64)], colour: &str, width: f64, dash: bool) {
        let mut d = String::new();
        for (x, y) in pts {
            let _ = write!(d, "{x:.2},{y:.2} ");
        }
        let dash = if dash {
            r#" stroke-dasharray="6,4""#
        } else {
            ""
        };
        let _ = writeln!(
            self.body,
            r#"<polyline points="{d}" fill="none" stroke="{colour}" stroke-width="{width}"{dash}/>"#
        );
    }

    /// Draws a time-series panel in the rectangle (x0, y0, w, h).
    pub fn panel(&mut self, rect: (f64, f64, f64, f64), panel: &Panel) {
        let (x0, y0, w, h) = rect;
        let xs = panel.series.iter().flat_map(|s| s.x.iter().copied());
        let ys = panel
            .series
            .iter()
            .flat_map(|s| s.y.iter().copied())
            .chain(panel.limits.iter().map(|l| l.0));
        let (xmin, xmax) = extent(xs);
        let (ymin, ymax) = extent(ys);
        let (ymin, ymax) = pad(ymin, ymax);
        let sx = |x: f64| x0 + 50.0 + (x - xmin) / (xmax - xmin).max(1e-12) * (w - 60.0);
        let sy = |y: f64| y0 + h - 25.0 - (y - ymin) / (ymax - ymin) * (h - 45.0);
        let _ = writeln!(
            self.body,
            r##"<rect x="{:.1}" y="{:.1}" width="{:.1}" height="{:.1}" fill="none" stroke="#ccc"/>"##,
            x0 + 50.0,
            y0 + 20.0,
            w - 60.0,
            h - 45.0
        );
        self.text(x0 + 50.0, y0 + 14.0, 13.0, "start", &panel.title);
        for (v, anchor, x) in [(ymin, "end", x0 + 46.0), (ymax, "end", x0 + 46.0)] {
            self.text(x, sy(v) + 4.0, 10.0, anchor, &format!("{v:.3}"));
        }
        self.text(
            sx(xmin),
            y0 + h - 10.0,
            10.0,
            "start",
            &format!("{xmin:.2}"),
        );
        self.text(
            sx(xmax),
            y0 + h - 10.0,
            10.0,
            "end",
            &format!("{xmax:.2} s"),
        );
        for (v, label) in &panel.limits {
            self.polyline(&[(sx(xmin), sy(*v)), (sx(xmax), sy(*v))], "#d00", 1.0, true);
            self.text(sx(xmax) - 4.0, sy(*v) - 4.0, 10.0, "end", label);
        }
        for (i, s) in panel.series.iter().enumerate() {
            let pts: Vec<(f64, f64)> = s.x.iter().zip(s.y).map(|(&x, &y)| (sx(x), sy(y))).collect();
            self.polyline(&pts, s.colour, 1.5, false);
            self.text(
                x0 + w - 12.0,
                y0 + 34.0 + 13.0 * i as f64,
                10.0,
                "end",
                s.label,
            );
            let _ = writeln!(
                self.body,
                r#"<rect x="{:.1}" y="{:.1}" width="8" height="3" fill="{}"/>"#,
                x0 + w - 10.0,
                y0 + 30.0 + 13.0 * i as f64,
                s.colour
            );
        }
    }

    /// Draws 3-D paths in an isometric view inside the rectangle (x0, y0, w, h), with axis arrows
    /// labelled by `axis_names` (e.g. north, east, down).
    pub fn view3d(
        &mut self,
        rect: (f64, f64, f64, f64),
        title: &str,
        paths: &[Path3],
        axis_names: [&str; 3],
    ) {
        let (x0, y0, w, h) = rect;
        // Isometric projection: x to the lower left, y to the lower right, z up the page (SVG's
        // y axis points down, hence the signs).
        let project = |p: &Point3<f64>| -> (f64, f64) {
            let c = 30f64.to_radians().cos();
            let s = 30f64.to_radians().sin();
            ((p.y - p.x) * c, -p.z + (p.x + p.y) * s)
        };
        let projected: Vec<Vec<(f64, f64)>> = paths
            .iter()
            .map(|p| p.points.iter().map(project).collect())
            .collect();
        let (umin, umax) = extent(projected.iter().flatten().map(|q| q.0));
        let (vmin, vmax) = extent(projected.iter().flatten().map(|q| q.1));
        let scale =
            ((w - 40.0) / (umax - umin).max(1e-9)).min((h - 60.0) / (vmax - vmin).max(1e-9));
        let map = |(u, v): (f64, f64)| {
            (
                x0 + w / 2.0 + (u - 0.5 * (umin + umax)) * scale,
                y0 + 30.0 + (h - 60.0) / 2.0 + (v - 0.5 * (vmin + vmax)) * scale,
            )
        };
        self.text(x0 + 10.0, y0 + 14.0, 13.0, "start", title);
        for (path, pts) in paths.iter().zip(&projected) {
            // Consecutive segments of one colour go into one polyline (fewer SVG elements).
            let mut i = 1;
            while i < pts.len() {
                let (start, colour) = (i - 1, path.colours[i]);
                while i < pts.len() && path.colours[i] == colour {
                    i += 1;
                }
                let seg: Vec<(f64, f64)> = pts[start..i].iter().map(|&q| map(q)).collect();
                self.polyline(&seg, colour, path.width, false);
            }
        }
        // Axis gizmo in the lower-left corner.
        let origin = (x0 + 30.0, y0 + h - 30.0);
        for (k, name) in axis_names.iter().enumerate() {
            let mut e = Point3::origin();
            e[k] = 1.0;
            let (u, v) = project(&e);
            let tip = (origin.0 + u * 20.0, origin.1 + v * 20.0);
            self.polyline(&[origin, tip], "#444", 1.0, false);
            self.text(tip.0, tip.1 - 2.0, 9.0, "middle", name);
        }
    }

    /// Draws a heatmap in the rectangle (x0, y0, w, h): one coloured cell per (row, column), the
    /// value and the sample count written in it; rows are drawn bottom-up (row 0 at the bottom).
    pub fn heatmap(&mut self, rect: (f64, f64, f64, f64), map: &Heatmap) {
        let (x0, y0, w, h) = rect;
        let (left, top, bottom) = (70.0, 22.0, 36.0);
        let rows = map.row_labels.len().max(1);
        let cols = map.col_labels.len().max(1);
        let cw = (w - left - 10.0) / cols as f64;
        let ch = (h - top - bottom) / rows as f64;
        let (lo, hi) = map.range;
        self.text(x0 + left, y0 + 14.0, 13.0, "start", &map.title);
        for r in 0..rows {
            for c in 0..cols {
                let x = x0 + left + c as f64 * cw;
                let y = y0 + top + (rows - 1 - r) as f64 * ch;
                let cell = map
                    .cells
                    .get(r)
                    .and_then(|row| row.get(c))
                    .copied()
                    .flatten();
                let fill = match cell {
                    Some((v, _)) if v.is_finite() => {
                        let mut t = ((v - lo) / (hi - lo).max(1e-12)).clamp(0.0, 1.0);
                        if !map.higher_is_better {
                            t = 1.0 - t;
                        }
                        ramp(t)
                    }
                    _ => "#eeeeee".to_string(),
                };
                let _ = writeln!(
                    self.body,
                    r##"<rect x="{x:.1}" y="{y:.1}" width="{cw:.1}" height="{ch:.1}" fill="{fill}" stroke="#fff"/>"##
                );
                if let Some((v, n)) = cell {
                    self.text(
                        x + cw / 2.0,
                        y + ch / 2.0 - 1.0,
                        10.0,
                        "middle",
                        &format!("{v:.3}"),
                    );
                    self.text(
                        x + cw / 2.0,
                        y + ch / 2.0 + 11.0,
                        8.0,
                        "middle",
                        &format!("n={n}"),
                    );
                }
            }
        }
        for (r, label) in map.row_labels.iter().enumerate() {
            let y = y0 + top + (rows - 1 - r) as f64 * ch + ch / 2.0 + 4.0;
            self.text(x0 + left - 4.0, y, 9.0, "end", label);
        }
        for (c, label) in map.col_labels.iter().enumerate() {
            let x = x0 + left + c as f64 * cw + cw / 2.0;
            self.text(x, y0 + h - bottom + 14.0, 9.0, "middle", label);
        }
        self.text(
            x0 + left + (w - left) / 2.0,
            y0 + h - 6.0,
            10.0,
            "middle",
            &map.col_title,
        );
        self.text(x0 + 4.0, y0 + top - 4.0, 10.0, "start", &map.row_title);
    }

    /// The finished document.
    pub fn finish(self) -> String {
        format!(
            r#"<svg xmlns="http://www.w3.org/2000/svg" width="{w}" height="{h}" viewBox="0 0 {w} {h}">
<rect width="100%" height="100%" fill="white"/>
{body}</svg>
"#,
            w = self.width,
            h = self.height,
            body = self.body
        )
    }
}

/// Red (t = 0, bad) to yellow to green (t = 1, good).
fn ramp(t: f64) -> String {
    let (r, g) = if t < 0.5 {
        (1.0, 2.0 * t)
    } else {
        (2.0 * (1.0 - t), 1.0)
    };
    let f = |v: f64| (60.0 + 180.0 * v).round() as u8;
    format!("#{:02x}{:02x}{:02x}", f(r), f(g), 90)
}

fn extent(values: impl Iterator<Item = f64>) -> (f64, f64) {
    values
        .filter(|v| v.is_finite())
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| {
            (lo.min(v), hi.max(v))
        })
}

fn pad(lo: f64, hi: f64) -> (f64, f64) {
    if !lo.is_finite() {
        return (0.0, 1.0);
    }
    let span = (hi - lo).max(1e-9);
    (lo - 0.05 * span, hi + 0.05 * span)
}

fn escape(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn svg_has_panels_limits_and_paths() {
        let x = [0.0, 1.0, 2.0];
        let y = [1.0, 3.0, 2.0];
        let mut svg = Svg::new(400.0, 400.0);
        svg.panel(
            (0.0, 0.0, 400.0, 200.0),
            &Panel {
                title: "speed <m/s>".into(),
                series: vec![Series {
                    label: "speed",
                    x: &x,
                    y: &y,
                    colour: PALETTE[0],
                }],
                limits: vec![(2.5, "limit".into())],
            },
        );
        let pts = [
            Point3::origin(),
            Point3::new(1.0, 0.0, 0.0),
            Point3::new(1.0, 1.0, 0.0),
        ];
        svg.view3d(
            (0.0, 200.0, 400.0, 200.0),
            "path",
            &[Path3 {
                points: &pts,
                colours: vec![PALETTE[1], PALETTE[1], PALETTE[2]],
                width: 2.0,
            }],
            ["x", "y", "z"],
        );
        let doc = svg.finish();
        assert!(doc.starts_with("<svg"));
        assert!(doc.contains("speed &lt;m/s&gt;"));
        assert!(doc.contains("stroke-dasharray"));
        assert_eq!(
            doc.matches(PALETTE[2]).count(),
            1,
            "one run per colour change"
        );
        assert!(doc.trim_end().ends_with("</svg>"));
    }
}
