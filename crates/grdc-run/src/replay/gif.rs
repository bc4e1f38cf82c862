//! An animated GIF of an episode, for slides, papers and READMEs (`grdc replay … --out
//! FILE.gif`): every frame drawn as the replay page draws it (`page.html`) — particle
//! entities with their vision radii, the visibility graph (thin grey) and the interaction
//! graph (thick role-coloured lines inside a role), agents coloured by role; combat units
//! with health and shield bars and their attack (orange: allies, purple: enemies) and heal
//! (green) lines — under a caption with the env, the policy, the step and the return.
//!
//! The view is fitted once to every position of the episode, so the camera never moves.
//! Frames last [`FRAME_MS`] (the page's speed 1); the animation loops.

use std::path::Path;

use plotters::prelude::*;

use super::frame::{Frame, Unit, parse_frames};
use super::{ReplayEpisode, ReplayError};
use crate::report::plot::register_fonts;

/// Width of the image and side of its square view, pixels.
pub const GIF_SIZE: u32 = 480;
/// Height of the caption band above the view, pixels.
const CAPTION: u32 = 24;
/// Time each frame is shown, milliseconds.
pub const FRAME_MS: u16 = 200;

/// Role colours (as the page's `PALETTE`).
const PALETTE: [RGBColor; 14] = [
    RGBColor(0x3c, 0xb4, 0x4b),
    RGBColor(0xf5, 0x82, 0x31),
    RGBColor(0x91, 0x1e, 0xb4),
    RGBColor(0x46, 0xc0, 0xc0),
    RGBColor(0xf0, 0x32, 0xe6),
    RGBColor(0xbc, 0xb6, 0x0c),
    RGBColor(0x00, 0x80, 0x80),
    RGBColor(0x9a, 0x63, 0x24),
    RGBColor(0x43, 0x63, 0xd8),
    RGBColor(0x80, 0x80, 0x00),
    RGBColor(0x00, 0x00, 0x75),
    RGBColor(0xfa, 0xbe, 0xbe),
    RGBColor(0xaa, 0xff, 0xc3),
    RGBColor(0x80, 0x00, 0x00),
];

