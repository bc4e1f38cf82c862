//! How the replay page (`page.html`) and the GIF draw an episode, decided once here so that
//! both draw the same thing: the marker of each entity kind (shape, fill, outline, layer),
//! the order entities are drawn in (obstacles and landmarks beneath the agents), the legend
//! of what an episode's drawing shows, and where the text labels of agents and units go
//! (inside the view, apart from each other).
//!
//! Roles take the colours of [`crate::analyse::role_rgb`], as in the `grdc analyse`
//! figures. Agents are discs (predators, particle agents and SMAC allies); the other side
//! is a diamond with a black outline (prey, SMAC enemies), so an agent whose role colour
//! happens to be the prey's or the enemies' colour is still told apart by its shape;
//! landmarks are hollow rings; obstacles are dark discs drawn first.

use std::collections::BTreeMap;

use serde::Serialize;
use serde_json::Value;

use super::ReplayEpisode;
use super::frame::Frame;
use crate::analyse::{ROLE_PALETTE, hex, role_rgb};

/// An RGB colour, serialised as `#rrggbb`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct Rgb(pub(crate) u8, pub(crate) u8, pub(crate) u8);

impl Serialize for Rgb {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(&hex((self.0, self.1, self.2)))
    }
}

impl From<(u8, u8, u8)> for Rgb {
    fn from((r, g, b): (u8, u8, u8)) -> Self {
        Self(r, g, b)
    }
}

/// Black: the outline of the other side's diamonds and the colour of labels.
pub(crate) const BLACK: Rgb = Rgb(0, 0, 0);

/// The colour of role `role` ([`crate::analyse::role_rgb`]).
pub(crate) fn role_colour(role: u32) -> Rgb {
    role_rgb(role).into()
}

/// The shape of a marker or a legend swatch.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub(crate) enum Shape {
    /// A filled circle (agents, allies, obstacles).
    Disc,
    /// A filled diamond with an outline (prey, enemies).
    Diamond,
    /// A hollow circle (landmarks).
    Ring,
    /// A filled square (a role's colour in the legend).
    Square,
    /// A solid line of the swatch's width (graph edges, attacks, heals).
    Line,
    /// A dashed line (visibility edges) or, in the legend, a dashed ring (vision radius).
    Dashed,
    /// A short bar (health and shield).
    Bar,
    /// No swatch: a line of text.
    Text,
}

/// How one kind of entity is drawn.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub(crate) struct KindStyle {
    /// Marker shape.
    pub(crate) shape: Shape,
    /// Fill (the stroke of a ring); an agent with a role is filled with the role's colour.
    pub(crate) fill: Rgb,
    /// Outline, if any.
    pub(crate) outline: Option<Rgb>,
    /// Draw layer: 0 (obstacles, landmarks) is drawn before the edges and rings, 1 after.
    pub(crate) layer: u8,
}

/// The entity kinds and unit sides of the frames, in legend order.
pub(crate) const KINDS: [&str; 7] =
    ["agent", "predator", "ally", "prey", "enemy", "landmark", "obstacle"];

/// How entities of `kind` (a particle entity's `kind`, a unit's `side`) are drawn.
pub(crate) fn kind_style(kind: &str) -> KindStyle {
    let (shape, fill, outline, layer) = match kind {
        "agent" => (Shape::Disc, Rgb(0x43, 0x63, 0xd8), None, 1),
        "predator" => (Shape::Disc, Rgb(0xd6, 0x27, 0x28), None, 1),
        "ally" => (Shape::Disc, Rgb(0x1f, 0x77, 0xb4), Some(Rgb(0x1f, 0x77, 0xb4)), 1),
        "prey" => (Shape::Diamond, Rgb(0x2c, 0xa0, 0x2c), Some(BLACK), 1),
        "enemy" => (Shape::Diamond, Rgb(0xd6, 0x27, 0x28), Some(BLACK), 1),
        "landmark" => (Shape::Ring, Rgb(0x77, 0x77, 0x77), None, 0),
        "obstacle" => (Shape::Disc, Rgb(0x44, 0x44, 0x44), None, 0),
        _ => (Shape::Disc, Rgb(0x77, 0x77, 0x77), None, 1),
    };
    KindStyle { shape, fill, outline, layer }
}

