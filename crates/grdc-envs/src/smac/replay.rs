//! Replay frames: one JSON object per step for drawing episodes.

use serde_json::{Value, json};

use super::Smac;
use super::state::SmacState;

impl Smac {
    /// JSON frame of the current state: step, outcome, every unit (side, type, position,
    /// health, shield, energy, cooldown, order) and the combat events of the last step
    /// (`[game_loop, kind, src, dst, amount]` — who attacked or healed whom).
    pub(crate) fn frame(&self, st: &SmacState) -> Value {
        let units: Vec<Value> = (0..self.n + self.m)
            .map(|u| {
                json!({
                    "id": u,
                    "side": if u < self.n { "ally" } else { "enemy" },
                    "type": st.kind[u].name(),
                    "x": st.x[u],
                    "y": st.y[u],
                    "radius": self.unit(st, u).radius,
                    "health": st.health[u],
                    "health_max": self.unit(st, u).health,
                    "shield": st.shield[u],
                    "energy": st.energy[u],
                    "cooldown": st.cooldown[u],
                    "alive": st.alive[u],
                    "order": st.order(u),
                    "last_action": if u < self.n && st.last_action[u] != u32::MAX {
                        Some(st.last_action[u])
                    } else {
                        None
                    },
                })
            })
            .collect();
        let events: Vec<Value> = st
            .events
            .iter()
            .map(|e| json!([e.game_loop, e.kind, e.src, e.dst, e.amount]))
            .collect();
        json!({
            "env": self.spec.name,
            "step": st.step,
            "game_loop": st.game_loop,
            "outcome": st.outcome,
            "map_size": super::engine::MAP_SIZE,
            "n_allies": self.n,
            "n_enemies": self.m,
            "units": units,
            "events": events,
            "events_dropped": st.events_dropped,
        })
    }
}
