//! Figures of `grdc analyse` (SVG or PNG by the file extension) with `plotters` and the
//! embedded DejaVu Sans font.

use std::path::Path;

use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};

use grdc_envs::mpe::world::ActionMapping;

use super::{AnalyseError, Pca, PcaFit, RoleActions, RoleMatrix};
use crate::report::plot::{save_png, save_svg};

/// The colour of role `role` ([`super::role_rgb`], the palette of every role figure).
fn role_colour(role: u32) -> RGBColor {
    let (r, g, b) = super::role_rgb(role);
    RGBColor(r, g, b)
}

/// The fill of a dead agent in the heat map ([`super::DEAD_RGB`]).
fn dead_colour() -> RGBColor {
    let (r, g, b) = super::DEAD_RGB;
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

/// Width of the heat map's legend panel, right of the plot, pixels.
const HEATMAP_LEGEND_W: u32 = 120;
/// Height of one legend row, pixels.
const LEGEND_ROW: i32 = 20;

/// The label of a tick of the heat map's agent axis: the agent's number at the centre of
/// its row, nothing at a row boundary (a boundary is no agent).
fn agent_tick_label(v: &SegmentValue<usize>) -> String {
    match v {
        SegmentValue::CenterOf(i) => i.to_string(),
        _ => String::new(),
    }
}

/// The heat map's legend: each role present, then `dead` (light grey) when an agent of the
/// episode dies; dead agents have no role and are drawn light grey.
fn heatmap_legend(m: &RoleMatrix) -> Vec<(String, RGBColor)> {
    let mut roles: Vec<u32> = m.roles.iter().flatten().copied().collect();
    roles.sort_unstable();
    roles.dedup();
    let mut entries: Vec<(String, RGBColor)> =
        roles.into_iter().map(|r| (format!("role {r}"), role_colour(r))).collect();
    if m.roles.iter().any(Option::is_none) {
        entries.push(("dead".into(), dead_colour()));
    }
    entries
}

/// The heat map's size: 960 × 420, taller when its legend needs more rows.
fn heatmap_size(m: &RoleMatrix) -> (u32, u32) {
    let rows = heatmap_legend(m).len() as u32;
    (960, 420.max(80 + LEGEND_ROW as u32 * rows))
}

/// A legend of colour swatches, one row each, in `area` (a panel beside the plot).
fn draw_swatch_legend<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    entries: &[(String, RGBColor)],
    top: i32,
) -> DrawResult
where
    DB::ErrorType: 'static,
{
    let font = ("sans-serif", 13).into_font();
    for (k, (label, colour)) in entries.iter().enumerate() {
        let y = top + LEGEND_ROW * k as i32;
        area.draw(&Rectangle::new([(10, y), (22, y + 12)], colour.filled()))?;
        area.draw(&Rectangle::new([(10, y), (22, y + 12)], RGBColor(150, 150, 150)))?;
        let style = TextStyle::from(font.clone()).pos(Pos::new(HPos::Left, VPos::Center));
        area.draw(&Text::new(label.clone(), (28, y + 6), style))?;
    }
    Ok(())
}

fn heatmap<DB: DrawingBackend>(root: &DrawingArea<DB, Shift>, m: &RoleMatrix) -> DrawResult
where
    DB::ErrorType: 'static,
{
    root.fill(&WHITE)?;
    let title = format!("Roles per agent and step (episode {}, env {})", m.episode, m.env);
    let root = root.titled(&title, ("sans-serif", 20))?;
    let (w, _) = root.dim_in_pixel();
    let (plot, side) = root.split_horizontally(w.saturating_sub(HEATMAP_LEGEND_W));
    let n = m.n_agents.max(1);
    let mut chart = ChartBuilder::on(&plot)
        .margin(12)
        .x_label_area_size(36)
        .y_label_area_size(56)
        // A segmented `0..n - 1` has one segment per agent, its tick at the centre.
        .build_cartesian_2d(0usize..m.steps.max(1), (0..n - 1).into_segmented())?;
    chart
        .configure_mesh()
        .disable_mesh()
        .x_desc("step")
        .y_desc("agent")
        .y_labels(n)
        .y_label_formatter(&agent_tick_label)
        .label_style(("sans-serif", 14))
        .draw()?;
    chart.draw_series((0..m.n_agents).flat_map(|i| {
        (0..m.steps).map(move |t| {
            let colour = match m.roles[i * m.steps + t] {
                Some(r) => role_colour(r).filled(),
                None => dead_colour().filled(),
            };
            let (lo, hi) = (SegmentValue::Exact(i), SegmentValue::Exact(i + 1));
            Rectangle::new([(t, lo), (t + 1, hi)], colour)
        })
    }))?;
    draw_swatch_legend(&side, &heatmap_legend(m), 14)
}

