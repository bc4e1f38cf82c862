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
