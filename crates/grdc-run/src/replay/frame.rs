//! The fields of a replay frame (`VecEnvApi::replay_frame`) that the page and the GIF draw,
//! read and checked: [`parse_frames`] is part of [`super::ReplayEpisode::validate`], so an
//! episode file that passes draws without indexing out of range or looping without end.

use serde::Deserialize;
use serde_json::Value;

/// The largest unit id a frame may hold (SMAC scenarios have at most 43 units).
pub(crate) const MAX_UNIT_ID: usize = 1 << 16;
/// The largest magnitude of a coordinate, a radius or a vision radius, env units (the maps
/// are 2 × 2 or 32 × 32): the drawing scales by them.
pub(crate) const MAX_EXTENT: f64 = 1e6;

/// A particle entity of a frame.
#[derive(Deserialize)]
pub(crate) struct Entity {
    pub(crate) kind: String,
    pub(crate) x: f64,
    pub(crate) y: f64,
    #[serde(default)]
    pub(crate) size: Option<f64>,
}

/// A combat unit of a frame.
#[derive(Deserialize)]
pub(crate) struct Unit {
    pub(crate) id: usize,
    pub(crate) side: String,
    #[serde(rename = "type", default)]
    pub(crate) kind: String,
    pub(crate) x: f64,
    pub(crate) y: f64,
    #[serde(default)]
    pub(crate) radius: Option<f64>,
    pub(crate) health: f64,
    pub(crate) health_max: f64,
    #[serde(default)]
    pub(crate) shield: f64,
    pub(crate) alive: bool,
}

/// The fields of a `replay_frame` the drawing reads.
#[derive(Deserialize)]
pub(crate) struct Frame {
    #[serde(default)]
    pub(crate) entities: Vec<Entity>,
    #[serde(default)]
    pub(crate) units: Option<Vec<Unit>>,
    #[serde(default)]
    pub(crate) vision_radius: Option<f64>,
    /// `[game_loop, kind, src, dst, amount]`.
    #[serde(default)]
    pub(crate) events: Vec<(u64, String, usize, usize, f64)>,
}

/// A position and radius in env units.
pub(crate) struct Item {
    pub(crate) x: f64,
    pub(crate) y: f64,
    pub(crate) r: f64,
}

impl Frame {
    /// Every drawn item's position and radius.
    pub(crate) fn items(&self) -> Vec<Item> {
        match &self.units {
            Some(units) => {
                units.iter().map(|u| Item { x: u.x, y: u.y, r: u.radius.unwrap_or(0.5) }).collect()
            }
            None => self
                .entities
                .iter()
                .map(|e| Item { x: e.x, y: e.y, r: e.size.unwrap_or(0.05) })
                .collect(),
        }
    }

    /// The checks of [`parse_frames`] on one frame.
    fn check(&self) -> Result<(), String> {
        let coordinate = |what: &str, v: f64| {
            if v.is_finite() && v.abs() <= MAX_EXTENT {
                Ok(())
            } else {
                Err(format!("{what} {v} is not a finite coordinate within ±{MAX_EXTENT}"))
            }
        };
        let extent = |what: &str, v: f64| {
            if v.is_finite() && (0.0..=MAX_EXTENT).contains(&v) {
                Ok(())
            } else {
                Err(format!("{what} {v} is not in [0, {MAX_EXTENT}]"))
            }
        };
        for (k, e) in self.entities.iter().enumerate() {
            coordinate(&format!("entity {k}: x"), e.x)?;
            coordinate(&format!("entity {k}: y"), e.y)?;
            e.size.map_or(Ok(()), |s| extent(&format!("entity {k}: size"), s))?;
        }
        for (k, u) in self.units.iter().flatten().enumerate() {
            if u.id >= MAX_UNIT_ID {
                return Err(format!("unit {k}: id {} is not below {MAX_UNIT_ID}", u.id));
            }
            coordinate(&format!("unit {k}: x"), u.x)?;
            coordinate(&format!("unit {k}: y"), u.y)?;
            u.radius.map_or(Ok(()), |r| extent(&format!("unit {k}: radius"), r))?;
            for (what, v) in
                [("health", u.health), ("health_max", u.health_max), ("shield", u.shield)]
            {
                if !v.is_finite() {
                    return Err(format!("unit {k}: {what} {v} is not finite"));
                }
            }
        }
        // Any non-negative radius: a ring larger than the view is not drawn.
        if let Some(r) = self.vision_radius.filter(|r| !(r.is_finite() && *r >= 0.0)) {
            return Err(format!("vision_radius {r} is not a finite number ≥ 0"));
        }
        for (k, e) in self.events.iter().enumerate() {
            if e.2 >= MAX_UNIT_ID || e.3 >= MAX_UNIT_ID {
                return Err(format!(
                    "event {k}: units {} and {} of at most {MAX_UNIT_ID}",
                    e.2, e.3
                ));
            }
        }
        Ok(())
    }
}