/// The order to draw entities of kinds `kinds` in: layer by layer ([`KindStyle::layer`]),
/// in list order within a layer, so obstacles and landmarks lie beneath every agent and
/// prey.
pub(crate) fn draw_order(kinds: &[&str]) -> Vec<usize> {
    let mut order: Vec<usize> = (0..kinds.len()).collect();
    order.sort_by_key(|&k| kind_style(kinds[k]).layer);
    order
}

/// A colour at an opacity, serialised as CSS `rgba(r,g,b,a)`: how a line or bar is inked.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Ink {
    /// The colour (what the legend swatch shows).
    pub(crate) rgb: Rgb,
    /// The opacity in `[0, 1]`.
    pub(crate) alpha: f64,
}

impl Serialize for Ink {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        let Rgb(r, g, b) = self.rgb;
        s.serialize_str(&format!("rgba({r},{g},{b},{})", self.alpha))
    }
}

/// The inks of the lines and bars of the drawing, the page's (exported in
/// [`page_style`]) and the GIF's alike.
pub(crate) mod ink {
    use super::{Ink, Rgb};
    const fn ink(r: u8, g: u8, b: u8, alpha: f64) -> Ink {
        Ink { rgb: Rgb(r, g, b), alpha }
    }
    /// A visibility edge.
    pub(crate) const VISIBLE: Ink = ink(120, 120, 120, 0.35);
    /// A message between agents of different roles.
    pub(crate) const MESSAGE: Ink = ink(0, 0, 0, 0.5);
    /// A vision radius ring.
    pub(crate) const VISION: Ink = ink(67, 99, 216, 0.25);
    /// An ally's attack.
    pub(crate) const ALLY_ATTACK: Ink = ink(255, 170, 0, 0.9);
    /// An enemy's attack.
    pub(crate) const ENEMY_ATTACK: Ink = ink(160, 0, 160, 0.7);
    /// A heal.
    pub(crate) const HEAL: Ink = ink(44, 160, 44, 0.9);
    /// The health bar.
    pub(crate) const HEALTH: Ink = ink(0x2c, 0xa0, 0x2c, 1.0);
    /// The shield bar.
    pub(crate) const SHIELD: Ink = ink(0x1f, 0x9b, 0xde, 1.0);
    /// The empty part of a bar.
    pub(crate) const BAR_BACK: Ink = ink(0xdd, 0xdd, 0xdd, 1.0);

    /// Every ink by the name the page reads it under (`S.ink.NAME`).
    pub(crate) const NAMED: [(&str, Ink); 9] = [
        ("visible", VISIBLE),
        ("message", MESSAGE),
        ("vision", VISION),
        ("ally_attack", ALLY_ATTACK),
        ("enemy_attack", ENEMY_ATTACK),
        ("heal", HEAL),
        ("health", HEALTH),
        ("shield", SHIELD),
        ("bar_back", BAR_BACK),
    ];
}

/// Every colour the style paints flat: the role palette, the kinds' fills and outlines,
/// each ink over the white ground, black and white. The GIF keeps these exact in its one
/// palette whatever else an episode draws.
pub(crate) fn style_colours() -> Vec<[u8; 3]> {
    let mut out: Vec<[u8; 3]> = ROLE_PALETTE.iter().map(|&(r, g, b)| [r, g, b]).collect();
    for kind in KINDS.into_iter().chain(["other"]) {
        let k = kind_style(kind);
        out.extend([k.fill].into_iter().chain(k.outline).map(|Rgb(r, g, b)| [r, g, b]));
    }
    for (_, Ink { rgb: Rgb(r, g, b), alpha }) in ink::NAMED {
        let over_white = |c: u8| (f64::from(c) * alpha + 255.0 * (1.0 - alpha)).round() as u8;
        out.push([over_white(r), over_white(g), over_white(b)]);
    }
    let (r, g, b) = crate::analyse::DEAD_RGB;
    out.extend([[r, g, b], [0, 0, 0], [255, 255, 255]]);
    out.sort_unstable();
    out.dedup();
    out
}