/// Colour of an entity kind or unit side (as the page's `KIND_COLOUR`).
fn kind_colour(kind: &str) -> RGBColor {
    match kind {
        "agent" => RGBColor(0x43, 0x63, 0xd8),
        "landmark" => RGBColor(0x99, 0x99, 0x99),
        "predator" | "enemy" => RGBColor(0xd6, 0x27, 0x28),
        "prey" => RGBColor(0x2c, 0xa0, 0x2c),
        "obstacle" => RGBColor(0x44, 0x44, 0x44),
        "ally" => RGBColor(0x1f, 0x77, 0xb4),
        _ => RGBColor(0x77, 0x77, 0x77),
    }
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

fn agent_colour(ep: &ReplayEpisode, t: usize, i: usize, fallback: RGBColor) -> RGBColor {
    role(ep, t, i).map_or(fallback, |r| PALETTE[r as usize % PALETTE.len()])
}

/// The visibility and interaction edges among the first agents' pixels `agents`.
fn draw_edges(area: &Area, ep: &ReplayEpisode, t: usize, agents: &[(i32, i32)]) -> Drawn {
    let pair = |e: &[u32; 2]| Some((*agents.get(e[0] as usize)?, *agents.get(e[1] as usize)?));
    for e in ep.visible.as_ref().and_then(|v| v.get(t)).into_iter().flatten() {
        if let Some((a, b)) = pair(e) {
            line(area, a, b, RGBColor(120, 120, 120).mix(0.35).stroke_width(1))?;
        }
    }
    for e in ep.graph.as_ref().and_then(|g| g.get(t)).into_iter().flatten() {
        let Some((a, b)) = pair(e) else { continue };
        match (role(ep, t, e[0] as usize), role(ep, t, e[1] as usize)) {
            (Some(ra), Some(rb)) if ra == rb => {
                line(area, a, b, PALETTE[ra as usize % PALETTE.len()].stroke_width(3))?;
            }
            _ => line(area, a, b, BLACK.mix(0.5).stroke_width(1))?,
        }
    }
    Ok(())
}

fn label(area: &Area, text: &str, at: (i32, i32), size: u32) -> Drawn {
    let font = ("sans-serif", size).into_font().color(&BLACK);
    drawn(area.draw(&Text::new(text.to_string(), at, font)))
}

fn draw_particles(area: &Area, ep: &ReplayEpisode, t: usize, f: &Frame, view: &View) -> Drawn {
    let n = ep.spec.n_agents.min(f.entities.len());
    let agents: Vec<(i32, i32)> = f.entities[..n].iter().map(|e| view.px(e.x, e.y)).collect();
    // A ring wider than twice the image (a "see everything" radius) would lie outside it.
    if let Some(r) = f.vision_radius.filter(|&r| view.len(r) <= 2 * GIF_SIZE as i32) {
        for &a in &agents {
            let ring = RGBColor(67, 99, 216).mix(0.25).stroke_width(1);
            drawn(area.draw(&Circle::new(a, view.len(r), ring)))?;
        }
    }
    draw_edges(area, ep, t, &agents)?;
    for (k, e) in f.entities.iter().enumerate() {
        let mut colour = kind_colour(&e.kind);
        if k < n {
            colour = agent_colour(ep, t, k, colour);
        }
        let at = view.px(e.x, e.y);
        let r = view.len(e.size.unwrap_or(0.05)).max(3);
        drawn(area.draw(&Circle::new(at, r, colour.filled())))?;
        if k < n {
            label(area, &k.to_string(), (at.0 + 6, at.1 - 16), 11)?;
        }
    }
    Ok(())
}

/// Health (green) and shield (blue) bars above a unit of pixel radius `r` at `at`.
fn bars(area: &Area, at: (i32, i32), r: i32, u: &Unit, shield_max: f64) -> Drawn {
    let w = 2 * r + 6;
    let bar = |dy: i32, frac: f64, colour: RGBColor| -> Drawn {
        let (x0, y) = (at.0 - w / 2, at.1 - r - dy);
        let grey = RGBColor(0xdd, 0xdd, 0xdd).filled();
        drawn(area.draw(&Rectangle::new([(x0, y), (x0 + w, y + 3)], grey)))?;
        let fill = (f64::from(w) * frac.clamp(0.0, 1.0)).round() as i32;
        drawn(area.draw(&Rectangle::new([(x0, y), (x0 + fill, y + 3)], colour.filled())))
    };
    let health = if u.health_max > 0.0 { u.health / u.health_max } else { 0.0 };
    bar(9, health, RGBColor(0x2c, 0xa0, 0x2c))?;
    if shield_max > 0.0 {
        bar(5, u.shield / shield_max, RGBColor(0x1f, 0x9b, 0xde))?;
    }
    Ok(())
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
        let colour = if kind == "heal" {
            RGBColor(44, 160, 44).mix(0.9)
        } else if s.side == "ally" {
            RGBColor(255, 170, 0).mix(0.9)
        } else {
            RGBColor(160, 0, 160).mix(0.7)
        };
        line(area, view.px(s.x, s.y), view.px(d.x, d.y), colour.stroke_width(2))?;
    }
    for (k, u) in units.iter().enumerate() {
        let at = view.px(u.x, u.y);
        let r = view.len(u.radius.unwrap_or(0.5)).max(4);
        let side = kind_colour(&u.side);
        let fill = if k < n { agent_colour(ep, t, k, side) } else { side };
        let alpha = if u.alive { 1.0 } else { 0.25 };
        drawn(area.draw(&Circle::new(at, r, fill.mix(alpha).filled())))?;
        drawn(area.draw(&Circle::new(at, r, side.mix(alpha).stroke_width(2))))?;
        label(area, &format!("{} {}", u.kind, u.id), (at.0 + r + 2, at.1 - 6), 10)?;
        if u.alive {
            bars(area, at, r, u, shield_max.get(u.id).copied().unwrap_or(0.0))?;
        }
    }
    Ok(())
}

