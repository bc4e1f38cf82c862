//! An animated GIF of an episode, for slides, papers and READMEs (`grdc replay … --out
//! FILE.gif`): every frame drawn as the replay page draws it (`page.html`, both styled by
//! [`super::style`]) — particle entities with their vision radii, the visibility graph (thin
//! grey) and the interaction graph (thick role-coloured lines inside a role), agents
//! coloured by role in the role palette of `grdc analyse`, prey and SMAC enemies as
//! outlined diamonds, obstacles and landmarks beneath everything; combat units with health
//! and shield bars and their attack (orange: allies, purple: enemies) and heal (green)
//! lines, numbered by unit id — under a caption with the env, the policy, the step and the
//! return, above a legend of what the episode's frames draw (roles, markers, lines, the
//! unit type of each id).
//!
//! The view is fitted once to every position of the episode, so the camera never moves;
//! labels are placed inside it, apart from each other where there is room
//! ([`super::style::place_labels`]). Frames last [`FRAME_MS`] (the page's speed 1); the
//! animation loops.

use std::collections::HashMap;
use std::path::Path;

use plotters::prelude::*;

use super::frame::{Frame, Unit, parse_frames};
use super::style::{
    self, Ink, LabelBox, LegendEntry, Rgb, Shape, draw_order, event_ink, ink, kind_style,
    place_labels,
};
use super::{ReplayEpisode, ReplayError};
use crate::report::plot::register_fonts;

/// Width of the image and side of its square view, pixels.
pub const GIF_SIZE: u32 = 480;
/// Height of the caption band above the view, pixels.
const CAPTION: u32 = 24;
/// Height of one row of the legend band below the view, pixels.
const LEGEND_ROW: u32 = 16;
/// Time each frame is shown, milliseconds.
pub const FRAME_MS: u16 = 200;
/// Font size of the labels and of the legend.
const LABEL_FONT: u32 = 11;

/// A plotters colour.
fn rgb(c: Rgb) -> RGBColor {
    RGBColor(c.0, c.1, c.2)
}

/// plotters' colour of an [`Ink`]: its colour at its opacity.
fn inked(c: Ink) -> RGBAColor {
    rgb(c.rgb).mix(c.alpha)
}

/// The square of env coordinates the view shows: every item of every frame, 8 % margin.
struct View {
    x0: f64,
    y0: f64,
    w: f64,
}

impl View {
    fn fit(frames: &[Frame]) -> Self {
        let (mut x0, mut y0, mut x1, mut y1) =
            (f64::INFINITY, f64::INFINITY, f64::NEG_INFINITY, f64::NEG_INFINITY);
        for it in frames.iter().flat_map(Frame::items) {
            (x0, x1) = (x0.min(it.x - it.r), x1.max(it.x + it.r));
            (y0, y1) = (y0.min(it.y - it.r), y1.max(it.y + it.r));
        }
        if !x0.is_finite() || !y0.is_finite() || !x1.is_finite() || !y1.is_finite() {
            (x0, y0, x1, y1) = (-1.0, -1.0, 1.0, 1.0);
        }
        let w = (x1 - x0).max(y1 - y0).max(1e-3);
        let m = 0.08 * w;
        let (cx, cy) = ((x0 + x1) / 2.0, (y0 + y1) / 2.0);
        Self { x0: cx - w / 2.0 - m, y0: cy - w / 2.0 - m, w: w + 2.0 * m }
    }

    /// Pixel of env point `(x, y)` (y up in the env, down on the image).
    fn px(&self, x: f64, y: f64) -> (i32, i32) {
        let s = f64::from(GIF_SIZE);
        let u = (x - self.x0) / self.w * s;
        let v = s - (y - self.y0) / self.w * s + f64::from(CAPTION);
        (u.round() as i32, v.round() as i32)
    }

    /// Pixel length of env length `r`.
    fn len(&self, r: f64) -> i32 {
        (r / self.w * f64::from(GIF_SIZE)).round() as i32
    }
}

type Area<'a> = DrawingArea<BitMapBackend<'a>, plotters::coord::Shift>;
type Drawn = Result<(), String>;

fn drawn<E: std::error::Error + Send + Sync>(r: Result<(), DrawingAreaErrorKind<E>>) -> Drawn {
    r.map_err(|e| e.to_string())
}