/// Agent × step heat map of roles (dead agents light grey), one centred tick per agent,
/// the legend (roles present, and `dead` when an agent dies) in a panel right of the plot.
pub fn write_role_heatmap(path: &Path, m: &RoleMatrix) -> Result<(), AnalyseError> {
    render(path, heatmap_size(m), |r| heatmap(r, m), |r| heatmap(r, m))
}

/// The PCA figure's title: what the marks mean and, when the fit is not on the active
/// prototypes alone, what it is on; a warning when the drawn axes explain near-equal shares.
fn pca_title(fit: PcaFit, p: &Pca) -> String {
    let mut title = match fit.note() {
        None => "Prototype PCA (filled: active, cross: pruned)".to_string(),
        Some(note) => format!("Prototype PCA, {note} (filled: active, cross: pruned)"),
    };
    if near_equal_shares(p) {
        title.push_str(" · near-equal variance: the axis directions are arbitrary");
    }
    title
}

/// Components with variance, at most three: the axes a figure can draw.
fn drawn_components(p: &Pca) -> usize {
    p.variance.iter().take(3).filter(|&&v| v > 0.0).count()
}

/// Whether two neighbouring drawn components explain shares within 5 % of each other:
/// then any rotation of their plane is as good as the axes drawn (orthogonal prototypes of
/// equal norm, e.g. the initialisation, give every direction the same variance).
fn near_equal_shares(p: &Pca) -> bool {
    let r = drawn_components(p);
    (1..r).any(|j| p.variance[j] >= 0.95 * p.variance[j - 1])
}

