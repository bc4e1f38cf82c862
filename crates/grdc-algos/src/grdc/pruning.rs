//! Dynamic prototype pruning, eq. (6) and spec §3.
//!
//! ```text
//! (P1) u_k = Σ_{(b,n) ∈ D} q_{b,n,k}                 usage over the update's agent-steps D
//! (P2) prune k (active) if u_k < κ·|D|               least-used first, never below min_roles
//! ```
//! (P2) is the rule of the paper's Algorithm 1 (line 13); its eq. (6) keeps `u_k > η_min`,
//! which differs only at `u_k = κ·|D|` exactly (kept here).
//! Usage is accumulated in fixed point (`2^-24` units) so that the sum over data-parallel
//! shards does not depend on their completion order.

use std::sync::Mutex;

use serde::{Deserialize, Serialize};

/// Fixed-point unit of the usage accumulator.
const UNIT: f64 = (1u64 << 24) as f64;

/// One pruning pass that removed prototypes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PruneEvent {
    /// Update index (1-based) after which the pass ran.
    pub update: u64,
    /// Prototypes removed.
    pub pruned: Vec<usize>,
    /// Usage fraction `u_k / |D|` of every prototype (0 for inactive ones).
    pub usage: Vec<f64>,
    /// Active prototypes after the pass.
    pub active: Vec<usize>,
}

/// The active set and the pruning history (checkpointed).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PruneState {
    /// Active flag of every prototype.
    pub active: Vec<bool>,
    /// Update index of the last pruning pass (0 = none yet).
    pub last_pass: u64,
    /// Every pass that removed something.
    pub events: Vec<PruneEvent>,
}

/// Options of [`PruneState::pass`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PruneRule {
    /// `κ`.
    pub kappa: f64,
    /// Warm-up in updates.
    pub start: u64,
    /// Minimum updates between passes.
    pub every: u64,
    /// Floor of active prototypes.
    pub min_roles: usize,
}

impl PruneState {
    /// All `k` prototypes active.
    pub fn new(k: usize) -> Self {
        Self { active: vec![true; k], last_pass: 0, events: Vec::new() }
    }

    /// Number of active prototypes.
    pub fn num_active(&self) -> usize {
        self.active.iter().filter(|&&a| a).count()
    }

    /// Active flags as `f32` (1 = active).
    pub fn mask(&self) -> Vec<f32> {
        let mut m = Vec::new();
        self.mask_into(&mut m);
        m
    }

    /// [`PruneState::mask`] into a reused buffer.
    pub fn mask_into(&self, out: &mut Vec<f32>) {
        out.clear();
        out.extend(self.active.iter().map(|&a| f32::from(u8::from(a))));
    }

    /// A pruning pass after update `update` with usages `u [K]` over `count = |D|`
    /// agent-steps, eq. (P2). Returns the event when something was pruned.
    pub fn pass(
        &mut self,
        update: u64,
        usage: &[f64],
        count: f64,
        rule: PruneRule,
    ) -> Option<PruneEvent> {
        if update < rule.start || count <= 0.0 {
            return None;
        }
        if self.last_pass > 0 && update - self.last_pass < rule.every {
            return None;
        }
        self.last_pass = update;
        let frac: Vec<f64> = usage
            .iter()
            .zip(&self.active)
            .map(|(&u, &a)| if a { u / count } else { 0.0 })
            .collect();
        let mut cand: Vec<usize> =
            (0..self.active.len()).filter(|&k| self.active[k] && frac[k] < rule.kappa).collect();
        cand.sort_by(|&a, &b| frac[a].total_cmp(&frac[b]).then(a.cmp(&b)));
        let room = self.num_active().saturating_sub(rule.min_roles);
        cand.truncate(room);
        if cand.is_empty() {
            return None;
        }
        cand.sort_unstable();
        for &k in &cand {
            self.active[k] = false;
        }
        let ev = PruneEvent {
            update,
            pruned: cand,
            usage: frac,
            active: (0..self.active.len()).filter(|&k| self.active[k]).collect(),
        };
        self.events.push(ev.clone());
        Some(ev)
    }
}

/// Order-independent usage accumulator shared by concurrent shard evaluations.
#[derive(Debug, Default)]
pub struct UsageAccumulator {
    inner: Mutex<(Vec<u64>, u64)>,
}

impl UsageAccumulator {
    /// Add per-prototype usages `u [K]` over `count` weighted agent-steps.
    pub fn add(&self, usage: &[f64], count: f64) {
        let mut g = self.inner.lock().expect("usage lock");
        if g.0.len() < usage.len() {
            g.0.resize(usage.len(), 0);
        }
        for (acc, &u) in g.0.iter_mut().zip(usage) {
            *acc += (u.max(0.0) * UNIT).round() as u64;
        }
        g.1 += (count.max(0.0) * UNIT).round() as u64;
    }

