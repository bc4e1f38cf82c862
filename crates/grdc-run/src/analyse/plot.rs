//! Figures of `grdc analyse` (SVG or PNG by the file extension) with `plotters` and the
//! embedded DejaVu Sans font.

use std::path::Path;

use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};

use super::{AnalyseError, Pca, PcaFit, RoleActions, RoleMatrix};
use crate::report::plot::{save_png, save_svg};

const PALETTE: [(u8, u8, u8); 12] = [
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
    (0, 0, 117),
    (128, 128, 0),
];

fn role_colour(role: u32) -> RGBColor {
    let (r, g, b) = PALETTE[role as usize % PALETTE.len()];
    RGBColor(r, g, b)
}

type DrawResult = Result<(), Box<dyn std::error::Error>>;

/// Draw with `f` onto an SVG (`.svg`) or PNG (anything else) file of `size`.
fn render(
    path: &Path,
    size: (u32, u32),
    f: impl Fn(&DrawingArea<SVGBackend, Shift>) -> DrawResult,
    g: impl Fn(&DrawingArea<BitMapBackend, Shift>) -> DrawResult,
) -> Result<(), AnalyseError> {
    let err = |e: Box<dyn std::error::Error>| AnalyseError::Plot {
        path: path.to_path_buf(),
        message: e.to_string(),
    };
    if path.extension().is_some_and(|e| e == "svg") {
        save_svg(path, size, f).map_err(err)
    } else {
        save_png(path, size, g).map_err(err)
    }
}

fn heatmap<DB: DrawingBackend>(root: &DrawingArea<DB, Shift>, m: &RoleMatrix) -> DrawResult
where
    DB::ErrorType: 'static,
{
    root.fill(&WHITE)?;
    let title = format!("Roles per agent and step (episode {}, env {})", m.episode, m.env);
    let mut chart = ChartBuilder::on(root)
        .caption(title, ("sans-serif", 20))
        .margin(12)
        .x_label_area_size(36)
        .y_label_area_size(56)
        .build_cartesian_2d(0usize..m.steps.max(1), 0usize..m.n_agents.max(1))?;
    chart
        .configure_mesh()
        .disable_mesh()
        .x_desc("step")
        .y_desc("agent")
        .label_style(("sans-serif", 14))
        .draw()?;
    chart.draw_series((0..m.n_agents).flat_map(|i| {
        (0..m.steps).map(move |t| {
            let colour = match m.roles[i * m.steps + t] {
                Some(r) => role_colour(r).filled(),
                None => RGBColor(235, 235, 235).filled(),
            };
            Rectangle::new([(t, i), (t + 1, i + 1)], colour)
        })
    }))?;
    let mut roles: Vec<u32> = m.roles.iter().flatten().copied().collect();
    roles.sort_unstable();
    roles.dedup();
    for r in roles {
        chart
            .draw_series(std::iter::empty::<Rectangle<(usize, usize)>>())?
            .label(format!("role {r}"))
            .legend(move |(x, y)| {
                Rectangle::new([(x, y - 5), (x + 10, y + 5)], role_colour(r).filled())
            });
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .label_font(("sans-serif", 13))
        .position(SeriesLabelPosition::UpperRight)
        .draw()?;
    Ok(())
}

/// Agent × step heat map of roles (dead agents light grey).
pub fn write_role_heatmap(path: &Path, m: &RoleMatrix) -> Result<(), AnalyseError> {
    render(path, (960, 420), |r| heatmap(r, m), |r| heatmap(r, m))
}

/// The PCA figure's title: what the marks mean and, when the fit is not on the active
/// prototypes alone, what it is on.
fn pca_title(fit: PcaFit) -> String {
    match fit.note() {
        None => "Prototype PCA (filled: active, cross: pruned)".into(),
        Some(note) => format!("Prototype PCA, {note} (filled: active, cross: pruned)"),
    }
}

/// The note drawn instead of panels when the fitted prototypes have no variance.
const NO_VARIANCE: &str = "no projection: the fitted prototypes have no variance";

fn pca_panels<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    p: &Pca,
    active: &[bool],
    fit: PcaFit,
) -> DrawResult
where
    DB::ErrorType: 'static,
{
    root.fill(&WHITE)?;
    let root = root.titled(&pca_title(fit), ("sans-serif", 20))?;
    if p.variance.iter().all(|&v| v <= 0.0) {
        let (w, h) = root.dim_in_pixel();
        let at = (w as i32 / 2, h as i32 / 2);
        let style = TextStyle::from(("sans-serif", 18).into_font())
            .pos(Pos::new(HPos::Center, VPos::Center));
        root.draw(&Text::new(NO_VARIANCE, at, style))?;
        return Ok(());
    }
    let c = p.components;
    let pairs: Vec<(usize, usize)> = match c {
        0 | 1 => vec![(0, 0)],
        2 => vec![(0, 1)],
        _ => vec![(0, 1), (0, 2), (1, 2)],
    };
    let panels = root.split_evenly((1, pairs.len()));
    let k = active.len();
    let score = |i: usize, j: usize| if j < c { p.scores[i * c + j] } else { 0.0 };
    for (area, &(a, b)) in panels.iter().zip(&pairs) {
        let span = |j: usize| {
            let (lo, hi) = (0..k)
                .map(|i| score(i, j))
                .fold((f64::MAX, f64::MIN), |(l, h), v| (l.min(v), h.max(v)));
            let pad = ((hi - lo) * 0.1).max(1e-3);
            (lo - pad)..(hi + pad)
        };
        let mut chart = ChartBuilder::on(area)
            .margin(10)
            .x_label_area_size(30)
            .y_label_area_size(44)
            .build_cartesian_2d(span(a), span(b))?;
        chart
            .configure_mesh()
            .x_desc(axis_label(p, a))
            .y_desc(axis_label(p, b))
            .label_style(("sans-serif", 12))
            .draw()?;
        for (i, &is_active) in active.iter().enumerate() {
            let pt = (score(i, a), score(i, b));
            let colour = role_colour(i as u32);
            if is_active {
                chart.draw_series(std::iter::once(Circle::new(pt, 6, colour.filled())))?;
            } else {
                chart.draw_series(std::iter::once(Cross::new(pt, 5, colour.stroke_width(2))))?;
            }
            chart.draw_series(std::iter::once(Text::new(
                format!("{i}"),
                pt,
                ("sans-serif", 12).into_font(),
            )))?;
        }
    }
    Ok(())
}

