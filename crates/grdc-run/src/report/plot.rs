//! Learning-curve figures (SVG and PNG) with `plotters`.
//!
//! Text is laid out with the DejaVu Sans font embedded from the `dejavu` crate (through
//! plotters' `ab_glyph` backend), so no system font library is needed.

use std::path::Path;
use std::sync::Once;

use plotters::coord::Shift;
use plotters::prelude::*;

use super::{Curve, ReportError, display_algo};

/// Figure size in pixels.
pub const SIZE: (u32, u32) = (960, 600);

/// A drawing step's error.
pub type DrawError = Box<dyn std::error::Error>;

/// Draw with `draw` into an SVG of `size` and write it to `path` atomically (a crash never
/// leaves a truncated figure).
pub fn save_svg(
    path: &Path,
    size: (u32, u32),
    draw: impl FnOnce(&DrawingArea<SVGBackend, Shift>) -> Result<(), DrawError>,
) -> Result<(), DrawError> {
    register_fonts();
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, size).into_drawing_area();
        draw(&root)?;
        root.present()?;
    }
    crate::atomic::atomic_write(path, svg.as_bytes())?;
    Ok(())
}

/// Draw with `draw` into an RGB bitmap of `size` and write it to `path` as PNG atomically.
pub fn save_png(
    path: &Path,
    size: (u32, u32),
    draw: impl FnOnce(&DrawingArea<BitMapBackend, Shift>) -> Result<(), DrawError>,
) -> Result<(), DrawError> {
    register_fonts();
    let (w, h) = size;
    let mut rgb = vec![0u8; w as usize * h as usize * 3];
    {
        let root = BitMapBackend::with_buffer(&mut rgb, size).into_drawing_area();
        draw(&root)?;
        root.present()?;
    }
    let mut bytes = Vec::new();
    {
        let mut enc = png::Encoder::new(&mut bytes, w, h);
        enc.set_color(png::ColorType::Rgb);
        enc.set_depth(png::BitDepth::Eight);
        enc.write_header()?.write_image_data(&rgb)?;
    }
    crate::atomic::atomic_write(path, &bytes)?;
    Ok(())
}

/// Line colours: the Okabe–Ito palette without its yellow (too faint on white), then olive.
/// They stay apart under simulated deuteranopia, protanopia and tritanopia (a test checks
/// this); with the line patterns of [`DASHES`] they make [`STYLES`] method styles.
pub const PALETTE: [(u8, u8, u8); 8] = [
    (0, 114, 178),
    (213, 94, 0),
    (0, 158, 115),
    (204, 121, 167),
    (230, 159, 0),
    (86, 180, 233),
    (0, 0, 0),
    (153, 153, 51),
];

/// How a method's line is stroked.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Dash {
    /// A solid line.
    Solid,
    /// Dashes of 8 px, 5 px apart.
    Dashed,
    /// Dots: dashes of 2 px, 4 px apart.
    Dotted,
    /// Long dashes of 16 px, 6 px apart.
    LongDash,
}

impl Dash {
    /// The dash and gap lengths in logical pixels; `None` for a solid line.
    pub fn pattern(self) -> Option<(f64, f64)> {
        match self {
            Dash::Solid => None,
            Dash::Dashed => Some((8.0, 5.0)),
            Dash::Dotted => Some((2.0, 4.0)),
            Dash::LongDash => Some((16.0, 6.0)),
        }
    }
}

/// The line patterns, in the order of the style index ([`method_style`]).
pub const DASHES: [Dash; 4] = [Dash::Solid, Dash::Dashed, Dash::Dotted, Dash::LongDash];

/// How many method styles there are: every colour with every line pattern.
pub const STYLES: usize = PALETTE.len() * DASHES.len();

/// How one method is drawn: its colour and line pattern.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct MethodStyle {
    /// Line, band and legend colour.
    pub colour: RGBColor,
    /// Line pattern.
    pub dash: Dash,
}