fn line(area: &Area, a: (i32, i32), b: (i32, i32), style: ShapeStyle) -> Drawn {
    drawn(area.draw(&PathElement::new(vec![a, b], style)))
}

/// The role of agent `i` in frame `t`, if the episode has roles.
fn role(ep: &ReplayEpisode, t: usize, i: usize) -> Option<u32> {
    ep.roles.as_ref()?.get(t)?.get(i).copied().flatten()
}

/// The fill of entity `k` of kind fill `fallback`: its role's colour when it is an agent
/// with a role in frame `t`.
fn fill_of(ep: &ReplayEpisode, t: usize, k: usize, fallback: Rgb) -> RGBColor {
    let agent = k < ep.spec.n_agents;
    rgb(role(ep, t, k).filter(|_| agent).map_or(fallback, style::role_colour))
}

/// A marker of shape `shape` and pixel radius `r` at `at`, at opacity `alpha`.
fn marker(
    area: &Area,
    at: (i32, i32),
    r: i32,
    shape: Shape,
    fill: Option<RGBColor>,
    outline: Option<RGBColor>,
    alpha: f64,
) -> Drawn {
    let (x, y) = at;
    match shape {
        Shape::Diamond => {
            let r = (f64::from(r) * 1.25).round() as i32;
            let pts = vec![(x, y - r), (x + r, y), (x, y + r), (x - r, y)];
            if let Some(f) = fill {
                drawn(area.draw(&Polygon::new(pts.clone(), f.mix(alpha).filled())))?;
            }
            if let Some(o) = outline {
                let mut ring = pts;
                ring.push((x, y - r));
                drawn(area.draw(&PathElement::new(ring, o.mix(alpha).stroke_width(2))))?;
            }
            Ok(())
        }
        Shape::Ring => {
            let c = fill.or(outline).unwrap_or(BLACK);
            drawn(area.draw(&Circle::new(at, r, c.mix(alpha).stroke_width(2))))
        }
        Shape::Square => {
            let c = fill.unwrap_or(WHITE).mix(alpha).filled();
            drawn(area.draw(&Rectangle::new([(x - r, y - r), (x + r, y + r)], c)))?;
            if let Some(o) = outline {
                drawn(area.draw(&Rectangle::new([(x - r, y - r), (x + r, y + r)], o.mix(alpha))))?;
            }
            Ok(())
        }
        _ => {
            if let Some(f) = fill {
                drawn(area.draw(&Circle::new(at, r, f.mix(alpha).filled())))?;
            }
            if let Some(o) = outline {
                drawn(area.draw(&Circle::new(at, r, o.mix(alpha).stroke_width(2))))?;
            }
            Ok(())
        }
    }
}

/// The visibility and interaction edges among the first agents' pixels `agents`.
fn draw_edges(area: &Area, ep: &ReplayEpisode, t: usize, agents: &[(i32, i32)]) -> Drawn {
    let pair = |e: &[u32; 2]| Some((*agents.get(e[0] as usize)?, *agents.get(e[1] as usize)?));
    for e in ep.visible.as_ref().and_then(|v| v.get(t)).into_iter().flatten() {
        if let Some((a, b)) = pair(e) {
            line(area, a, b, inked(ink::VISIBLE).stroke_width(1))?;
        }
    }
    for e in ep.graph.as_ref().and_then(|g| g.get(t)).into_iter().flatten() {
        let Some((a, b)) = pair(e) else { continue };
        match (role(ep, t, e[0] as usize), role(ep, t, e[1] as usize)) {
            (Some(ra), Some(rb)) if ra == rb => {
                line(area, a, b, rgb(style::role_colour(ra)).stroke_width(3))?;
            }
            _ => line(area, a, b, inked(ink::MESSAGE).stroke_width(1))?,
        }
    }
    Ok(())
}

/// The label font.
fn label_font() -> FontDesc<'static> {
    ("sans-serif", LABEL_FONT).into_font()
}

/// Pixel size of `text` in the label font.
fn text_size(text: &str) -> (f64, f64) {
    let (w, h) = label_font().box_size(text).unwrap_or((6 * text.len() as u32, LABEL_FONT));
    (f64::from(w), f64::from(h))
}