/// Read every frame as [`Frame`] and check it: an object with the fields above, every
/// coordinate finite and within [`MAX_EXTENT`], sizes and unit radii in `[0, MAX_EXTENT]`, a
/// vision radius finite and `≥ 0`, unit
/// ids below [`MAX_UNIT_ID`], and the same kind of frame throughout (units in every frame
/// or in none). The error names the frame.
pub(crate) fn parse_frames(frames: &[Value]) -> Result<Vec<Frame>, String> {
    let parsed: Vec<Frame> = frames
        .iter()
        .enumerate()
        .map(|(t, v)| {
            let f = Frame::deserialize(v).map_err(|e| format!("frame {t}: {e}"))?;
            f.check().map_err(|e| format!("frame {t}: {e}"))?;
            Ok(f)
        })
        .collect::<Result<_, String>>()?;
    let combat = parsed.first().is_some_and(|f| f.units.is_some());
    if let Some(t) = parsed.iter().position(|f| f.units.is_some() != combat) {
        let (with, without) = if combat { (0, t) } else { (t, 0) };
        return Err(format!(
            "frame {with} has `units` and frame {without} has none: an episode has one kind of \
             frame"
        ));
    }
    Ok(parsed)
}

/// The identity of a particle entity: what every frame lists in one order.
#[derive(Deserialize, PartialEq)]
struct EntityId {
    kind: String,
    id: u64,
}

/// The fields of a particle frame that place it in its episode.
#[derive(Deserialize)]
struct ParticleHeader {
    task: String,
    t: u64,
    entities: Vec<EntityId>,
}

/// The identity of a combat unit.
#[derive(Deserialize, PartialEq)]
struct UnitId {
    id: usize,
    side: String,
    #[serde(rename = "type")]
    kind: String,
}

/// The fields of a SMAC frame that place it in its episode.
#[derive(Deserialize)]
struct CombatHeader {
    env: String,
    step: u64,
    n_allies: usize,
    n_enemies: usize,
    units: Vec<UnitId>,
}

/// What the frames of an episode say about the env they come from ([`check_identity`]).
#[derive(Debug, Clone, PartialEq, Eq)]
pub(crate) enum FrameSource {
    /// Particle frames: the task (`cooperative_navigation`, `predator_prey`) and the number
    /// of entities.
    Particle {
        /// `task` of every frame.
        task: String,
        /// Entities per frame.
        entities: usize,
    },
    /// SMAC frames: the scenario and its team sizes.
    Combat {
        /// `env` of every frame.
        env: String,
        /// Allied units (the agents).
        allies: usize,
        /// Enemy units.
        enemies: usize,
    },
}

/// `kind id` of an entity, for errors.
fn entity(e: &EntityId) -> String {
    format!("`{}` {}", e.kind, e.id)
}