/// The legend labels of combat events, in legend order.
const EVENTS: [&str; 3] = ["ally attack", "enemy attack", "heal"];

/// The colour and legend label of a combat event of kind `kind` (`heal` or an attack) by a
/// unit of the allies (`ally_source`) or of the enemies.
pub(crate) fn event_ink(kind: &str, ally_source: bool) -> (Ink, &'static str) {
    match (kind, ally_source) {
        ("heal", _) => (ink::HEAL, EVENTS[2]),
        (_, true) => (ink::ALLY_ATTACK, EVENTS[0]),
        (_, false) => (ink::ENEMY_ATTACK, EVENTS[1]),
    }
}

/// A legend swatch.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub(crate) struct Swatch {
    /// Its shape.
    pub(crate) shape: Shape,
    /// Fill (a line's or ring's colour); `None`: hollow.
    pub(crate) fill: Option<Rgb>,
    /// Outline, if any.
    pub(crate) outline: Option<Rgb>,
    /// Drawn faded (dead units).
    pub(crate) faded: bool,
}

impl Swatch {
    fn of(shape: Shape, fill: Rgb) -> Self {
        Self { shape, fill: Some(fill), outline: None, faded: false }
    }
}

/// One entry of the legend: a swatch and what it stands for.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub(crate) struct LegendEntry {
    /// What is drawn.
    pub(crate) swatch: Swatch,
    /// What it means.
    pub(crate) label: String,
}

impl LegendEntry {
    fn new(swatch: Swatch, label: impl Into<String>) -> Self {
        Self { swatch, label: label.into() }
    }
}

/// `(kind, agent)` of every entity or unit of a frame: its kind (a unit's side) and whether
/// it is one of the episode's `n` agents.
fn identities(f: &Frame, n: usize) -> Vec<(&str, bool)> {
    match &f.units {
        Some(units) => units.iter().enumerate().map(|(k, u)| (u.side.as_str(), k < n)).collect(),
        None => f.entities.iter().enumerate().map(|(k, e)| (e.kind.as_str(), k < n)).collect(),
    }
}

/// Whether agent `i` is alive in frame `f` (particle agents always are).
fn alive(f: &Frame, i: usize) -> bool {
    f.units.as_ref().is_none_or(|u| u.get(i).is_none_or(|u| u.alive))
}

/// At most this many roles get a legend entry of their own (one per colour of the role
/// palette); the rest share one entry, since their colours repeat.
const MAX_ROLE_ENTRIES: usize = crate::analyse::ROLE_PALETTE.len();

/// The legend entries of the roles shown: one per role, at most [`MAX_ROLE_ENTRIES`], then
/// one entry for the rest (`+3 more roles (colours repeat every 12)`).
fn role_entries(ep: &ReplayEpisode) -> Vec<LegendEntry> {
    let mut roles: Vec<u32> = ep.roles.iter().flatten().flatten().flatten().copied().collect();
    roles.sort_unstable();
    roles.dedup();
    let mut out: Vec<LegendEntry> = roles
        .iter()
        .take(MAX_ROLE_ENTRIES)
        .map(|&r| LegendEntry::new(Swatch::of(Shape::Square, role_colour(r)), format!("role {r}")))
        .collect();
    if let Some(&next) = roles.get(MAX_ROLE_ENTRIES) {
        let rest = roles.len() - MAX_ROLE_ENTRIES;
        let label = format!("+{rest} more roles (colours repeat every {MAX_ROLE_ENTRIES})");
        out.push(LegendEntry::new(Swatch::of(Shape::Square, role_colour(next)), label));
    }
    out
}

