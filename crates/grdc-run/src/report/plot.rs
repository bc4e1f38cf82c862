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

const PALETTE: [(u8, u8, u8); 10] = [
    (31, 119, 180),
    (255, 127, 14),
    (44, 160, 44),
    (214, 39, 40),
    (148, 103, 189),
    (140, 86, 75),
    (227, 119, 194),
    (127, 127, 127),
    (188, 189, 34),
    (23, 190, 207),
];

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

/// A curve's legend entry: the method and how many seeds its mean is over.
fn legend_label(algo: &str, seeds: usize) -> String {
    let plural = if seeds == 1 { "" } else { "s" };
    format!("{} ({seeds} seed{plural})", display_algo(algo))
}

fn ranges(curves: &[Curve]) -> (std::ops::Range<f64>, std::ops::Range<f64>) {
    let xs = curves.iter().flat_map(|c| c.steps.iter().map(|&s| s as f64));
    let (x0, x1) = xs.fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| (a.min(v), b.max(v)));
    let ys = curves
        .iter()
        .flat_map(|c| c.lo.iter().chain(&c.hi).chain(&c.mean).copied())
        .filter(|v| v.is_finite());
    let (y0, y1) = ys.fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| (a.min(v), b.max(v)));
    let (x0, x1) =
        if x0.is_finite() { (x0, if x1 > x0 { x1 } else { x0 + 1.0 }) } else { (0.0, 1.0) };
    let (y0, y1) = if y0.is_finite() {
        let pad = ((y1 - y0) * 0.05).max(1e-3);
        (y0 - pad, y1 + pad)
    } else {
        (0.0, 1.0)
    };
    (x0..x1, y0..y1)
}

fn draw<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    title: &str,
    y_label: &str,
    curves: &[Curve],
) -> Result<(), DrawingAreaErrorKind<DB::ErrorType>> {
    root.fill(&WHITE)?;
    let (xr, yr) = ranges(curves);
    let mut chart = ChartBuilder::on(root)
        .caption(title, ("sans-serif", 24))
        .margin(16)
        .x_label_area_size(48)
        .y_label_area_size(72)
        .build_cartesian_2d(xr, yr)?;
    chart
        .configure_mesh()
        .x_desc("env steps")
        .y_desc(y_label)
        .x_label_formatter(&|x| human_steps(*x))
        .label_style(("sans-serif", 15))
        .axis_desc_style(("sans-serif", 17))
        .light_line_style(RGBColor(238, 238, 238))
        .max_light_lines(2)
        .draw()?;
    for (i, c) in curves.iter().enumerate() {
        let (r, g, b) = PALETTE[i % PALETTE.len()];
        let color = RGBColor(r, g, b);
        let xs: Vec<f64> = c.steps.iter().map(|&s| s as f64).collect();
        let mut band: Vec<(f64, f64)> = xs.iter().copied().zip(c.hi.iter().copied()).collect();
        band.extend(xs.iter().copied().zip(c.lo.iter().copied()).rev());
        chart.draw_series(std::iter::once(Polygon::new(band, color.mix(0.18).filled())))?;
        let label = legend_label(&c.algo, c.seeds);
        let line: Vec<(f64, f64)> = xs.iter().copied().zip(c.mean.iter().copied()).collect();
        chart
            .draw_series(LineSeries::new(line.clone(), color.stroke_width(2)))?
            .label(label)
            .legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 22, y)], color.stroke_width(3))
            });
        if line.len() == 1 {
            chart.draw_series(line.iter().map(|&p| Circle::new(p, 4, color.filled())))?;
        }
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(RGBColor(160, 160, 160))
        .label_font(("sans-serif", 15))
        .position(SeriesLabelPosition::LowerRight)
        .draw()?;
    root.present()
}

/// Write the curves of one task as SVG.
pub fn write_svg(
    path: &Path,
    title: &str,
    y_label: &str,
    curves: &[Curve],
) -> Result<(), ReportError> {
    save_svg(path, SIZE, |root| Ok(draw(root, title, y_label, curves)?))
        .map_err(|e| ReportError::Plot { path: path.to_path_buf(), message: e.to_string() })
}

/// Write the curves of one task as PNG.
pub fn write_png(
    path: &Path,
    title: &str,
    y_label: &str,
    curves: &[Curve],
) -> Result<(), ReportError> {
    save_png(path, SIZE, |root| Ok(draw(root, title, y_label, curves)?))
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

    #[test]
    fn step_labels() {
        assert_eq!(human_steps(1_500_000.0), "1.5M");
        assert_eq!(human_steps(250_000.0), "250k");
        assert_eq!(human_steps(800.0), "800");
        assert_eq!(human_steps(2_000_000.0), "2M");
    }
}