/// The panels: score pairs `(x, y)`; `y = None` is a strip of one component against the
/// prototype index.
fn pca_pairs(p: &Pca) -> Vec<(usize, Option<usize>)> {
    match drawn_components(p) {
        0 | 1 => vec![(0, None)],
        2 => vec![(0, Some(1))],
        _ => vec![(0, Some(1)), (0, Some(2)), (1, Some(2))],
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
    let root = root.titled(&pca_title(fit, p), ("sans-serif", 20))?;
    if p.variance.iter().all(|&v| v <= 0.0) {
        let (w, h) = root.dim_in_pixel();
        let at = (w as i32 / 2, h as i32 / 2);
        let style = TextStyle::from(("sans-serif", 18).into_font())
            .pos(Pos::new(HPos::Center, VPos::Center));
        root.draw(&Text::new(NO_VARIANCE, at, style))?;
        return Ok(());
    }
    let c = p.components;
    let pairs = pca_pairs(p);
    let panels = root.split_evenly((1, pairs.len()));
    let k = active.len();
    let score = |i: usize, j: usize| if j < c { p.scores[i * c + j] } else { 0.0 };
    let span = |j: usize| {
        let (lo, hi) = (0..k)
            .map(|i| score(i, j))
            .fold((f64::MAX, f64::MIN), |(l, h), v| (l.min(v), h.max(v)));
        let pad = ((hi - lo) * 0.1).max(1e-3);
        (lo - pad)..(hi + pad)
    };
    for (area, &(a, b)) in panels.iter().zip(&pairs) {
        let y_span = b.map_or(-0.5..k as f64 - 0.5, span);
        let y_width = y_span.end - y_span.start;
        let mut chart = ChartBuilder::on(area)
            .margin(10)
            .x_label_area_size(40)
            .y_label_area_size(56)
            .build_cartesian_2d(span(a), y_span)?;
        let y_desc = b.map_or_else(|| "prototype".to_string(), |b| axis_label(p, b));
        // The strip's y axis counts prototypes: whole numbers only.
        let y_tick = |v: &f64| match b {
            None if (v - v.round()).abs() > 1e-9 || *v < 0.0 => String::new(),
            None => format!("{}", v.round()),
            Some(_) => crate::report::plot::value_tick(*v, y_width),
        };
        chart
            .configure_mesh()
            .x_desc(axis_label(p, a))
            .y_desc(y_desc)
            .y_label_formatter(&y_tick)
            .y_labels(if b.is_none() { k + 1 } else { 10 })
            .x_labels(6)
            .label_style(("sans-serif", 13))
            .axis_desc_style(("sans-serif", 15))
            .draw()?;
        for (i, &is_active) in active.iter().enumerate() {
            let pt = (score(i, a), b.map_or(i as f64, |b| score(i, b)));
            let colour = role_colour(i as u32);
            // The number beside its mark, not on it.
            let label = Text::new(format!("{i}"), (8, -16), ("sans-serif", 13).into_font());
            if is_active {
                let mark = EmptyElement::at(pt) + Circle::new((0, 0), 6, colour.filled()) + label;
                chart.draw_series(std::iter::once(mark))?;
            } else {
                let cross = Cross::new((0, 0), 5, colour.stroke_width(2));
                chart.draw_series(std::iter::once(EmptyElement::at(pt) + cross + label))?;
            }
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
/// `fit` says (the title names a fit on all prototypes): the pairs of the components with
/// variance only (one panel for two, PC1 against the prototype index for one); a note
/// instead of the panels when the fitted prototypes have no variance.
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
            .y_label_area_size(60)
            // A segmented `0..m` has `m + 1` segments: `0..n - 1` gives one per action.
            .build_cartesian_2d(
                (0..ra.n_actions.saturating_sub(1)).into_segmented(),
                0.0..1.0f64,
            )?;
        chart
            .configure_mesh()
            .disable_x_mesh()
            .y_desc(ACTIONS_Y_DESC)
            .x_label_formatter(&|v| match v {
                SegmentValue::CenterOf(a) => labels.get(*a).cloned().unwrap_or_default(),
                _ => String::new(),
            })
            .label_style(("sans-serif", 11))
            .draw()?;
        chart.draw_series(counts.iter().enumerate().map(|(a, &n)| {
            let top = (SegmentValue::Exact(a + 1), n as f64 / total);
            let mut bar =
                Rectangle::new([(SegmentValue::Exact(a), 0.0), top], role_colour(role).filled());
            // A gap between neighbouring actions' bars.
            bar.set_margin(0, 0, 3, 3);
            bar
        }))?;
    }
    Ok(())
}

/// The y axis of the per-role action bars: each bar is the count of an action over the
/// role's living agent-steps.
const ACTIONS_Y_DESC: &str = "fraction of agent-steps";

/// The name of a particle move of unit direction `d` (the env's x right, y up, as the
/// replay draws it).
fn direction_name([x, y]: [f64; 2]) -> &'static str {
    if x < 0.0 {
        "left"
    } else if x > 0.0 {
        "right"
    } else if y < 0.0 {
        "down"
    } else if y > 0.0 {
        "up"
    } else {
        "no-op"
    }
}

/// The action mapping of particle env `env` with parameter overrides `params` (the
/// resolved `action_mapping`; tasks without one use the MPE2 mapping).
fn particle_action_mapping(env: &str, params: &toml::Table) -> ActionMapping {
    grdc_envs::registry::entry(env)
        .ok()
        .and_then(|e| (e.params)(params).ok())
        .and_then(|t| t.get("action_mapping").cloned())
        .and_then(|v| v.try_into().ok())
        .unwrap_or_default()
}

/// Action labels of env `env` with parameter overrides `params`: SMAC tasks name `no-op`,
/// `stop`, the four moves `N`, `S`, `E`, `W` and `e<j>` (attack enemy `j`); particle tasks
/// name their moves `no-op`, `left`, `right`, `down`, `up` in the order of the env's action
/// mapping (MPE2: 0 no-op, 1 −x, 2 +x, 3 −y, 4 +y; `action_mapping = "openai"`: 1 +x, 2 −x,
/// 3 +y, 4 −y); other envs `a<k>`.
pub fn action_labels(env: &str, params: &toml::Table, n_actions: usize) -> Vec<String> {
    let family = grdc_envs::registry::entry(env).map(|e| e.family).unwrap_or_default();
    let mapping = particle_action_mapping(env, params);
    (0..n_actions)
        .map(|a| match (family, a) {
            ("smac", 0) => "no-op".into(),
            ("smac", 1) => "stop".into(),
            ("smac", 2..=5) => ["N", "S", "E", "W"][a - 2].into(),
            ("smac", _) => format!("e{}", a - 6),
            ("mpe", 0..N_MOVES) => direction_name(mapping.direction(a as u32)).into(),
            _ => format!("a{a}"),
        })
        .collect()
}

/// The discrete actions of a particle agent.
const N_MOVES: usize = grdc_envs::mpe::world::N_ACTIONS;

/// One bar chart per role of the fraction of its agent-steps spent on each action, the
/// actions named by [`action_labels`] of `env` with parameter overrides `params`.
pub fn write_action_histograms(
    path: &Path,
    ra: &RoleActions,
    env: &str,
    params: &toml::Table,
) -> Result<(), AnalyseError> {
    let labels = action_labels(env, params, ra.n_actions);
    let h = 60 + 200 * ra.roles.len().max(1) as u32;
    render(path, (960, h), |r| histograms(r, ra, &labels), |r| histograms(r, ra, &labels))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The value of attribute `name` of an SVG tag's text `tag`.
    fn attr<'a>(tag: &'a str, name: &str) -> Option<&'a str> {
        let key = format!(" {name}=\"");
        let rest = &tag[tag.find(&key)? + key.len()..];
        Some(&rest[..rest.find('"')?])
    }

    /// `(attributes, text)` of every `<text>` element of `svg`.
    fn texts(svg: &str) -> Vec<(&str, &str)> {
        svg.split("<text")
            .skip(1)
            .filter_map(|t| {
                let (tag, rest) = t.split_once('>')?;
                Some((tag, rest.split("</text>").next()?.trim()))
            })
            .collect()
    }

    /// The attributes of every `<rect>` of `svg`.
    fn rects(svg: &str) -> Vec<&str> {
        svg.split("<rect").skip(1).filter_map(|t| t.split('>').next()).collect()
    }

    fn num(tag: &str, name: &str) -> f64 {
        attr(tag, name).and_then(|v| v.parse().ok()).unwrap_or_else(|| panic!("{name} of {tag}"))
    }

    /// Three agents over four steps, agent 2 dead from step 2.
    fn matrix() -> RoleMatrix {
        let roles = vec![
            Some(0),
            Some(0),
            Some(1),
            Some(1),
            Some(2),
            Some(2),
            Some(2),
            Some(7),
            Some(1),
            Some(1),
            None,
            None,
        ];
        RoleMatrix { episode: 0, env: 0, n_agents: 3, steps: 4, roles }
    }

    fn heatmap_svg(m: &RoleMatrix) -> String {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("h.svg");
        write_role_heatmap(&p, m).unwrap();
        std::fs::read_to_string(p).unwrap()
    }

    /// A 3-agent map is labelled 0, 1, 2 at the centres of its rows, not 0–3 at their
    /// boundaries.
    #[test]
    fn the_heat_map_ticks_each_agent_once_at_its_row_centre() {
        assert_eq!(agent_tick_label(&SegmentValue::CenterOf(2)), "2");
        assert_eq!(agent_tick_label(&SegmentValue::Exact(2)), "");
        let svg = heatmap_svg(&matrix());
        // The agent axis' labels are the right-aligned ones.
        let ticks: Vec<(&str, f64)> = texts(&svg)
            .into_iter()
            .filter(|(tag, _)| attr(tag, "text-anchor") == Some("end"))
            .map(|(tag, text)| (text, num(tag, "y")))
            .collect();
        let mut labels: Vec<&str> = ticks.iter().map(|t| t.0).collect();
        labels.sort_unstable();
        assert_eq!(labels, ["0", "1", "2"], "{ticks:?}");
        // Each tick is at the middle of its agent's cells.
        for (label, y) in &ticks {
            let i: usize = label.parse().unwrap();
            let row: Vec<(f64, f64)> = rects(&svg)
                .into_iter()
                .filter(|r| num(r, "height") < 200.0 && num(r, "height") > 30.0)
                .map(|r| (num(r, "y"), num(r, "y") + num(r, "height")))
                .collect();
            assert!(
                row.iter().any(|&(top, bottom)| (y - (top + bottom) / 2.0).abs() <= 2.0),
                "agent {i}'s tick at {y} is at no row's centre: {row:?}"
            );
        }
    }

    /// The legend is in a panel right of the cells, and names the grey of dead agents.
    #[test]
    fn the_heat_map_legend_lies_beside_the_plot_and_names_dead_agents() {
        let svg = heatmap_svg(&matrix());
        let cells_right = rects(&svg)
            .into_iter()
            .filter(|r| num(r, "height") > 30.0 && num(r, "width") < 900.0)
            .map(|r| num(r, "x") + num(r, "width"))
            .fold(0.0, f64::max);
        let all = texts(&svg);
        for want in ["role 0", "role 1", "role 2", "role 7", "dead"] {
            let (tag, _) = all.iter().find(|(_, t)| *t == want).unwrap_or_else(|| panic!("{want}"));
            assert!(
                num(tag, "x") > cells_right,
                "{want} at {} over the cells (to {cells_right})",
                num(tag, "x")
            );
        }
        let mut alive = matrix();
        alive.roles[10..].fill(Some(1));
        assert!(!texts(&heatmap_svg(&alive)).iter().any(|(_, t)| *t == "dead"));
    }

    #[test]
    fn particle_actions_are_named_in_the_env_s_order() {
        let none = toml::Table::new();
        let mpe2 = ["no-op", "left", "right", "down", "up"];
        let openai = ["no-op", "right", "left", "up", "down"];
        assert_eq!(action_labels("pp3", &none, 5), mpe2);
        assert_eq!(action_labels("cn", &none, 5), mpe2);
        assert_eq!(action_labels("onpolicy_spread", &none, 5), openai);
        let over: toml::Table = toml::from_str("action_mapping = \"openai\"").unwrap();
        assert_eq!(action_labels("cn", &over, 5), openai);
        let smac = action_labels("protoss_5_vs_5", &none, 11);
        assert_eq!(smac[..7], ["no-op", "stop", "N", "S", "E", "W", "e0"]);
    }

    fn pca_svg(x: &[f32], k: usize, d: usize, active: &[bool]) -> String {
        let (rows, fit) = super::super::pca_fit(active);
        let pca = super::super::principal_components_of(x, k, d, 3, &rows);
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("p.svg");
        write_pca(&p, &pca, active, fit).unwrap();
        std::fs::read_to_string(p).unwrap()
    }

    /// Only components with variance get an axis: two active prototypes (one direction
    /// between them) give one strip of PC1 against the prototype index, not three panels
    /// of which two are flat.
    #[test]
    fn a_pca_draws_the_components_that_have_variance() {
        let (k, d) = (4, 3);
        let x = [1.0, 0.0, 0.0, 0.0, 2.0, 0.0, 0.3, 0.3, 0.3, 0.0, 0.0, 0.5];
        let svg = pca_svg(&x, k, d, &[true, true, false, false]);
        let all = texts(&svg);
        let has = |want: &str| all.iter().any(|(_, t)| t.starts_with(want));
        assert!(has("PC1 (100.0 %)") && has("prototype"), "{all:?}");
        assert!(!has("PC2") && !has("PC3"), "{all:?}");
        // Four active prototypes span three axes: three panels.
        let svg = pca_svg(&x, k, d, &[true; 4]);
        let all = texts(&svg);
        let count = |want: &str| all.iter().filter(|(_, t)| t.starts_with(want)).count();
        assert_eq!((count("PC1"), count("PC2"), count("PC3")), (2, 2, 2), "{all:?}");
        assert!(!all.iter().any(|(_, t)| t.contains("arbitrary")), "{all:?}");
    }

    /// Orthogonal prototypes of equal norm (the initialisation) explain equal shares along
    /// every axis: the title says the directions are arbitrary.
    #[test]
    fn a_pca_of_equal_variance_says_its_axes_are_arbitrary() {
        let (k, d) = (4, 4);
        let mut x = vec![0.0f32; k * d];
        (0..k).for_each(|i| x[i * d + i] = 4.0);
        let svg = pca_svg(&x, k, d, &[true; 4]);
        let all = texts(&svg);
        assert!(
            all.iter().any(|(_, t)| t.contains("the axis directions are arbitrary")),
            "{all:?}"
        );
    }

    #[test]
    fn action_bars_say_what_they_count() {
        let ra =
            RoleActions { roles: vec![0, 3], n_actions: 5, counts: vec![vec![1, 2, 3, 4, 5]; 2] };
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("a.svg");
        write_action_histograms(&p, &ra, "pp3", &toml::Table::new()).unwrap();
        let svg = std::fs::read_to_string(p).unwrap();
        let all = texts(&svg);
        for want in [ACTIONS_Y_DESC, "no-op", "left", "up"] {
            assert!(all.iter().any(|(_, t)| *t == want), "{want}");
        }
        assert!(!all.iter().any(|(_, t)| *t == "a0"));
    }
}