fn label(area: &Area, text: &str, at: (i32, i32), size: u32) -> Drawn {
    let font = ("sans-serif", size).into_font().color(&BLACK);
    drawn(area.draw(&Text::new(text.to_string(), at, font)))
}

/// The box of the view, pixels: labels stay inside it.
fn view_bounds() -> LabelBox {
    LabelBox { x: 0.0, y: f64::from(CAPTION), w: f64::from(GIF_SIZE), h: f64::from(GIF_SIZE) }
}

/// Label each mark `(box, text)` inside the view, apart from the others where there is room.
fn draw_labels(area: &Area, marks: &[(LabelBox, String)]) -> Drawn {
    let boxes: Vec<LabelBox> = marks.iter().map(|m| m.0).collect();
    let sizes: Vec<(f64, f64)> = marks.iter().map(|m| text_size(&m.1)).collect();
    for (b, (_, text)) in place_labels(&boxes, &sizes, &view_bounds()).iter().zip(marks) {
        label(area, text, (b.x.round() as i32, b.y.round() as i32), LABEL_FONT)?;
    }
    Ok(())
}

/// The box of a marker of pixel radius `r` at `at`.
fn mark_box(at: (i32, i32), r: i32) -> LabelBox {
    let (x, y, r) = (f64::from(at.0), f64::from(at.1), f64::from(r));
    LabelBox { x: x - r, y: y - r, w: 2.0 * r, h: 2.0 * r }
}

fn draw_particles(area: &Area, ep: &ReplayEpisode, t: usize, f: &Frame, view: &View) -> Drawn {
    let n = ep.spec.n_agents.min(f.entities.len());
    let agents: Vec<(i32, i32)> = f.entities[..n].iter().map(|e| view.px(e.x, e.y)).collect();
    let kinds: Vec<&str> = f.entities.iter().map(|e| e.kind.as_str()).collect();
    let order = draw_order(&kinds);
    let (beneath, above): (Vec<usize>, Vec<usize>) =
        order.into_iter().partition(|&k| kind_style(kinds[k]).layer == 0);
    let entity = |k: usize| -> Drawn {
        let e = &f.entities[k];
        let s = kind_style(&e.kind);
        let at = view.px(e.x, e.y);
        let r = view.len(e.size.unwrap_or(0.05)).max(3);
        let fill = fill_of(ep, t, k, s.fill);
        marker(area, at, r, s.shape, Some(fill), s.outline.map(rgb), 1.0)
    };
    beneath.iter().try_for_each(|&k| entity(k))?;
    // A ring wider than twice the image (a "see everything" radius) would lie outside it.
    if let Some(r) = f.vision_radius.filter(|&r| view.len(r) <= 2 * GIF_SIZE as i32) {
        for &a in &agents {
            let ring = inked(ink::VISION).stroke_width(1);
            drawn(area.draw(&Circle::new(a, view.len(r), ring)))?;
        }
    }
    draw_edges(area, ep, t, &agents)?;
    above.iter().try_for_each(|&k| entity(k))?;
    let marks: Vec<(LabelBox, String)> = (0..n)
        .map(|k| {
            let r = view.len(f.entities[k].size.unwrap_or(0.05)).max(3);
            (mark_box(agents[k], r), k.to_string())
        })
        .collect();
    draw_labels(area, &marks)
}

/// Health (green) and shield (blue) bars above a unit of pixel radius `r` at `at`.
fn bars(area: &Area, at: (i32, i32), r: i32, u: &Unit, shield_max: f64) -> Drawn {
    let w = 2 * r + 6;
    let bar = |dy: i32, frac: f64, colour: RGBAColor| -> Drawn {
        let (x0, y) = (at.0 - w / 2, at.1 - r - dy);
        let grey = inked(ink::BAR_BACK).filled();
        drawn(area.draw(&Rectangle::new([(x0, y), (x0 + w, y + 3)], grey)))?;
        let fill = (f64::from(w) * frac.clamp(0.0, 1.0)).round() as i32;
        drawn(area.draw(&Rectangle::new([(x0, y), (x0 + fill, y + 3)], colour.filled())))
    };
    let health = if u.health_max > 0.0 { u.health / u.health_max } else { 0.0 };
    bar(9, health, inked(ink::HEALTH))?;
    if shield_max > 0.0 {
        bar(5, u.shield / shield_max, inked(ink::SHIELD))?;
    }
    Ok(())
}