/// The legend entries of the markers: the roles shown ([`role_entries`]), then one per kind present
/// (hollow with "fill: role" when every entity of the kind is an agent coloured by role),
/// a "no role" entry for each kind of which a living agent lacks a role in some frame, and
/// a "dead" entry when a unit dies.
fn marker_entries(ep: &ReplayEpisode, frames: &[Frame]) -> Vec<LegendEntry> {
    let n = ep.spec.n_agents;
    let mut out = role_entries(ep);
    let Some(f0) = frames.first() else { return out };
    let ids = identities(f0, n);
    for kind in KINDS.iter().copied().chain(unknown_kinds(&ids)) {
        let members: Vec<usize> = (0..ids.len()).filter(|&k| ids[k].0 == kind).collect();
        if members.is_empty() {
            continue;
        }
        let s = kind_style(kind);
        let by_role = ep.roles.is_some() && members.iter().all(|&k| ids[k].1);
        let swatch = if by_role {
            Swatch {
                shape: s.shape,
                fill: None,
                outline: Some(s.outline.unwrap_or(BLACK)),
                faded: false,
            }
        } else {
            Swatch { shape: s.shape, fill: Some(s.fill), outline: s.outline, faded: false }
        };
        let label = if by_role { format!("{kind} (fill: role)") } else { kind.to_string() };
        out.push(LegendEntry::new(swatch, label));
        let roleless = ep.roles.as_ref().is_some_and(|rs| {
            rs.iter().zip(frames).any(|(r, f)| {
                members
                    .iter()
                    .any(|&k| ids[k].1 && alive(f, k) && r.get(k).copied().flatten().is_none())
            })
        });
        if roleless {
            let swatch =
                Swatch { shape: s.shape, fill: Some(s.fill), outline: s.outline, faded: false };
            out.push(LegendEntry::new(swatch, format!("{kind}, no role")));
        }
    }
    let dies = frames.iter().flat_map(|f| f.units.iter().flatten()).any(|u| !u.alive);
    if dies {
        let s = kind_style("ally");
        let swatch =
            Swatch { shape: Shape::Disc, fill: Some(s.fill), outline: s.outline, faded: true };
        out.push(LegendEntry::new(swatch, "dead (faded)"));
    }
    out
}

/// Kinds of `ids` that [`KINDS`] does not list, in first-seen order.
fn unknown_kinds<'a>(ids: &[(&'a str, bool)]) -> Vec<&'a str> {
    let mut out: Vec<&str> = Vec::new();
    for &(kind, _) in ids {
        if !KINDS.contains(&kind) && !out.contains(&kind) {
            out.push(kind);
        }
    }
    out
}

/// The legend entries of the lines, rings and bars the episode's drawing holds.
fn line_entries(ep: &ReplayEpisode, frames: &[Frame]) -> Vec<LegendEntry> {
    let mut out = Vec::new();
    if frames.iter().any(|f| f.vision_radius.is_some_and(|r| r > 0.0)) {
        out.push(LegendEntry::new(Swatch::of(Shape::Dashed, ink::VISION.rgb), "vision radius"));
    }
    let any = |edges: &Option<Vec<Vec<[u32; 2]>>>| edges.iter().flatten().any(|e| !e.is_empty());
    if any(&ep.visible) {
        out.push(LegendEntry::new(Swatch::of(Shape::Dashed, ink::VISIBLE.rgb), "sees"));
    }
    if any(&ep.graph) {
        let thick = Swatch { shape: Shape::Line, fill: None, outline: Some(BLACK), faded: false };
        out.push(LegendEntry::new(thick, "same-role message (role colour)"));
        out.push(LegendEntry::new(Swatch::of(Shape::Line, ink::MESSAGE.rgb), "other message"));
    }
    let units = || frames.iter().flat_map(|f| f.units.iter().flatten());
    let mut events: Vec<(Rgb, &str)> = frames
        .iter()
        .flat_map(|f| {
            f.events.iter().map(move |e| {
                let ally = f.units.iter().flatten().any(|u| u.id == e.2 && u.side == "ally");
                let (ink, label) = event_ink(&e.1, ally);
                (ink.rgb, label)
            })
        })
        .collect();
    events.sort_by_key(|&(_, label)| EVENTS.iter().position(|&l| l == label));
    events.dedup();
    for (colour, label) in events {
        out.push(LegendEntry::new(Swatch::of(Shape::Line, colour), label));
    }
    if units().next().is_some() {
        out.push(LegendEntry::new(Swatch::of(Shape::Bar, ink::HEALTH.rgb), "health"));
    }
    if units().any(|u| u.shield > 0.0) {
        out.push(LegendEntry::new(Swatch::of(Shape::Bar, ink::SHIELD.rgb), "shield"));
    }
    out
}