/// The method style of index `style` (taken modulo [`STYLES`]): colour `style % 8` of
/// [`PALETTE`] with line pattern `style / 8` of [`DASHES`].
pub fn method_style(style: usize) -> MethodStyle {
    let style = style % STYLES;
    let (r, g, b) = PALETTE[style % PALETTE.len()];
    MethodStyle { colour: RGBColor(r, g, b), dash: DASHES[style / PALETTE.len()] }
}

/// Style index of a colour (index into [`PALETTE`]) and line pattern (index into [`DASHES`]).
const fn style_of(colour: usize, dash: usize) -> usize {
    colour + PALETTE.len() * dash
}

/// The fixed style of every method and preset of the toolkit (`configs/algo/`), by
/// normalised name ([`super::paper::normalise_method`]), the same in every report: GRDC
/// vermilion and MAPPO black, both solid; the other methods of the paper's Table 1 solid
/// lines in the other colours; the communication baselines dashed; the GRDC ablations
/// dotted; GRDC's GAE critic and the MAPPO presets in their method's colour, dashed, dotted
/// or long-dashed. No two share a style.
pub const KNOWN_STYLES: [(&str, usize); 25] = [
    ("grdc", style_of(1, 0)),
    ("mappo", style_of(6, 0)),
    ("masia", style_of(0, 0)),
    ("tgcnet", style_of(2, 0)),
    ("t2mac", style_of(3, 0)),
    ("rode", style_of(4, 0)),
    ("srmarl", style_of(5, 0)),
    ("roma", style_of(7, 0)),
    ("g2anet", style_of(0, 1)),
    ("grdcgae", style_of(1, 1)),
    ("dgn", style_of(2, 1)),
    ("tarmac", style_of(3, 1)),
    ("ic3net", style_of(4, 1)),
    ("commnet", style_of(5, 1)),
    ("onpolicympe", style_of(6, 1)),
    ("grdcnograph", style_of(0, 2)),
    ("grdcnocomm", style_of(2, 2)),
    ("grdcnoentropy", style_of(3, 2)),
    ("grdcnodecorrelation", style_of(4, 2)),
    ("grdcnopruning", style_of(5, 2)),
    ("jaxmarlmpe", style_of(6, 2)),
    ("grdcnoregularisers", style_of(7, 2)),
    ("dgnr", style_of(2, 3)),
    ("tarmacgate", style_of(3, 3)),
    ("onpolicysmac", style_of(6, 3)),
];

/// The fixed style of a method of the toolkit ([`KNOWN_STYLES`]), any spelling.
pub fn known_style(method: &str) -> Option<usize> {
    let name = super::paper::normalise_method(method);
    KNOWN_STYLES.iter().find(|(known, _)| *known == name).map(|&(_, style)| style)
}

/// The styles no method of the toolkit has ([`KNOWN_STYLES`]), in index order: the ones
/// names outside the toolkit hash to, so that such a name never looks like a toolkit method.
pub fn unclaimed_styles() -> Vec<usize> {
    (0..STYLES).filter(|s| KNOWN_STYLES.iter().all(|(_, k)| k != s)).collect()
}

/// The style a name outside the toolkit starts from: one of the [`unclaimed_styles`],
/// picked by its 64-bit FNV-1a hash, the same on every machine and in every report.
pub fn hashed_style(method: &str) -> usize {
    let hash = method.bytes().fold(0xcbf2_9ce4_8422_2325_u64, |h, b| {
        (h ^ u64::from(b)).wrapping_mul(0x0000_0100_0000_01b3)
    });
    let free = unclaimed_styles();
    free[(hash % free.len() as u64) as usize]
}