/// The box of a unit of pixel radius `r` at `at` with its bars above it.
fn unit_box(at: (i32, i32), r: i32) -> LabelBox {
    let b = mark_box(at, r);
    LabelBox { x: b.x - 3.0, y: b.y - 9.0, w: b.w + 6.0, h: b.h + 9.0 }
}

fn draw_smac(
    area: &Area,
    ep: &ReplayEpisode,
    t: usize,
    units: &[Unit],
    f: &Frame,
    view: &View,
    shield_max: &[f64],
) -> Drawn {
    let n = ep.spec.n_agents.min(units.len());
    let allies: Vec<(i32, i32)> = units[..n].iter().map(|u| view.px(u.x, u.y)).collect();
    draw_edges(area, ep, t, &allies)?;
    let by_id = |id: usize| units.iter().find(|u| u.id == id);
    for (_, kind, src, dst, _) in &f.events {
        let (Some(s), Some(d)) = (by_id(*src), by_id(*dst)) else { continue };
        let (colour, _) = event_ink(kind, s.side == "ally");
        line(area, view.px(s.x, s.y), view.px(d.x, d.y), inked(colour).stroke_width(2))?;
    }
    // The dead beneath the living.
    let mut order: Vec<usize> = (0..units.len()).collect();
    order.sort_by_key(|&k| units[k].alive);
    let mut marks = Vec::new();
    for k in order {
        let u = &units[k];
        let at = view.px(u.x, u.y);
        let r = view.len(u.radius.unwrap_or(0.5)).max(4);
        let s = kind_style(&u.side);
        let fill = fill_of(ep, t, k, s.fill);
        let alpha = if u.alive { 1.0 } else { 0.25 };
        marker(area, at, r, s.shape, Some(fill), s.outline.map(rgb), alpha)?;
        if u.alive {
            bars(area, at, r, u, shield_max.get(u.id).copied().unwrap_or(0.0))?;
            marks.push((unit_box(at, r), u.id.to_string()));
        }
    }
    draw_labels(area, &marks)
}

/// The caption of frame `t`: env, policy, step, and the return so far (the rewards of the
/// actions up to this frame's) where the rewards are recorded, else the episode's return
/// labelled as such; the outcome only on the last frame, so the animation does not tell it
/// at its start.
fn caption(ep: &ReplayEpisode, t: usize) -> String {
    let last = t + 1 == ep.frames.len();
    let outcome = match ep.won {
        Some(true) if last => " (won)",
        Some(false) if last => " (lost)",
        _ => "",
    };
    let ret = match &ep.reward {
        Some(r) => {
            let so_far: f64 = r.iter().take(t + 1).map(|&x| f64::from(x)).sum();
            format!("return {so_far:.2}")
        }
        None => format!("episode return {:.2}", ep.episode_return),
    };
    format!("{} · {} · step {t}/{} · {ret}{outcome}", ep.env, ep.policy, ep.frames.len() - 1)
}

/// Width of a legend swatch and the gaps around it, pixels.
const SWATCH_W: i32 = 16;

/// The top-left pixel of each legend entry, rows of at most the image's width from the
/// legend band's top left (0, 0), and the number of rows.
fn legend_layout(entries: &[LegendEntry]) -> (Vec<(i32, i32)>, u32) {
    let (mut x, mut row) = (4, 0);
    let mut at = Vec::with_capacity(entries.len());
    for e in entries {
        let swatch = if e.swatch.shape == Shape::Text { 0 } else { SWATCH_W + 2 };
        let w = swatch + text_size(&e.label).0 as i32 + 12;
        if x > 4 && x + w > GIF_SIZE as i32 {
            (x, row) = (4, row + 1);
        }
        at.push((x, (row * LEGEND_ROW) as i32));
        x += w;
    }
    (at, if entries.is_empty() { 0 } else { row + 1 })
}