/// `PC<j+1> (<share> %)`: the share of the fitted prototypes' variance the axis explains.
fn axis_label(p: &Pca, j: usize) -> String {
    let share =
        p.variance.get(j).map_or(0.0, |v| 100.0 * v / p.total_variance.max(f64::MIN_POSITIVE));
    format!("PC{} ({share:.1} %)", j + 1)
}

/// Scatter panels of the prototype scores (PC1–PC2, PC1–PC3, PC2–PC3) of a PCA fitted as
/// `fit` says (the title names a fit on all prototypes); a note instead of the panels when
/// the fitted prototypes have no variance.
pub fn write_pca(path: &Path, p: &Pca, active: &[bool], fit: PcaFit) -> Result<(), AnalyseError> {
    render(path, (1200, 420), |r| pca_panels(r, p, active, fit), |r| pca_panels(r, p, active, fit))
}

fn histograms<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    ra: &RoleActions,
    labels: &[String],
) -> DrawResult
where
    DB::ErrorType: 'static,
{
    root.fill(&WHITE)?;
    let root = root.titled("Action distribution per role", ("sans-serif", 20))?;
    let panels = root.split_evenly((ra.roles.len().max(1), 1));
    for ((area, &role), counts) in panels.iter().zip(&ra.roles).zip(&ra.counts) {
        let total = counts.iter().sum::<u64>().max(1) as f64;
        let mut chart = ChartBuilder::on(area)
            .margin(8)
            .caption(format!("role {role} ({total} agent-steps)"), ("sans-serif", 14))
            .x_label_area_size(28)
            .y_label_area_size(44)
            // A segmented `0..m` has `m + 1` segments: `0..n - 1` gives one per action.
            .build_cartesian_2d(
                (0..ra.n_actions.saturating_sub(1)).into_segmented(),
                0.0..1.0f64,
            )?;
        chart
            .configure_mesh()
            .disable_x_mesh()
            .x_label_formatter(&|v| match v {
                SegmentValue::CenterOf(a) => labels.get(*a).cloned().unwrap_or_default(),
                _ => String::new(),
            })
            .label_style(("sans-serif", 11))
            .draw()?;
        chart.draw_series(counts.iter().enumerate().map(|(a, &n)| {
            let top = (SegmentValue::Exact(a + 1), n as f64 / total);
            Rectangle::new([(SegmentValue::Exact(a), 0.0), top], role_colour(role).filled())
        }))?;
    }
    Ok(())
}

/// Action labels: SMAC tasks name `no-op`, `stop`, the four moves and `e<j>` (attack enemy
/// `j`); others `a<k>`.
pub fn action_labels(env: &str, n_actions: usize) -> Vec<String> {
    let smac = grdc_envs::registry::entry(env).is_ok_and(|e| e.family == "smac");
    (0..n_actions)
        .map(|a| match (smac, a) {
            (true, 0) => "no-op".into(),
            (true, 1) => "stop".into(),
            (true, 2..=5) => ["N", "S", "E", "W"][a - 2].into(),
            (true, _) => format!("e{}", a - 6),
            (false, _) => format!("a{a}"),
        })
        .collect()
}

/// One bar chart per role of the fraction of its agent-steps spent on each action.
pub fn write_action_histograms(
    path: &Path,
    ra: &RoleActions,
    env: &str,
) -> Result<(), AnalyseError> {
    let labels = action_labels(env, ra.n_actions);
    let h = 60 + 200 * ra.roles.len().max(1) as u32;
    render(path, (960, h), |r| histograms(r, ra, &labels), |r| histograms(r, ra, &labels))
}