/// The style of each of `methods` (one report's methods, each once): a method of the
/// toolkit its fixed style ([`known_style`]); any other its [`hashed_style`], or, when a
/// method before it in this report has that one, the next unclaimed style no method of
/// the report has, then the style of a toolkit method absent from the report (the same
/// style again only once all [`STYLES`] are taken).
pub fn assign_styles(methods: &[String]) -> Vec<usize> {
    let mut taken: Vec<usize> = methods.iter().filter_map(|m| known_style(m)).collect();
    let unclaimed = unclaimed_styles();
    methods
        .iter()
        .map(|m| {
            known_style(m).unwrap_or_else(|| {
                let start = hashed_style(m);
                let at = unclaimed.iter().position(|&s| s == start).unwrap_or(0);
                let rotated = (0..unclaimed.len()).map(|k| unclaimed[(at + k) % unclaimed.len()]);
                let style = rotated
                    .chain(KNOWN_STYLES.iter().map(|&(_, s)| s))
                    .find(|s| !taken.contains(s))
                    .unwrap_or(start);
                taken.push(style);
                style
            })
        })
        .collect()
}

/// Register the embedded DejaVu Sans (regular and bold) as plotters' `sans-serif`, once.
pub(crate) fn register_fonts() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| {
        // Registration only fails for an invalid font file; the embedded one is valid.
        let _ = plotters::style::register_font(
            "sans-serif",
            FontStyle::Normal,
            dejavu::sans::regular(),
        );
        let _ = plotters::style::register_font("sans-serif", FontStyle::Bold, dejavu::sans::bold());
    });
}

/// `1.5M`, `250k`, `800`.
pub fn human_steps(x: f64) -> String {
    let a = x.abs();
    let trim = |s: String| {
        if s.contains('.') { s.trim_end_matches('0').trim_end_matches('.').to_string() } else { s }
    };
    if a >= 1e6 {
        format!("{}M", trim(format!("{:.2}", x / 1e6)))
    } else if a >= 1e3 {
        format!("{}k", trim(format!("{:.1}", x / 1e3)))
    } else {
        trim(format!("{x:.0}"))
    }
}

/// Most value ticks on the y axis (plotters' default); [`value_tick`] relies on the bound.
const Y_LABELS: usize = 11;

/// A y-axis tick label for `v` on an axis spanning `span`: as many decimals as the tick
/// step needs (the step is at least `span / Y_LABELS` and a 1, 2 or 5 times a power of 10),
/// and never `-0`.
pub fn value_tick(v: f64, span: f64) -> String {
    let step = span / Y_LABELS as f64;
    let decimals =
        if step > 0.0 && step.is_finite() { (-step.log10().floor()).clamp(0.0, 9.0) } else { 2.0 };
    let s = format!("{v:.*}", decimals as usize);
    match s.strip_prefix('-') {
        Some(rest) if rest.chars().all(|c| c == '0' || c == '.') => rest.to_string(),
        _ => s,
    }
}

/// A curve's legend entry: the method and how many seeds its mean is over.
fn legend_label(algo: &str, seeds: usize) -> String {
    let plural = if seeds == 1 { "" } else { "s" };
    format!("{} ({seeds} seed{plural})", display_algo(algo))
}

/// Room left and right of the data on the step axis, as a fraction of its span, so the
/// tick labels at the first and last evaluation are not clipped at the plot's edge.
const X_PAD: f64 = 0.03;

/// Whether a curve's confidence band is drawn: over two seeds or more and two evaluations
/// or more (one seed has no interval, one evaluation no area).
fn has_band(c: &Curve) -> bool {
    c.seeds >= 2 && c.steps.len() >= 2
}