/// The swatch of a legend entry, its left centre at `(x, cy)`.
fn swatch(area: &Area, e: &LegendEntry, x: i32, cy: i32) -> Drawn {
    let s = &e.swatch;
    let (fill, outline) = (s.fill.map(rgb), s.outline.map(rgb));
    let alpha = if s.faded { 0.25 } else { 1.0 };
    let colour = fill.or(outline).unwrap_or(BLACK);
    let mid = (x + SWATCH_W / 2, cy);
    match s.shape {
        Shape::Line => {
            let width = if fill.is_none() { 3 } else { 2 };
            line(area, (x, cy), (x + SWATCH_W, cy), colour.stroke_width(width))
        }
        Shape::Dashed => {
            line(area, (x, cy), (x + 6, cy), colour.stroke_width(2))?;
            line(area, (x + 10, cy), (x + SWATCH_W, cy), colour.stroke_width(2))
        }
        Shape::Bar => {
            let bar = Rectangle::new([(x, cy - 2), (x + SWATCH_W, cy + 1)], colour.filled());
            drawn(area.draw(&bar))
        }
        Shape::Text => Ok(()),
        Shape::Square => marker(area, mid, 5, s.shape, fill, outline, alpha),
        shape => {
            // A hollow marker stands for "filled with the role colour".
            let fill = fill.or(Some(WHITE));
            marker(area, mid, 5, shape, fill, outline, alpha)
        }
    }
}

/// The legend band below the view, from pixel row `top`.
fn draw_legend(area: &Area, entries: &[LegendEntry], top: i32) -> Drawn {
    let (at, _) = legend_layout(entries);
    for (e, &(x, y)) in entries.iter().zip(&at) {
        let (y, cy) = (top + y, top + y + LEGEND_ROW as i32 / 2);
        let text_x = if e.swatch.shape == Shape::Text { x } else { x + SWATCH_W + 2 };
        swatch(area, e, x, cy)?;
        label(area, &e.label, (text_x, y + 2), LABEL_FONT)?;
    }
    Ok(())
}

/// The image size of an episode with legend `legend`: the view, the caption above it and
/// the legend rows below.
fn image_size(legend: &[LegendEntry]) -> (u32, u32) {
    let (_, rows) = legend_layout(legend);
    (GIF_SIZE, CAPTION + GIF_SIZE + rows * LEGEND_ROW + 4)
}

/// What every frame of one episode is drawn with.
struct Scene<'a> {
    ep: &'a ReplayEpisode,
    view: View,
    shield_max: Vec<f64>,
    legend: Vec<LegendEntry>,
    size: (u32, u32),
}

/// The RGB pixels of frame `t`.
fn render_frame(scene: &Scene, t: usize, f: &Frame, rgb_out: &mut [u8]) -> Drawn {
    let (ep, view) = (scene.ep, &scene.view);
    let area = BitMapBackend::with_buffer(rgb_out, scene.size).into_drawing_area();
    drawn(area.fill(&WHITE))?;
    match &f.units {
        Some(units) => draw_smac(&area, ep, t, units, f, view, &scene.shield_max)?,
        None => draw_particles(&area, ep, t, f, view)?,
    }
    let band = Rectangle::new([(0, 0), (GIF_SIZE as i32, CAPTION as i32)], WHITE.filled());
    drawn(area.draw(&band))?;
    label(&area, &caption(ep, t), (6, 5), 13)?;
    let top = (CAPTION + GIF_SIZE) as i32;
    let (w, h) = (scene.size.0 as i32, scene.size.1 as i32);
    drawn(area.draw(&Rectangle::new([(0, top), (w, h)], WHITE.filled())))?;
    drawn(area.draw(&PathElement::new(vec![(0, top), (w, top)], RGBColor(200, 200, 200))))?;
    draw_legend(&area, &scene.legend, top + 2)?;
    drawn(area.present())
}