/// Text entries naming the unit type of each labelled unit id: `colossus 0 1 5 8`.
fn unit_type_entries(frames: &[Frame]) -> Vec<LegendEntry> {
    let Some(units) = frames.first().and_then(|f| f.units.as_ref()) else { return Vec::new() };
    let mut groups: Vec<(&str, Vec<usize>)> = Vec::new();
    for u in units {
        match groups.iter_mut().find(|(kind, _)| *kind == u.kind) {
            Some((_, ids)) => ids.push(u.id),
            None => groups.push((u.kind.as_str(), vec![u.id])),
        }
    }
    let none = Swatch { shape: Shape::Text, fill: None, outline: None, faded: false };
    groups
        .into_iter()
        .map(|(kind, ids)| {
            let ids: Vec<String> = ids.iter().map(usize::to_string).collect();
            let kind = if kind.is_empty() { "unit" } else { kind };
            LegendEntry::new(none, format!("{kind} {}", ids.join(" ")))
        })
        .collect()
}

/// Everything the drawing of `ep` (frames `frames`, parsed) shows, as legend entries:
/// markers, lines, bars and (SMAC) the unit type of each numbered unit.
pub(crate) fn legend(ep: &ReplayEpisode, frames: &[Frame]) -> Vec<LegendEntry> {
    let mut out = marker_entries(ep, frames);
    out.extend(line_entries(ep, frames));
    out.extend(unit_type_entries(frames));
    out
}

/// What the page's script reads to draw as the GIF does: the role palette, the style of
/// every kind, the legend of the episode and the draw order of its particle entities.
pub(crate) fn page_style(ep: &ReplayEpisode, frames: &[Frame]) -> Value {
    let palette: Vec<Rgb> = ROLE_PALETTE.iter().map(|&c| c.into()).collect();
    let kinds: serde_json::Map<String, Value> = KINDS
        .iter()
        .map(|k| (k.to_string(), serde_json::to_value(kind_style(k)).expect("a style serialises")))
        .collect();
    let kinds_of: Vec<&str> = frames
        .first()
        .map(|f| f.entities.iter().map(|e| e.kind.as_str()).collect())
        .unwrap_or_default();
    serde_json::json!({
        "palette": palette,
        "kinds": kinds,
        "fallback": kind_style(""),
        "legend": legend(ep, frames),
        "order": draw_order(&kinds_of),
        "ink": ink::NAMED.iter().copied().collect::<BTreeMap<_, _>>(),
    })
}

/// A label's box, pixels: top-left corner and size.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct LabelBox {
    /// Left edge.
    pub(crate) x: f64,
    /// Top edge.
    pub(crate) y: f64,
    /// Width.
    pub(crate) w: f64,
    /// Height.
    pub(crate) h: f64,
}

impl LabelBox {
    /// The area this box shares with `o`.
    fn overlap(&self, o: &LabelBox) -> f64 {
        let w = (self.x + self.w).min(o.x + o.w) - self.x.max(o.x);
        let h = (self.y + self.h).min(o.y + o.h) - self.y.max(o.y);
        w.max(0.0) * h.max(0.0)
    }

    /// This box moved inside `bounds` (as far as it fits).
    fn clamped(self, bounds: &LabelBox) -> Self {
        let x = self.x.min(bounds.x + bounds.w - self.w).max(bounds.x);
        let y = self.y.min(bounds.y + bounds.h - self.h).max(bounds.y);
        Self { x, y, ..self }
    }
}

/// Gap between a label and what it labels, pixels.
const LABEL_GAP: f64 = 2.0;