/// The caption of frame `t`.
fn caption(ep: &ReplayEpisode, t: usize) -> String {
    let outcome = match ep.won {
        Some(true) => " (won)",
        Some(false) => " (lost)",
        None => "",
    };
    format!(
        "{} · {} · step {t}/{} · return {:.2}{outcome}",
        ep.env,
        ep.policy,
        ep.frames.len() - 1,
        ep.episode_return
    )
}

/// The RGB pixels of frame `t`.
fn render_frame(
    ep: &ReplayEpisode,
    t: usize,
    f: &Frame,
    view: &View,
    shield_max: &[f64],
    rgb: &mut [u8],
) -> Drawn {
    let area = BitMapBackend::with_buffer(rgb, (GIF_SIZE, GIF_SIZE + CAPTION)).into_drawing_area();
    drawn(area.fill(&WHITE))?;
    match &f.units {
        Some(units) => draw_smac(&area, ep, t, units, f, view, shield_max)?,
        None => draw_particles(&area, ep, t, f, view)?,
    }
    let band = Rectangle::new([(0, 0), (GIF_SIZE as i32, CAPTION as i32)], WHITE.filled());
    drawn(area.draw(&band))?;
    label(&area, &caption(ep, t), (6, 5), 13)?;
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
    let view = View::fit(&frames);
    let mut shield_max = Vec::new();
    for u in frames.iter().filter_map(|f| f.units.as_ref()).flatten() {
        if shield_max.len() <= u.id {
            shield_max.resize(u.id + 1, 0.0);
        }
        shield_max[u.id] = f64::max(shield_max[u.id], u.shield);
    }
    let (w, h) = (GIF_SIZE as u16, (GIF_SIZE + CAPTION) as u16);
    let mut out = Vec::new();
    {
        let mut encoder = ::gif::Encoder::new(&mut out, w, h, &[]).map_err(|e| e.to_string())?;
        encoder.set_repeat(::gif::Repeat::Infinite).map_err(|e| e.to_string())?;
        let mut rgb = vec![0u8; 3 * usize::from(w) * usize::from(h)];
        for (t, f) in frames.iter().enumerate() {
            render_frame(ep, t, f, &view, &shield_max, &mut rgb)?;
            let mut frame = ::gif::Frame::from_rgb_speed(w, h, &rgb, 10);
            frame.delay = FRAME_MS / 10;
            encoder.write_frame(&frame).map_err(|e| e.to_string())?;
        }
    }
    Ok(out)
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

    /// Every frame of the GIF, as RGBA pixels.
    fn decode(bytes: &[u8]) -> Vec<Vec<u8>> {
        let mut opts = ::gif::DecodeOptions::new();
        opts.set_color_output(::gif::ColorOutput::RGBA);
        let mut dec = opts.read_info(bytes).unwrap();
        assert_eq!((dec.width(), dec.height()), (GIF_SIZE as u16, (GIF_SIZE + CAPTION) as u16));
        let mut frames = Vec::new();
        while let Some(f) = dec.read_next_frame().unwrap() {
            assert_eq!(f.delay, FRAME_MS / 10);
            frames.push(f.buffer.to_vec());
        }
        frames
    }

    #[test]
    fn a_gif_has_one_moving_frame_per_step_and_is_reproducible() {
        for (env, policy) in [("cn", "random"), ("protoss_5_vs_5", "random")] {
            let ep = episode(env, policy);
            let bytes = replay_gif(&ep).unwrap();
            assert!(bytes.starts_with(b"GIF89a"), "{env}");
            let frames = decode(&bytes);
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