/// The animated GIF of `ep` (validated first), as bytes.
///
/// # Errors
///
/// What is wrong, as text: an invalid episode ([`ReplayEpisode::validate`]), a frame
/// without the fields the drawing reads (`frame 2: …`), or a drawing or encoding failure.
/// [`write_replay_gif`] turns it into a [`ReplayError::Invalid`] naming the file.
pub fn replay_gif(ep: &ReplayEpisode) -> Result<Vec<u8>, String> {
    ep.validate()?;
    register_fonts();
    let frames = parse_frames(&ep.frames)?;
    let mut shield_max = Vec::new();
    for u in frames.iter().filter_map(|f| f.units.as_ref()).flatten() {
        if shield_max.len() <= u.id {
            shield_max.resize(u.id + 1, 0.0);
        }
        shield_max[u.id] = f64::max(shield_max[u.id], u.shield);
    }
    let legend = style::legend(ep, &frames);
    let size = image_size(&legend);
    let scene = Scene { ep, view: View::fit(&frames), shield_max, legend, size };
    let (Ok(w), Ok(h)) = (u16::try_from(size.0), u16::try_from(size.1)) else {
        return Err(format!("a GIF of {} × {} pixels is larger than GIF allows", size.0, size.1));
    };
    // Two passes: the colours of every frame first, then the frames in one palette, so that
    // a colour (a role's, a side's) is the same pixel value in every frame.
    let mut rgb = vec![0u8; 3 * usize::from(w) * usize::from(h)];
    let mut counts: HashMap<[u8; 3], u64> = HashMap::new();
    for (t, f) in frames.iter().enumerate() {
        render_frame(&scene, t, f, &mut rgb)?;
        for px in rgb.chunks_exact(3) {
            *counts.entry([px[0], px[1], px[2]]).or_default() += 1;
        }
    }
    let (palette, index) = global_palette(&counts);
    let flat: Vec<u8> = palette.iter().flatten().copied().collect();
    let mut out = Vec::new();
    {
        let mut encoder = ::gif::Encoder::new(&mut out, w, h, &flat).map_err(|e| e.to_string())?;
        encoder.set_repeat(::gif::Repeat::Infinite).map_err(|e| e.to_string())?;
        let mut pixels = vec![0u8; usize::from(w) * usize::from(h)];
        for (t, f) in frames.iter().enumerate() {
            render_frame(&scene, t, f, &mut rgb)?;
            for (p, px) in pixels.iter_mut().zip(rgb.chunks_exact(3)) {
                let c = [px[0], px[1], px[2]];
                // Both passes draw the same pixels; a colour the first did not count would
                // take its nearest.
                *p = index.get(&c).copied().unwrap_or_else(|| nearest(&palette, c));
            }
            // The frame borrows the pixels: no copy per frame.
            let frame = ::gif::Frame {
                width: w,
                height: h,
                buffer: std::borrow::Cow::Borrowed(&pixels),
                delay: FRAME_MS / 10,
                ..::gif::Frame::default()
            };
            encoder.write_frame(&frame).map_err(|e| e.to_string())?;
        }
    }
    Ok(out)
}

/// One palette for the whole animation from the colour counts of its frames: every colour
/// when there are at most 256, else the style's flat colours that occur
/// ([`style::style_colours`]: roles, kinds, inks, black, white) and then the most frequent
/// others up to 256 (the rarer blends of anti-aliased edges take their nearest). Returns
/// the palette and each counted colour's index in it.
fn global_palette(counts: &HashMap<[u8; 3], u64>) -> (Vec<[u8; 3]>, HashMap<[u8; 3], u8>) {
    let mut by_count: Vec<([u8; 3], u64)> = counts.iter().map(|(&c, &n)| (c, n)).collect();
    // Most frequent first; equal counts by colour, so that the palette is reproducible.
    by_count.sort_unstable_by(|a, b| b.1.cmp(&a.1).then(a.0.cmp(&b.0)));
    let mut palette: Vec<[u8; 3]> =
        style::style_colours().into_iter().filter(|c| counts.contains_key(c)).collect();
    for &(c, _) in &by_count {
        if palette.len() == 256 {
            break;
        }
        if !palette.contains(&c) {
            palette.push(c);
        }
    }
    let index = by_count.iter().map(|&(c, _)| (c, nearest(&palette, c))).collect();
    (palette, index)
}

/// The index of the palette colour nearest to `c` (squared RGB distance; the first of
/// equals).
fn nearest(palette: &[[u8; 3]], c: [u8; 3]) -> u8 {
    let distance =
        |p: &[u8; 3]| -> i32 { (0..3).map(|i| (i32::from(c[i]) - i32::from(p[i])).pow(2)).sum() };
    (0..palette.len()).min_by_key(|&i| distance(&palette[i])).unwrap_or(0) as u8
}