    /// Take the sums `(u [K], |D|)` and reset.
    pub fn take(&self, k: usize) -> (Vec<f64>, f64) {
        let mut g = self.inner.lock().expect("usage lock");
        let mut u: Vec<f64> = g.0.iter().map(|&x| x as f64 / UNIT).collect();
        u.resize(k, 0.0);
        let c = g.1 as f64 / UNIT;
        g.0.iter_mut().for_each(|x| *x = 0);
        g.1 = 0;
        (u, c)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const RULE: PruneRule = PruneRule { kappa: 0.1, start: 3, every: 2, min_roles: 2 };

    #[test]
    fn prunes_exactly_the_prototypes_under_kappa() {
        let mut s = PruneState::new(5);
        // |D| = 100: threshold 10. Usages 50, 9.9, 10, 30, 0.1.
        let u = [50.0, 9.9, 10.0, 30.0, 0.1];
        assert!(s.pass(2, &u, 100.0, RULE).is_none(), "warm-up");
        let ev = s.pass(3, &u, 100.0, RULE).expect("prune");
        assert_eq!(ev.pruned, vec![1, 4]);
        assert_eq!(ev.active, vec![0, 2, 3]);
        assert_eq!(s.mask(), vec![1.0, 0.0, 1.0, 1.0, 0.0]);
        // Interval: the next pass may run at update 5 at the earliest.
        assert!(s.pass(4, &[50.0, 0.0, 1.0, 1.0, 0.0], 100.0, RULE).is_none());
        assert_eq!(s.num_active(), 3);
    }

    #[test]
    fn never_below_the_floor_and_least_used_go_first() {
        let mut s = PruneState::new(4);
        let ev = s.pass(10, &[1.0, 3.0, 2.0, 0.5], 100.0, RULE).expect("prune");
        assert_eq!(ev.pruned, vec![0, 3], "keeps the two most used");
        assert_eq!(s.num_active(), 2);
        assert!(s.pass(20, &[0.0, 0.0, 0.0, 0.0], 100.0, RULE).is_none());
        assert_eq!(s.num_active(), 2);
    }

    #[test]
    fn accumulator_is_order_independent() {
        let parts = [[0.1f64, 0.3], [0.7, 1e-7], [0.2, 0.9]];
        let (a, b) = (UsageAccumulator::default(), UsageAccumulator::default());
        for p in &parts {
            a.add(p, 1.0);
        }
        for p in parts.iter().rev() {
            b.add(p, 1.0);
        }
        assert_eq!(a.take(2), b.take(2));
        assert_eq!(a.take(2), (vec![0.0, 0.0], 0.0), "take resets");
    }

    #[test]
    fn a_pass_runs_again_exactly_every_updates_after_the_last() {
        let mut s = PruneState::new(5);
        // |D| = 100, κ = 0.1: prototypes 1 and 4 (usage 0) go at update 3.
        let u = [50.0, 0.0, 30.0, 20.0, 0.0];
        assert_eq!(s.pass(3, &u, 100.0, RULE).expect("prune").pruned, vec![1, 4]);
        assert_eq!(s.last_pass, 3);
        // Prototype 2 now falls under κ (1 < 10); room above min_roles = 2 is one.
        let u = [50.0, 0.0, 1.0, 49.0, 0.0];
        // Update 4: 4 − 3 = 1 < every = 2, no pass (and the interval does not restart).
        assert!(s.pass(4, &u, 100.0, RULE).is_none());
        assert_eq!(s.last_pass, 3);
        assert_eq!(s.num_active(), 3);
        // Update 5: 5 − 3 = 2 = every, the pass runs and prunes prototype 2.
        let ev = s.pass(5, &u, 100.0, RULE).expect("a pass at exactly `every` updates later");
        assert_eq!(ev.update, 5);
        assert_eq!(ev.pruned, vec![2]);
        assert_eq!(ev.active, vec![0, 3]);
        assert_eq!(s.last_pass, 5);
    }

    #[test]
    fn the_first_pass_runs_at_the_end_of_the_warm_up_however_long_the_interval() {
        // start 1 < every 5: no pass has run yet, so update 1 passes (10 / 100 = κ stays);
        // the next may run at update 6 = 1 + 5.
        let rule = PruneRule { kappa: 0.1, start: 1, every: 5, min_roles: 1 };
        let mut s = PruneState::new(3);
        let ev = s.pass(1, &[90.0, 10.0, 0.0], 100.0, rule).expect("the first pass");
        assert_eq!(ev.pruned, vec![2]);
        assert!(s.pass(5, &[95.0, 5.0, 0.0], 100.0, rule).is_none(), "5 − 1 < 5");
        assert_eq!(s.pass(6, &[95.0, 5.0, 0.0], 100.0, rule).expect("update 6").pruned, vec![1]);
    }
}