/// Where a label of size `(w, h)` may go around the box `mark` of what it labels, in order
/// of preference: right, left, below, above, then the four corners.
fn candidates(mark: &LabelBox, (w, h): (f64, f64)) -> [LabelBox; 8] {
    let g = LABEL_GAP;
    let (cx, cy) = (mark.x + mark.w / 2.0, mark.y + mark.h / 2.0);
    let (right, left) = (mark.x + mark.w + g, mark.x - g - w);
    let (below, above) = (mark.y + mark.h + g, mark.y - g - h);
    let at = |x: f64, y: f64| LabelBox { x, y, w, h };
    [
        at(right, cy - h / 2.0),
        at(left, cy - h / 2.0),
        at(cx - w / 2.0, below),
        at(cx - w / 2.0, above),
        at(right, above),
        at(left, above),
        at(right, below),
        at(left, below),
    ]
}

/// Place one label of size `sizes[k]` by each mark `marks[k]` (the box of what it labels),
/// inside `bounds`: each at the first of its [`candidates`], moved inside `bounds`, that
/// overlaps no label placed before it and no mark, else where it overlaps least (labels
/// weigh four times the marks). Greedy, in list order.
pub(crate) fn place_labels(
    marks: &[LabelBox],
    sizes: &[(f64, f64)],
    bounds: &LabelBox,
) -> Vec<LabelBox> {
    let mut placed: Vec<LabelBox> = Vec::with_capacity(marks.len());
    for (mark, &size) in marks.iter().zip(sizes) {
        let cost = |b: &LabelBox| {
            let labels: f64 = placed.iter().map(|p| p.overlap(b)).sum();
            let under: f64 = marks.iter().map(|m| m.overlap(b)).sum();
            4.0 * labels + under
        };
        let mut best: Option<(f64, LabelBox)> = None;
        for c in candidates(mark, size) {
            let c = c.clamped(bounds);
            let k = cost(&c);
            if best.is_none_or(|(b, _)| k < b) {
                best = Some((k, c));
            }
            if k == 0.0 {
                break;
            }
        }
        placed.push(best.expect("eight candidates").1);
    }
    placed
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::replay::frame::parse_frames;
    use crate::replay::{RecordActor, record_episode};

    /// How many pairs of `labels` overlap and how many labels reach outside `bounds`.
    fn label_faults(labels: &[LabelBox], bounds: &LabelBox) -> (usize, usize) {
        let mut overlaps = 0;
        for (k, a) in labels.iter().enumerate() {
            overlaps += labels[k + 1..].iter().filter(|b| a.overlap(b) > 0.0).count();
        }
        let outside = labels.iter().filter(|b| b.clamped(bounds) != **b).count();
        (overlaps, outside)
    }

    fn episode(env: &str) -> ReplayEpisode {
        let mut v =
            grdc_envs::make(env, &toml::Table::new(), 1, 5, grdc_envs::rng::domain::EVAL_ENV)
                .unwrap();
        let policy = v.scripted_policies().first().copied().unwrap_or("random");
        record_episode(v.as_mut(), RecordActor::Scripted(policy), 0, 5).unwrap()
    }

    fn labels(entries: &[LegendEntry]) -> Vec<&str> {
        entries.iter().map(|e| e.label.as_str()).collect()
    }

    #[test]
    fn obstacles_and_landmarks_are_drawn_beneath_the_agents() {
        let kinds = ["predator", "predator", "prey", "obstacle", "landmark", "obstacle"];
        assert_eq!(draw_order(&kinds), vec![3, 4, 5, 0, 1, 2]);
        assert_eq!(draw_order(&["agent", "agent"]), vec![0, 1]);
    }

    /// Agents are discs; the other side is a diamond with an outline, whatever the role
    /// colours of the agents.
    #[test]
    fn the_other_side_has_its_own_marker() {
        for kind in ["predator", "agent", "ally"] {
            assert_eq!(kind_style(kind).shape, Shape::Disc, "{kind}");
        }
        for kind in ["prey", "enemy"] {
            let s = kind_style(kind);
            assert_eq!((s.shape, s.outline), (Shape::Diamond, Some(BLACK)), "{kind}");
        }
        assert_eq!(kind_style("landmark").shape, Shape::Ring);
    }

    /// Predator-prey with roles: one entry per role in the role palette, the predators'
    /// marker hollow (their fill is their role), prey and obstacles as drawn; nothing says
    /// "predator red".
    #[test]
    fn the_legend_says_what_a_role_coloured_predator_prey_episode_draws() {
        let mut ep = episode("pp3");
        let t = ep.frames.len();
        ep.roles = Some((0..t).map(|s| vec![Some(0), Some(2), Some((s % 2) as u32 + 7)]).collect());
        let frames = parse_frames(&ep.frames).unwrap();
        let l = legend(&ep, &frames);
        let names = labels(&l);
        for want in
            ["role 0", "role 2", "role 7", "role 8", "predator (fill: role)", "prey", "obstacle"]
        {
            assert!(names.contains(&want), "{want} missing from {names:?}");
        }
        assert!(!names.contains(&"predator"), "{names:?}");
        let role0 = l.iter().find(|e| e.label == "role 0").unwrap();
        assert_eq!(role0.swatch.fill, Some(role_colour(0)));
        assert_eq!(role_colour(0), Rgb(0x1f, 0x77, 0xb4), "the analyse figures' role 0");
        let prey = l.iter().find(|e| e.label == "prey").unwrap();
        assert_eq!(prey.swatch.shape, Shape::Diamond);
        // Without roles the predators are red discs.
        ep.roles = None;
        let names = legend(&ep, &frames).into_iter().map(|e| e.label).collect::<Vec<_>>();
        assert!(
            names.contains(&"predator".to_string()) && !names.iter().any(|n| n.starts_with("role"))
        );
    }

    /// Roles past the palette share one legend entry, so a replay with thousands of role
    /// ids still draws a legend (and a GIF) of bounded size.
    #[test]
    fn roles_past_the_palette_share_one_legend_entry() {
        let mut ep = episode("pp3");
        let t = ep.frames.len();
        ep.roles =
            Some((0..t).map(|s| (0..3).map(|i| Some((s * 3 + i) as u32)).collect()).collect());
        let frames = parse_frames(&ep.frames).unwrap();
        let names: Vec<String> = legend(&ep, &frames).into_iter().map(|e| e.label).collect();
        let roles: Vec<&String> = names.iter().filter(|n| n.starts_with("role ")).collect();
        assert_eq!(roles.len(), MAX_ROLE_ENTRIES, "{names:?}");
        let more = format!("+{} more roles (colours repeat every 12)", 3 * t - MAX_ROLE_ENTRIES);
        assert!(names.contains(&more), "{names:?}");
        assert!(super::super::gif::replay_gif(&ep).is_ok());
    }

    #[test]
    fn a_smac_legend_names_sides_lines_bars_and_unit_types() {
        let ep = episode("protoss_5_vs_5");
        let frames = parse_frames(&ep.frames).unwrap();
        let l = legend(&ep, &frames);
        let names = labels(&l);
        for want in ["ally", "enemy", "ally attack", "health", "shield"] {
            assert!(names.contains(&want), "{want} missing from {names:?}");
        }
        assert!(names.iter().any(|n| n.starts_with("colossus ")), "{names:?}");
        let enemy = l.iter().find(|e| e.label == "enemy").unwrap();
        assert_eq!(enemy.swatch.shape, Shape::Diamond);
    }

    /// Labels of marks that crowd one spot, or sit at the edge, stay apart and inside.
    #[test]
    fn labels_stay_inside_and_apart() {
        let bounds = LabelBox { x: 0.0, y: 0.0, w: 200.0, h: 200.0 };
        let mark = |x: f64, y: f64| LabelBox { x: x - 5.0, y: y - 5.0, w: 10.0, h: 10.0 };
        let marks = [mark(100.0, 100.0), mark(102.0, 101.0), mark(98.0, 99.0), mark(197.0, 2.0)];
        let sizes = [(12.0, 10.0); 4];
        let placed = place_labels(&marks, &sizes, &bounds);
        assert_eq!(label_faults(&placed, &bounds), (0, 0), "{placed:?}");
        // The old placement (right of the mark, whatever is there) overlapped and clipped.
        let naive: Vec<LabelBox> = marks
            .iter()
            .map(|m| LabelBox { x: m.x + m.w + 2.0, y: m.y, w: 12.0, h: 10.0 })
            .collect();
        assert_ne!(label_faults(&naive, &bounds), (0, 0));
    }
}