/// The axis ranges of `curves`: every step, mean and drawn band end inside, padded by
/// [`X_PAD`] left and right and by 5 % of the span below and above, the latter kept inside
/// `bounds` (a win rate's 0–100 %). A single evaluation step is shown from 0 to twice the
/// step (a one-step span would tick the same label throughout).
fn ranges(
    curves: &[Curve],
    bounds: Option<(f64, f64)>,
) -> (std::ops::Range<f64>, std::ops::Range<f64>) {
    let xs = curves.iter().flat_map(|c| c.steps.iter().map(|&s| s as f64));
    let (x0, x1) = xs.fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| (a.min(v), b.max(v)));
    fn band(c: &Curve) -> (&[f64], &[f64]) {
        if has_band(c) { (&c.lo, &c.hi) } else { (&[], &[]) }
    }
    let ys = curves
        .iter()
        .flat_map(|c| {
            let (lo, hi) = band(c);
            lo.iter().chain(hi).chain(&c.mean).copied()
        })
        .filter(|v| v.is_finite());
    let (y0, y1) = ys.fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| (a.min(v), b.max(v)));
    let (x0, x1) = match (x0.is_finite(), x1 > x0) {
        (false, _) => (0.0, 1.0),
        (true, true) => (x0, x1),
        (true, false) => (0.0, (2.0 * x0).max(1.0)),
    };
    let x_pad = (x1 - x0) * X_PAD;
    let (y0, y1) = if y0.is_finite() {
        let pad = ((y1 - y0) * 0.05).max(1e-3);
        match bounds {
            // A flat curve at a bound still gets a span: 10 % of the bounds' range.
            Some((lo, hi)) if y1 - y0 < 1e-9 => {
                let span = 0.1 * (hi - lo);
                let top = ((y0 - span / 2.0).max(lo) + span).min(hi);
                ((top - span).max(lo), top)
            }
            Some((lo, hi)) => ((y0 - pad).max(lo), (y1 + pad).min(hi)),
            None => (y0 - pad, y1 + pad),
        }
    } else {
        bounds.unwrap_or((0.0, 1.0))
    };
    (x0 - x_pad..x1 + x_pad, y0..y1)
}

/// The line under the legend entries: what the lines and bands are.
pub const BAND_NOTE: &str = "line: mean over seeds";
/// Second line of the note.
pub const BAND_NOTE_2: &str = "band: 95% Student-t CI";

/// Width in logical pixels of the legend panel right of the plot, from its longest label.
fn legend_width(labels: &[String]) -> u32 {
    let chars = labels
        .iter()
        .map(|l| l.chars().count())
        .chain([BAND_NOTE.len(), BAND_NOTE_2.len()])
        .max()
        .unwrap_or(0);
    // DejaVu Sans at 15 px averages under 8.5 px a character; 44 px for the line sample.
    (chars as u32 * 17 / 2 + 56).clamp(150, 420)
}

fn draw<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    scale: f64,
    title: &str,
    y: YAxis<'_>,
    curves: &[Curve],
) -> Result<(), DrawingAreaErrorKind<DB::ErrorType>> {
    let y_label = y.label;
    let px = |v: f64| (v * scale).round() as i32;
    let font = |size: f64| ("sans-serif", size * scale);
    root.fill(&WHITE)?;
    let labels: Vec<String> = curves.iter().map(|c| legend_label(&c.algo, c.seeds)).collect();
    let (w, _) = root.dim_in_pixel();
    let legend_w = px(f64::from(legend_width(&labels))) as u32;
    let (plot_area, legend_area) = root.split_horizontally(w.saturating_sub(legend_w));
    let (xr, yr) = ranges(curves, y.bounds);
    let y_span = yr.end - yr.start;
    let mut chart = ChartBuilder::on(&plot_area)
        .caption(title, font(24.0))
        .margin(px(16.0) as u32)
        .x_label_area_size(px(48.0) as u32)
        .y_label_area_size(px(72.0) as u32)
        .build_cartesian_2d(xr, yr)?;
    chart
        .configure_mesh()
        .x_desc("env steps")
        .y_desc(y_label)
        .x_label_formatter(&|x| human_steps(*x))
        .y_labels(Y_LABELS)
        .y_label_formatter(&|y| value_tick(*y, y_span))
        .label_style(font(15.0))
        .axis_desc_style(font(17.0))
        .light_line_style(RGBColor(238, 238, 238))
        .max_light_lines(2)
        .draw()?;
    // Every band first, then every line: a band never veils another method's line.
    for c in curves.iter().filter(|c| has_band(c)) {
        let color = method_style(c.style).colour;
        let xs = c.steps.iter().map(|&s| s as f64);
        let mut band: Vec<(f64, f64)> = xs.clone().zip(c.hi.iter().copied()).collect();
        band.extend(xs.zip(c.lo.iter().copied()).rev());
        chart.draw_series(std::iter::once(Polygon::new(band, color.mix(0.15).filled())))?;
    }
    for c in curves {
        let MethodStyle { colour: color, dash } = method_style(c.style);
        let line: Vec<(f64, f64)> =
            c.steps.iter().map(|&s| s as f64).zip(c.mean.iter().copied()).collect();
        let style = color.stroke_width(px(2.0) as u32);
        match dash.pattern() {
            Some((on, off)) => {
                chart.draw_series(DashedLineSeries::new(
                    line.clone(),
                    px(on) as u32,
                    px(off) as u32,
                    style,
                ))?;
            }
            None => {
                chart.draw_series(LineSeries::new(line.clone(), style))?;
            }
        }
        // A mark at every evaluation: where one is missing, the line visibly skips it.
        chart.draw_series(line.iter().map(|&p| Circle::new(p, px(3.0), color.filled())))?;
    }
    draw_legend(&legend_area, scale, curves, &labels)?;
    root.present()
}

