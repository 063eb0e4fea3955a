//! Minimal SVG line/scatter/bar charts for the Markdown reports: no font files, no system
//! libraries, text as plain SVG `<text>`, so the figures build and render anywhere.
//!
//! Nothing may fall outside the figure or onto the data whatever the renderer's font: a
//! title wraps onto as many lines as it needs at a generous estimate of the glyphs' width,
//! and the legend sits below the plot, in rows that fit the width; the panel grows to hold
//! both.

use std::fmt::Write as _;

#[derive(Debug, Clone)]
pub(crate) enum Mark {
    Line {
        points: Vec<(f64, f64)>,
        color: &'static str,
        opacity: f64,
        width: f64,
    },
    Dots {
        points: Vec<(f64, f64)>,
        color: &'static str,
        radius: f64,
    },
}

/// One panel: title, axis labels and its marks.
#[derive(Debug, Clone, Default)]
pub(crate) struct Panel {
    pub title: String,
    pub x_label: String,
    pub y_label: String,
    pub marks: Vec<Mark>,
    /// Legend entries (color, label).
    pub legend: Vec<(&'static str, String)>,
}

const W: f64 = 640.0;
const H: f64 = 260.0;
const LEFT: f64 = 64.0;
const RIGHT: f64 = 16.0;
const TOP: f64 = 28.0;
const BOTTOM: f64 = 40.0;
/// A title line's height (13 px bold) and a legend row's (11 px).
const TITLE_LINE: f64 = 16.0;
const LEGEND_ROW: f64 = 15.0;
/// Upper estimates of a glyph's advance, as a share of the font size, for the sans-serif
/// fonts renderers pick (DejaVu Sans Bold averages about 0.63 em over English text, its
/// widest capitals reach 0.8): titles and legends are laid out at these, so they fit
/// with room to spare.
const BOLD_EM: f64 = 0.68;
const REGULAR_EM: f64 = 0.62;

/// `text` in lines of at most `width` pixels at `font_px` (words are never split; a word
/// longer than a line gets a line of its own).
fn wrap(text: &str, width: f64, font_px: f64, em: f64) -> Vec<String> {
    let per_line = ((width / (font_px * em)).floor() as usize).max(1);
    let mut lines: Vec<String> = vec![];
    for word in text.split_whitespace() {
        match lines.last_mut() {
            Some(line) if line.chars().count() + 1 + word.chars().count() <= per_line => {
                line.push(' ');
                line.push_str(word);
            }
            _ => lines.push(word.to_string()),
        }
    }
    lines
}

/// The legend's entries laid out in rows below the plot: (row, x offset) of each.
fn legend_layout(legend: &[(&'static str, String)]) -> Vec<(usize, f64)> {
    let usable = W - LEFT - RIGHT;
    let (mut row, mut x) = (0, 0.0);
    legend
        .iter()
        .map(|(_, label)| {
            let width = 15.0 + label.chars().count() as f64 * 11.0 * REGULAR_EM + 18.0;
            if x > 0.0 && x + width > usable {
                (row, x) = (row + 1, 0.0);
            }
            let at = (row, x);
            x += width;
            at
        })
        .collect()
}

/// The panel's extra height over [`H`]: its title's lines beyond the first and its legend
/// rows.
fn extra_height(p: &Panel) -> f64 {
    let title_lines = wrap(&p.title, W - LEFT - RIGHT, 13.0, BOLD_EM).len().max(1);
    let legend_rows = legend_layout(&p.legend)
        .last()
        .map_or(0, |&(row, _)| row + 1);
    (title_lines - 1) as f64 * TITLE_LINE
        + if legend_rows > 0 {
            legend_rows as f64 * LEGEND_ROW + 6.0
        } else {
            0.0
        }
}

fn bounds(marks: &[Mark]) -> (f64, f64, f64, f64) {
    let mut b = (
        f64::INFINITY,
        f64::NEG_INFINITY,
        f64::INFINITY,
        f64::NEG_INFINITY,
    );
    let mut take = |x: f64, y: f64| {
        if x.is_finite() && y.is_finite() {
            b = (b.0.min(x), b.1.max(x), b.2.min(y), b.3.max(y));
        }
    };
    for m in marks {
        match m {
            Mark::Line { points, .. } | Mark::Dots { points, .. } => {
                points.iter().for_each(|&(x, y)| take(x, y))
            }
        }
    }
    if !b.0.is_finite() {
        return (0.0, 1.0, 0.0, 1.0);
    }
    let pad = |lo: f64, hi: f64| {
        if hi - lo < 1e-12 {
            (lo - 0.5, hi + 0.5)
        } else {
            (lo, hi)
        }
    };
    let (x0, x1) = pad(b.0, b.1);
    let (y0, y1) = pad(b.2, b.3);
    (x0, x1, y0, y1)
}

/// About five round tick values covering [lo, hi].
fn ticks(lo: f64, hi: f64) -> Vec<f64> {
    let raw = (hi - lo) / 5.0;
    let mag = 10f64.powf(raw.log10().floor());
    let step = [1.0, 2.0, 5.0, 10.0]
        .iter()
        .map(|m| m * mag)
        .find(|s| *s >= raw)
        .unwrap_or(10.0 * mag);
    let mut t = (lo / step).ceil() * step;
    let mut out = vec![];
    while t <= hi + step * 1e-9 && out.len() < 12 {
        out.push(if t.abs() < step * 1e-9 { 0.0 } else { t });
        t += step;
    }
    out
}

fn escape(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
}

fn panel_svg(p: &Panel, y_offset: f64, out: &mut String) {
    let (x0, x1, y0, y1) = bounds(&p.marks);
    let title = wrap(&p.title, W - LEFT - RIGHT, 13.0, BOLD_EM);
    // The plot starts below the title's lines.
    let top = TOP + title.len().saturating_sub(1) as f64 * TITLE_LINE;
    let sx = |x: f64| LEFT + (x - x0) / (x1 - x0) * (W - LEFT - RIGHT);
    let sy = |y: f64| y_offset + top + (1.0 - (y - y0) / (y1 - y0)) * (H - TOP - BOTTOM);
    let _ = writeln!(out, r#"<g font-family="sans-serif" font-size="11">"#);
    for (i, line) in title.iter().enumerate() {
        let _ = writeln!(
            out,
            r#"<text x="{}" y="{}" font-size="13" font-weight="bold">{}</text>"#,
            LEFT,
            y_offset + 18.0 + i as f64 * TITLE_LINE,
            escape(line)
        );
    }
    let (bx0, bx1) = (LEFT, W - RIGHT);
    let (by0, by1) = (y_offset + top, y_offset + top + H - TOP - BOTTOM);
    let _ = writeln!(
        out,
        r##"<rect x="{bx0}" y="{by0}" width="{}" height="{}" fill="none" stroke="#888"/>"##,
        bx1 - bx0,
        by1 - by0
    );
    for t in ticks(x0, x1) {
        let x = sx(t);
        let _ = writeln!(
            out,
            r##"<line x1="{x:.1}" y1="{by1}" x2="{x:.1}" y2="{}" stroke="#888"/><text x="{x:.1}" y="{}" text-anchor="middle">{}</text>"##,
            by1 + 4.0,
            by1 + 16.0,
            fmt_tick(t)
        );
    }
    for t in ticks(y0, y1) {
        let y = sy(t);
        let _ = writeln!(
            out,
            r##"<line x1="{}" y1="{y:.1}" x2="{bx0}" y2="{y:.1}" stroke="#888"/><text x="{}" y="{:.1}" text-anchor="end">{}</text>"##,
            bx0 - 4.0,
            bx0 - 6.0,
            y + 4.0,
            fmt_tick(t)
        );
    }
    let _ = writeln!(
        out,
        r#"<text x="{}" y="{}" text-anchor="middle">{}</text>"#,
        (bx0 + bx1) / 2.0,
        by1 + 32.0,
        escape(&p.x_label)
    );
    let _ = writeln!(
        out,
        r#"<text x="14" y="{:.1}" transform="rotate(-90 14 {:.1})" text-anchor="middle">{}</text>"#,
        (by0 + by1) / 2.0,
        (by0 + by1) / 2.0,
        escape(&p.y_label)
    );
    for m in &p.marks {
        match m {
            Mark::Line {
                points,
                color,
                opacity,
                width,
            } => {
                let pts: Vec<String> = points
                    .iter()
                    .filter(|(x, y)| x.is_finite() && y.is_finite())
                    .map(|&(x, y)| format!("{:.1},{:.1}", sx(x), sy(y).clamp(by0 - 2.0, by1 + 2.0)))
                    .collect();
                let _ = writeln!(
                    out,
                    r#"<polyline fill="none" stroke="{color}" stroke-opacity="{opacity}" stroke-width="{width}" points="{}"/>"#,
                    pts.join(" ")
                );
            }
            Mark::Dots {
                points,
                color,
                radius,
            } => {
                for &(x, y) in points
                    .iter()
                    .filter(|(x, y)| x.is_finite() && y.is_finite())
                {
                    let _ = writeln!(
                        out,
                        r#"<circle cx="{:.1}" cy="{:.1}" r="{radius}" fill="{color}"/>"#,
                        sx(x),
                        sy(y)
                    );
                }
            }
        }
    }
    // Below the x axis's label, never over the data.
    for ((color, label), (row, x)) in p.legend.iter().zip(legend_layout(&p.legend)) {
        let y = by1 + BOTTOM + 10.0 + LEGEND_ROW * row as f64;
        let _ = writeln!(
            out,
            r#"<rect x="{:.1}" y="{}" width="10" height="10" fill="{color}"/><text x="{:.1}" y="{}">{}</text>"#,
            bx0 + x,
            y - 9.0,
            bx0 + x + 15.0,
            y,
            escape(label)
        );
    }
    let _ = writeln!(out, "</g>");
}

fn fmt_tick(t: f64) -> String {
    if t.abs() >= 1e4 || (t != 0.0 && t.abs() < 1e-3) {
        format!("{t:.1e}")
    } else {
        let s = format!("{t:.3}");
        s.trim_end_matches('0').trim_end_matches('.').to_string()
    }
}

/// Panels stacked vertically in one SVG document.
pub(crate) fn render(panels: &[Panel]) -> String {
    let mut out = String::new();
    let heights: Vec<f64> = panels.iter().map(|p| H + extra_height(p)).collect();
    let height = heights.iter().sum::<f64>().max(H);
    let _ = writeln!(
        out,
        r#"<svg xmlns="http://www.w3.org/2000/svg" width="{W}" height="{height}" viewBox="0 0 {W} {height}">"#
    );
    let _ = writeln!(out, r#"<rect width="100%" height="100%" fill="white"/>"#);
    let mut offset = 0.0;
    for (p, h) in panels.iter().zip(&heights) {
        panel_svg(p, offset, &mut out);
        offset += h;
    }
    out.push_str("</svg>\n");
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ticks_are_round_and_cover_the_range() {
        assert_eq!(
            ticks(0.0, 1.0),
            vec![0.0, 0.2, 0.4, 0.6000000000000001, 0.8, 1.0]
        );
        let t = ticks(-3.2, 17.0);
        assert!(t.first().unwrap() >= &-3.2 && t.last().unwrap() <= &17.0 && t.len() >= 4);
    }

    #[test]
    fn long_titles_wrap_and_legends_go_below_the_plot() {
        let title = "Mean reward per epoch (mean over seeds; thick: 5-epoch running mean; lines: MAR_opt, MAR_ran)";
        let lines = wrap(title, W - LEFT - RIGHT, 13.0, BOLD_EM);
        assert_eq!(lines.join(" "), title);
        assert!(lines.len() == 2, "{lines:?}");
        for line in &lines {
            assert!(line.chars().count() as f64 * 13.0 * BOLD_EM <= W - LEFT - RIGHT);
        }
        let legend: Vec<(&'static str, String)> = (0..5)
            .map(|i| ("red", format!("acrobot_sincos darnn_det rs:100 #{i}")))
            .collect();
        let layout = legend_layout(&legend);
        // Two entries of ~215 px a row in the 560 px under the plot: rows 0, 0, 1, 1, 2.
        assert_eq!(
            layout.iter().map(|l| l.0).collect::<Vec<_>>(),
            [0, 0, 1, 1, 2]
        );
        let p = Panel {
            title: title.into(),
            legend,
            ..Default::default()
        };
        let extra = extra_height(&p);
        assert_eq!(extra, TITLE_LINE + 3.0 * LEGEND_ROW + 6.0);
        let svg = render(&[p]);
        assert!(svg.contains(&format!("height=\"{}\"", H + extra)), "{svg}");
    }

    #[test]
    fn a_chart_is_an_svg_with_its_marks() {
        let p = Panel {
            title: "a < b".into(),
            marks: vec![Mark::Line {
                points: vec![(0.0, 0.0), (1.0, 2.0), (2.0, f64::NAN)],
                color: "red",
                opacity: 1.0,
                width: 1.5,
            }],
            ..Default::default()
        };
        let svg = render(&[p.clone(), p]);
        assert!(svg.starts_with("<svg") && svg.trim_end().ends_with("</svg>"));
        assert_eq!(svg.matches("<polyline").count(), 2);
        assert!(svg.contains("a &lt; b"));
        assert!(!svg.contains("NaN"));
    }
}
