//! Controllers of the enemy side.
//!
//! SMACv2's enemies are standard SC2 units driven by a map trigger; the engine itself gives
//! them SC2's idle auto-acquisition. An [`Opponent`] issues orders at the start of every game
//! loop and says whether its units auto-acquire, so other controllers can be added.

use super::Smac;
use super::engine::dist;
use super::params::OpponentKind;
use super::state::{NO_UNIT, ORDER_IDLE, Order, SmacState};
use crate::rng::EnvRng;

/// A controller of the enemy units.
pub trait Opponent: Send + Sync {
    /// Name (as in the `opponent` parameter).
    fn name(&self) -> &'static str;

    /// Issue orders to enemy units before loop `loop_in_step` (0..step_mul) is simulated.
    fn issue_orders(&self, env: &Smac, st: &mut SmacState, loop_in_step: u32, rng: &mut EnvRng);

    /// Whether idle enemy units acquire targets by themselves (SC2 "Offensive" acquire
    /// level; medivacs auto-heal).
    fn auto_acquire(&self) -> bool;
}

/// SMACv2's map trigger (`MapScript.galaxy`): once every `step_mul` loops, at a fixed phase,
/// every living enemy without an order is ordered to attack the closest living ally over the
/// whole map. The order fails (the unit stays idle) when the unit cannot target that ally —
/// a medivac has no weapon, ground-only weapons cannot hit a medivac.
#[derive(Debug, Clone, Copy)]
pub struct Sc2Trigger {
    /// Loop of the step on which the trigger fires.
    pub phase: u32,
}

impl Opponent for Sc2Trigger {
    fn name(&self) -> &'static str {
        "sc2_trigger"
    }

    fn issue_orders(&self, env: &Smac, st: &mut SmacState, loop_in_step: u32, _rng: &mut EnvRng) {
        // The trigger fires in the tick that contains loop `phase` of the step.
        let tick = env.params().tick_loops;
        if loop_in_step != self.phase - self.phase % tick {
            return;
        }
        for e in env.n..env.n + env.m {
            if !st.alive[e] || st.ord_kind[e] != ORDER_IDLE {
                continue;
            }
            let mut best = NO_UNIT;
            let mut best_d = f32::INFINITY;
            for a in 0..env.n {
                if st.alive[a] {
                    let d = dist(st, e, a);
                    if d < best_d {
                        best_d = d;
                        best = a as u16;
                    }
                }
            }
            if best != NO_UNIT && env.unit(st, e).can_target(env.unit(st, usize::from(best))) {
                st.set_order(e, Order::Attack { target: best });
            }
        }
    }

    fn auto_acquire(&self) -> bool {
        true
    }
}

/// Enemies that never act.
#[derive(Debug, Clone, Copy)]
pub struct Passive;

impl Opponent for Passive {
    fn name(&self) -> &'static str {
        "passive"
    }

    fn issue_orders(&self, _: &Smac, _: &mut SmacState, _: u32, _: &mut EnvRng) {}

    fn auto_acquire(&self) -> bool {
        false
    }
}

/// The controller named by `kind`.
pub fn make_opponent(kind: OpponentKind, phase: u32) -> Box<dyn Opponent> {
    match kind {
        OpponentKind::Sc2Trigger => Box::new(Sc2Trigger { phase }),
        OpponentKind::Passive => Box::new(Passive),
    }
}