/// The legend panel: one entry per curve (a sample of its line and its label), then a note
/// saying what the lines and bands are.
fn draw_legend<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    scale: f64,
    curves: &[Curve],
    labels: &[String],
) -> Result<(), DrawingAreaErrorKind<DB::ErrorType>> {
    let px = |v: f64| (v * scale).round() as i32;
    let text = ("sans-serif", 15.0 * scale).into_font();
    let row = px(22.0);
    let mut y = px(60.0);
    for (c, label) in curves.iter().zip(labels) {
        let MethodStyle { colour, dash } = method_style(c.style);
        let style = colour.stroke_width(px(3.0) as u32);
        let (x0, x1) = (px(4.0), px(40.0));
        match dash.pattern() {
            Some((on, off)) => {
                let (on, off) = (px(on).max(1), px(off).max(1));
                let mut x = x0;
                while x < x1 {
                    area.draw(&PathElement::new(vec![(x, y), ((x + on).min(x1), y)], style))?;
                    x += on + off;
                }
            }
            None => area.draw(&PathElement::new(vec![(x0, y), (x1, y)], style))?,
        }
        area.draw(&Text::new(label.clone(), (px(48.0), y - px(8.0)), text.clone()))?;
        y += row;
    }
    let note = ("sans-serif", 13.0 * scale).into_font().color(&RGBColor(90, 90, 90));
    y += px(8.0);
    let notes: &[&str] =
        if curves.iter().any(has_band) { &[BAND_NOTE, BAND_NOTE_2] } else { &[BAND_NOTE] };
    for &line in notes {
        area.draw(&Text::new(line, (px(4.0), y - px(8.0)), note.clone()))?;
        y += px(18.0);
    }
    Ok(())
}

/// Scale of the PNG over the SVG's logical size: 1920 × 1200 pixels, 6.4 × 4 inches at
/// 300 dpi, for print.
pub const PNG_SCALE: u32 = 2;

/// The value axis of a figure: its label and the bounds of the metric, if it has any (a
/// win rate's 0–100 %).
#[derive(Debug, Clone, Copy)]
pub struct YAxis<'a> {
    /// Axis label.
    pub label: &'a str,
    /// Values the metric cannot leave; the axis stays inside them.
    pub bounds: Option<(f64, f64)>,
}

/// Write the curves of one task as SVG ([`SIZE`], vector).
pub fn write_svg(
    path: &Path,
    title: &str,
    y: YAxis<'_>,
    curves: &[Curve],
) -> Result<(), ReportError> {
    save_svg(path, SIZE, |root| Ok(draw(root, 1.0, title, y, curves)?))
        .map_err(|e| ReportError::Plot { path: path.to_path_buf(), message: e.to_string() })
}