/// Check what `replay_frame` always writes and [`parse_frames`] does not read: frame `t`
/// is step `t` (`t` of a particle frame, `step` of a SMAC frame); every frame lists every
/// entity or unit, in the same order, each once (a particle entity is its `kind` and `id`; a
/// unit is its `id`, `side` and `type`, unit `k` has id `k` and the first `n_allies` are the
/// allies); one task or scenario and one pair of team sizes throughout. Call after
/// [`parse_frames`] (one kind of frame throughout); the error names the frame.
pub(crate) fn check_identity(frames: &[Value]) -> Result<FrameSource, String> {
    let combat = frames.first().is_some_and(|f| f.get("units").is_some());
    if combat {
        let mut first: Option<CombatHeader> = None;
        for (t, v) in frames.iter().enumerate() {
            let f = CombatHeader::deserialize(v).map_err(|e| format!("frame {t}: {e}"))?;
            if f.step != t as u64 {
                return Err(format!("frame {t}: `step` is {}: frame t holds step t", f.step));
            }
            if f.units.len() != f.n_allies + f.n_enemies {
                return Err(format!(
                    "frame {t}: {} units for {} allies and {} enemies",
                    f.units.len(),
                    f.n_allies,
                    f.n_enemies
                ));
            }
            for (k, u) in f.units.iter().enumerate() {
                let side = if k < f.n_allies { "ally" } else { "enemy" };
                if u.id != k || u.side != side {
                    return Err(format!(
                        "frame {t}: unit {k} is {} {}, expected {side} {k} (units are listed \
                         by id, allies first)",
                        u.side, u.id
                    ));
                }
            }
            match &first {
                None => first = Some(f),
                Some(f0) => {
                    if f.env != f0.env {
                        return Err(format!(
                            "frame {t}: `env` is `{}`, frame 0's is `{}`",
                            f.env, f0.env
                        ));
                    }
                    if (f.n_allies, f.n_enemies) != (f0.n_allies, f0.n_enemies) {
                        return Err(format!(
                            "frame {t}: {} allies and {} enemies, frame 0 has {} and {}",
                            f.n_allies, f.n_enemies, f0.n_allies, f0.n_enemies
                        ));
                    }
                    if let Some((k, (u, u0))) =
                        f.units.iter().zip(&f0.units).enumerate().find(|(_, (u, u0))| u != u0)
                    {
                        return Err(format!(
                            "frame {t}: unit {k} is a `{}`, in frame 0 a `{}`",
                            u.kind, u0.kind
                        ));
                    }
                }
            }
        }
        let f0 = first.ok_or("no frames")?;
        return Ok(FrameSource::Combat { env: f0.env, allies: f0.n_allies, enemies: f0.n_enemies });
    }
    let mut first: Option<ParticleHeader> = None;
    for (t, v) in frames.iter().enumerate() {
        let f = ParticleHeader::deserialize(v).map_err(|e| format!("frame {t}: {e}"))?;
        if f.t != t as u64 {
            return Err(format!("frame {t}: `t` is {}: frame t holds step t", f.t));
        }
        let mut ids: Vec<(&str, u64, usize)> =
            f.entities.iter().enumerate().map(|(k, e)| (e.kind.as_str(), e.id, k)).collect();
        ids.sort_unstable();
        if let Some(w) = ids.windows(2).find(|w| (w[0].0, w[0].1) == (w[1].0, w[1].1)) {
            return Err(format!(
                "frame {t}: entities {} and {} are both {}",
                w[0].2,
                w[1].2,
                entity(&f.entities[w[0].2])
            ));
        }
        match &first {
            None => first = Some(f),
            Some(f0) => {
                if f.task != f0.task {
                    return Err(format!(
                        "frame {t}: `task` is `{}`, frame 0's is `{}`",
                        f.task, f0.task
                    ));
                }
                if f.entities.len() != f0.entities.len() {
                    let (more, less, has, lacks) = if f.entities.len() > f0.entities.len() {
                        (&f.entities, &f0.entities, t, 0)
                    } else {
                        (&f0.entities, &f.entities, 0, t)
                    };
                    // Each frame's entities are distinct: the longer list has one the shorter
                    // lacks.
                    let extra = more.iter().find(|e| !less.contains(e)).unwrap_or(&more[0]);
                    return Err(format!(
                        "frame {t}: {} entities, frame 0 has {}: {} is in frame {has} and not \
                         in frame {lacks} (every frame lists every entity)",
                        f.entities.len(),
                        f0.entities.len(),
                        entity(extra)
                    ));
                }
                if let Some((k, (e, e0))) =
                    f.entities.iter().zip(&f0.entities).enumerate().find(|(_, (e, e0))| e != e0)
                {
                    return Err(format!(
                        "frame {t}: entity {k} is {}, in frame 0 {} (every frame lists every \
                         entity, in one order)",
                        entity(e),
                        entity(e0)
                    ));
                }
            }
        }
    }
    let f0 = first.ok_or("no frames")?;
    Ok(FrameSource::Particle { task: f0.task, entities: f0.entities.len() })
}