/// Validate `ep` and write its animated GIF to `path` atomically (the parent directory is
/// created).
pub fn write_replay_gif(ep: &ReplayEpisode, path: &Path) -> Result<(), ReplayError> {
    let bytes = replay_gif(ep)
        .map_err(|message| ReplayError::Invalid { path: path.to_path_buf(), message })?;
    super::write_output(path, &bytes)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::replay::{RecordActor, record_episode};

    fn episode(env: &str, policy: &'static str) -> ReplayEpisode {
        let mut env =
            grdc_envs::make(env, &toml::Table::new(), 1, 3, grdc_envs::rng::domain::EVAL_ENV)
                .unwrap();
        record_episode(env.as_mut(), RecordActor::Scripted(policy), 0, 3).unwrap()
    }

    /// Every frame of the GIF, as RGBA pixels, and its size.
    fn decode(bytes: &[u8]) -> (Vec<Vec<u8>>, (u32, u32)) {
        let mut opts = ::gif::DecodeOptions::new();
        opts.set_color_output(::gif::ColorOutput::RGBA);
        let mut dec = opts.read_info(bytes).unwrap();
        let size = (u32::from(dec.width()), u32::from(dec.height()));
        assert_eq!(size.0, GIF_SIZE);
        assert!(size.1 > GIF_SIZE + CAPTION, "a legend below the view: {size:?}");
        let mut frames = Vec::new();
        while let Some(f) = dec.read_next_frame().unwrap() {
            assert_eq!(f.delay, FRAME_MS / 10);
            frames.push(f.buffer.to_vec());
        }
        (frames, size)
    }

    /// The RGB of pixel `at` of a decoded frame `width` wide.
    fn pixel(frame: &[u8], width: u32, at: (i32, i32)) -> [u8; 3] {
        let k = 4 * (at.1 as usize * width as usize + at.0 as usize);
        [frame[k], frame[k + 1], frame[k + 2]]
    }

    /// Whether `p` is `c` up to the GIF's colour quantisation.
    fn near(p: [u8; 3], c: Rgb) -> bool {
        let d = |a: u8, b: u8| (i32::from(a) - i32::from(b)).abs();
        d(p[0], c.0) + d(p[1], c.1) + d(p[2], c.2) < 40
    }

    /// Where entity `k` of frame `t` of `ep` is drawn.
    fn entity_pixel(ep: &ReplayEpisode, t: usize, k: usize) -> (i32, i32) {
        let frames = parse_frames(&ep.frames).unwrap();
        let e = &frames[t].entities[k];
        View::fit(&frames).px(e.x, e.y)
    }

    /// A prey inside an obstacle is drawn over it, not hidden beneath it.
    #[test]
    fn obstacles_lie_beneath_the_prey() {
        let mut ep = episode("pp3", "random");
        let kinds: Vec<String> = ep.frames[0]["entities"]
            .as_array()
            .unwrap()
            .iter()
            .map(|e| e["kind"].as_str().unwrap().to_string())
            .collect();
        let prey = kinds.iter().position(|k| k == "prey").unwrap();
        let obstacle = kinds.iter().position(|k| k == "obstacle").unwrap();
        let at = ep.frames[0]["entities"][obstacle].clone();
        ep.frames[0]["entities"][prey]["x"] = at["x"].clone();
        ep.frames[0]["entities"][prey]["y"] = at["y"].clone();
        let (frames, (w, _)) = decode(&replay_gif(&ep).unwrap());
        let p = pixel(&frames[0], w, entity_pixel(&ep, 0, prey));
        assert!(near(p, kind_style("prey").fill), "the prey's centre is {p:?}");
    }

    /// Agents take their role's colour of the analyse figures: role 7 is tab10 grey.
    #[test]
    fn agents_are_filled_with_the_analyse_role_palette() {
        let mut ep = episode("pp3", "random");
        let t = ep.frames.len();
        ep.roles = Some(vec![vec![Some(7), Some(7), Some(7)]; t]);
        let (frames, (w, _)) = decode(&replay_gif(&ep).unwrap());
        let p = pixel(&frames[0], w, entity_pixel(&ep, 0, 0));
        assert!(near(p, crate::analyse::role_rgb(7).into()), "agent 0 is {p:?}");
    }

    /// The caption counts the return so far and tells the outcome on the last frame only.
    #[test]
    fn the_caption_counts_the_return_so_far_and_keeps_the_outcome_to_the_end() {
        let ep = episode("protoss_5_vs_5", "random");
        let last = ep.frames.len() - 1;
        let r = ep.reward.as_ref().expect("recorded rewards");
        let first = caption(&ep, 0);
        assert!(first.contains(&format!("return {:.2}", r[0])), "{first}");
        assert!(!first.contains("(won)") && !first.contains("(lost)"), "{first}");
        let end = caption(&ep, last);
        assert!(end.contains(&format!("return {:.2}", ep.episode_return)), "{end}");
        assert!(end.ends_with(if ep.won == Some(true) { "(won)" } else { "(lost)" }), "{end}");
        let mut bare = ep.clone();
        bare.reward = None;
        assert!(caption(&bare, 0).contains("episode return"), "{}", caption(&bare, 0));
    }

    /// The style's flat colours stay exact however rare: a role painted on a few pixels of
    /// one frame keeps its colour among 400 more frequent anti-aliasing blends.
    #[test]
    fn the_palette_keeps_the_style_colours_whatever_else_is_drawn() {
        let (r, g, b) = crate::analyse::role_rgb(8);
        let mut counts: HashMap<[u8; 3], u64> = HashMap::new();
        counts.insert([r, g, b], 1);
        for i in 0..400u32 {
            counts.insert([(i % 200) as u8 + 20, (i / 200) as u8 * 7 + 1, 3], 1000 + u64::from(i));
        }
        let (palette, index) = global_palette(&counts);
        assert_eq!(palette.len(), 256);
        let k = usize::from(index[&[r, g, b]]);
        assert_eq!(palette[k], [r, g, b], "role 8 keeps its exact colour");
        assert!(counts.keys().all(|c| usize::from(index[c]) < palette.len()));
    }

    /// One palette for the whole animation: a role's colour is the same pixel value in
    /// every frame (a palette per frame shifted role 8's olive towards role 1's orange).
    #[test]
    fn a_role_keeps_its_exact_colour_in_every_frame() {
        let mut ep = episode("pp3", "random");
        let t = ep.frames.len();
        ep.roles = Some(vec![vec![Some(8), Some(0), Some(3)]; t]);
        let (frames, (w, _)) = decode(&replay_gif(&ep).unwrap());
        for (step, frame) in frames.iter().enumerate() {
            for (agent, role) in [(0, 8), (1, 0), (2, 3)] {
                let p = pixel(frame, w, entity_pixel(&ep, step, agent));
                let (r, g, b) = crate::analyse::role_rgb(role);
                assert_eq!(p, [r, g, b], "frame {step}, agent {agent} of role {role}");
            }
        }
    }

    #[test]
    fn a_gif_has_one_moving_frame_per_step_and_is_reproducible() {
        for (env, policy) in [("cn", "random"), ("protoss_5_vs_5", "random")] {
            let ep = episode(env, policy);
            let bytes = replay_gif(&ep).unwrap();
            assert!(bytes.starts_with(b"GIF89a"), "{env}");
            let (frames, _) = decode(&bytes);
            assert_eq!(frames.len(), ep.frames.len(), "{env}");
            assert_ne!(frames[0], frames[frames.len() - 1], "{env}: the picture changes");
            // Not a blank page: a good share of the pixels is not white.
            let inked = frames[0].chunks(4).filter(|p| p[..3] != [255, 255, 255]).count();
            assert!(inked > 500, "{env}: {inked} drawn pixels");
            assert_eq!(replay_gif(&ep).unwrap(), bytes, "{env}: same episode, same bytes");
        }
    }

    #[test]
    fn a_malformed_episode_names_its_frame() {
        let mut ep = episode("cn", "random");
        ep.frames[2] = serde_json::json!({"entities": [{"kind": "agent", "x": "left"}]});
        let err = replay_gif(&ep).expect_err("malformed");
        assert!(err.contains("frame 2:"), "{err}");
        ep.frames.clear();
        assert!(replay_gif(&ep).expect_err("empty").contains("frames"));
    }
}