/// Write the curves of one task as PNG, [`PNG_SCALE`] times [`SIZE`].
pub fn write_png(
    path: &Path,
    title: &str,
    y: YAxis<'_>,
    curves: &[Curve],
) -> Result<(), ReportError> {
    let size = (SIZE.0 * PNG_SCALE, SIZE.1 * PNG_SCALE);
    save_png(path, size, |root| Ok(draw(root, f64::from(PNG_SCALE), title, y, curves)?))
        .map_err(|e| ReportError::Plot { path: path.to_path_buf(), message: e.to_string() })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn legend_counts_seeds() {
        assert_eq!(legend_label("grdc", 1), "GRDC (1 seed)");
        assert_eq!(legend_label("mappo", 4), "MAPPO (4 seeds)");
    }

    /// sRGB channel (0–255) to linear light.
    fn linear(c: u8) -> f64 {
        let c = f64::from(c) / 255.0;
        if c <= 0.04045 { c / 12.92 } else { ((c + 0.055) / 1.055).powf(2.4) }
    }

    /// CIELAB (D65) of a linear-light RGB triple.
    fn lab(rgb: [f64; 3]) -> [f64; 3] {
        let m = [[0.4124, 0.3576, 0.1805], [0.2126, 0.7152, 0.0722], [0.0193, 0.1192, 0.9505]];
        let white = [0.9505, 1.0, 1.089];
        let f = |i: usize| {
            let t = (0..3).map(|j| m[i][j] * rgb[j]).sum::<f64>() / white[i];
            if t > 0.008856 { t.cbrt() } else { 7.787 * t + 16.0 / 116.0 }
        };
        let (fx, fy, fz) = (f(0), f(1), f(2));
        [116.0 * fy - 16.0, 500.0 * (fx - fy), 200.0 * (fy - fz)]
    }

    /// Smallest CIELAB distance between two of `palette` as seen through `sim` (Machado et
    /// al. 2009, severity 1, on linear RGB).
    fn closest_pair(palette: &[(u8, u8, u8)], sim: [[f64; 3]; 3]) -> f64 {
        let seen: Vec<[f64; 3]> = palette
            .iter()
            .map(|&(r, g, b)| {
                let c = [linear(r), linear(g), linear(b)];
                lab(std::array::from_fn(|i| {
                    (0..3).map(|j| sim[i][j] * c[j]).sum::<f64>().clamp(0.0, 1.0)
                }))
            })
            .collect();
        let mut best = f64::INFINITY;
        for (i, a) in seen.iter().enumerate() {
            for b in &seen[i + 1..] {
                best = best.min((0..3).map(|k| (a[k] - b[k]).powi(2)).sum::<f64>().sqrt());
            }
        }
        best
    }

    #[test]
    fn method_colours_stay_apart_for_colour_blind_readers() {
        let deuteranopia = [
            [0.367322, 0.860646, -0.227968],
            [0.280085, 0.672501, 0.047413],
            [-0.011820, 0.042940, 0.968881],
        ];
        let protanopia = [
            [0.152286, 1.052583, -0.204868],
            [0.114503, 0.786281, 0.099216],
            [-0.003882, -0.048116, 1.051998],
        ];
        let tritanopia = [
            [1.255528, -0.076749, -0.178779],
            [-0.078411, 0.930809, 0.147602],
            [0.004733, 0.691367, 0.303900],
        ];
        let normal = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
        for (name, sim) in [
            ("normal", normal),
            ("deuteranopia", deuteranopia),
            ("protanopia", protanopia),
            ("tritanopia", tritanopia),
        ] {
            let d = closest_pair(&PALETTE, sim);
            assert!(d > 12.0, "two method colours are {d:.1} apart in CIELAB under {name}");
        }
    }

    #[test]
    fn styles_past_the_palette_change_the_line_pattern() {
        assert_eq!(method_style(0).colour, method_style(PALETTE.len()).colour);
        assert_eq!(method_style(0).dash, Dash::Solid);
        assert_eq!(method_style(PALETTE.len()).dash, Dash::Dashed);
        assert_eq!(method_style(PALETTE.len() - 1).dash, Dash::Solid);
        assert_eq!(method_style(STYLES), method_style(0));
    }

    /// Every method and preset of `configs/algo/` has a fixed style, and no two share one.
    #[test]
    fn every_method_of_the_toolkit_has_a_style_of_its_own() {
        let dir = concat!(env!("CARGO_MANIFEST_DIR"), "/../../configs/algo");
        let presets: Vec<String> = std::fs::read_dir(dir)
            .unwrap()
            .filter_map(|e| e.ok()?.file_name().to_str()?.strip_suffix(".toml").map(String::from))
            .collect();
        assert!(presets.len() >= 20, "{presets:?}");
        for p in &presets {
            assert!(known_style(p).is_some(), "{p} has no fixed colour");
        }
        let mut styles: Vec<usize> = KNOWN_STYLES.iter().map(|&(_, s)| s).collect();
        styles.sort_unstable();
        styles.dedup();
        assert_eq!(styles.len(), KNOWN_STYLES.len(), "two methods share a style");
        assert!(styles.iter().all(|&s| s < STYLES));
        assert_eq!(known_style("SR-MARL"), known_style("srmarl"));
    }

    /// [`hashed_style`] of `grdc_grdc.kappa-0.01`, pinned: a change of the hash or of the
    /// unclaimed styles recolours every report's custom methods.
    const PINNED_STYLE: usize = 15;

    #[test]
    fn a_method_keeps_its_style_whatever_else_the_report_holds() {
        let names = |v: &[&str]| v.iter().map(|s| s.to_string()).collect::<Vec<_>>();
        let alone = assign_styles(&names(&["mappo"]));
        let with = assign_styles(&names(&["grdc", "masia", "mappo"]));
        assert_eq!(alone[0], with[2]);
        assert_eq!(method_style(alone[0]).colour, RGBColor(0, 0, 0));
        // A name of no toolkit method: derived from the name, the same in every report.
        let other = "grdc_grdc.kappa-0.01";
        assert_eq!(hashed_style(other), PINNED_STYLE, "the hash is part of the format");
        let a = assign_styles(&names(&[other]));
        let b = assign_styles(&names(&["mappo", other]));
        assert_eq!(a[0], hashed_style(other));
        assert_eq!(b[1], a[0], "a toolkit method never takes a custom name's style");
    }

    #[test]
    fn names_that_hash_alike_get_different_styles_in_one_report() {
        let all: Vec<String> = (0..2000).map(|i| format!("m{i}")).collect();
        // A name outside the toolkit never takes a toolkit method's style from its hash.
        let unclaimed = unclaimed_styles();
        assert_eq!(unclaimed.len(), STYLES - KNOWN_STYLES.len());
        assert!(all.iter().all(|m| unclaimed.contains(&hashed_style(m))));
        // Two names of one hashed style beside GRDC: three styles.
        let first = &all[0];
        let twin = all[1..].iter().find(|m| hashed_style(m) == hashed_style(first)).unwrap();
        let methods = vec!["grdc".to_string(), first.clone(), twin.clone()];
        let styles = assign_styles(&methods);
        let mut distinct = styles.clone();
        distinct.sort_unstable();
        distinct.dedup();
        assert_eq!(distinct.len(), 3, "{methods:?} → {styles:?}");
        assert_eq!(styles[0], known_style("grdc").unwrap());
        assert!(unclaimed.contains(&styles[1]) && unclaimed.contains(&styles[2]));
        // More methods than styles: every style is used before one repeats.
        let many = assign_styles(&all[..STYLES + 3]);
        let mut d = many[..STYLES].to_vec();
        d.sort_unstable();
        d.dedup();
        assert_eq!(d.len(), STYLES);
    }

    #[test]
    fn the_step_axis_leaves_room_beside_the_first_and_last_evaluation() {
        let c = Curve {
            algo: "grdc".into(),
            steps: vec![100_000, 1_000_000],
            mean: vec![0.0, 1.0],
            lo: vec![0.0, 1.0],
            hi: vec![0.0, 1.0],
            seeds: 1,
            style: 0,
        };
        let (x, _) = ranges(&[c], None);
        assert!(x.start < 100_000.0 - 20_000.0 && x.end > 1_000_000.0 + 20_000.0, "{x:?}");
    }

    fn curve(steps: Vec<u64>, mean: Vec<f64>, seeds: usize) -> Curve {
        let (lo, hi) =
            (mean.iter().map(|m| m - 30.0).collect(), mean.iter().map(|m| m + 30.0).collect());
        Curve { algo: "grdc".into(), steps, mean, lo, hi, seeds, style: 0 }
    }

    /// One evaluation: the step axis runs from 0 to twice the step, and an undrawn band
    /// (one seed, or one step) sets no range.
    #[test]
    fn a_single_evaluation_gets_a_readable_axis() {
        let (x, y) = ranges(&[curve(vec![20_000], vec![-1.0], 2)], None);
        assert!(x.start < 0.0 && x.end > 40_000.0 && x.end < 42_000.0, "{x:?}");
        assert!(y.start > -1.1 && y.end < -0.9, "the band of one step is not drawn: {y:?}");
        let (_, y) = ranges(&[curve(vec![1, 2], vec![-1.0, -0.5], 1)], None);
        assert!(y.start > -1.1 && y.end < -0.4, "one seed has no band: {y:?}");
        let (_, y) = ranges(&[curve(vec![1, 2], vec![-1.0, -0.5], 2)], None);
        assert!(y.start < -30.0 && y.end > 29.0, "two seeds' band counts: {y:?}");
    }

    /// A win rate's axis stays inside 0–100 %, and a flat one at a bound spans 10 points.
    #[test]
    fn a_bounded_metric_stays_inside_its_bounds() {
        let pct = Some((0.0, 100.0));
        let (_, y) = ranges(&[curve(vec![1, 2], vec![0.0, 0.0], 1)], pct);
        assert_eq!((y.start, y.end), (0.0, 10.0));
        let (_, y) = ranges(&[curve(vec![1, 2], vec![100.0, 100.0], 1)], pct);
        assert_eq!((y.start, y.end), (90.0, 100.0));
        let (_, y) = ranges(&[curve(vec![1, 2], vec![10.0, 90.0], 3)], pct);
        assert_eq!((y.start, y.end), (0.0, 100.0), "the band is clipped to the bounds");
    }

    /// The legend names a band only where one is drawn; every evaluation has a mark.
    #[test]
    fn the_legend_names_only_drawn_bands_and_each_evaluation_is_marked() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("c.svg");
        let y = YAxis { label: "mean step reward", bounds: None };
        write_svg(&p, "t", y, &[curve(vec![1, 2, 4], vec![-1.0, -0.8, -0.6], 1)]).unwrap();
        let svg = std::fs::read_to_string(&p).unwrap();
        assert!(svg.contains(BAND_NOTE) && !svg.contains(BAND_NOTE_2), "one seed: no band");
        assert_eq!(svg.matches("<circle").count(), 3, "a mark per evaluation");
        write_svg(&p, "t", y, &[curve(vec![1, 2, 4], vec![-1.0, -0.8, -0.6], 2)]).unwrap();
        assert!(std::fs::read_to_string(&p).unwrap().contains(BAND_NOTE_2));
    }

    #[test]
    fn step_labels() {
        assert_eq!(human_steps(1_500_000.0), "1.5M");
        assert_eq!(human_steps(250_000.0), "250k");
        assert_eq!(human_steps(800.0), "800");
        assert_eq!(human_steps(2_000_000.0), "2M");
    }

    #[test]
    fn value_labels_carry_the_decimals_of_the_step_and_no_negative_zero() {
        // A reward axis from -2.1 to 0.05: steps of 0.2 or more, one decimal.
        assert_eq!(value_tick(-1.8, 2.15), "-1.8");
        assert_eq!(value_tick(-1e-17, 2.15), "0.0");
        // A win-rate axis of 0..100 %: steps of 10 or more, whole numbers.
        assert_eq!(value_tick(40.0, 105.0), "40");
        assert_eq!(value_tick(-0.2, 105.0), "0");
        // A narrow axis: steps of 0.005 need three decimals.
        assert_eq!(value_tick(-1.305, 0.045), "-1.305");
    }
}
