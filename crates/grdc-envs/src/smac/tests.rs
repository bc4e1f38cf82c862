//! Mechanics tests with hand-computed expectations.

use super::*;
use crate::rng::stream;

type Spawn = (UnitKind, f32, f32);

/// An env with the given units placed by hand (allies first), full health, no orders.
fn arena(race: Race, allies: &[Spawn], enemies: &[Spawn], opp: OpponentKind) -> (Smac, SmacState) {
    let mut p = SmacParams::preset(race, allies.len(), enemies.len());
    p.opponent = opp;
    arena_with(p, allies, enemies)
}

fn arena_with(p: SmacParams, allies: &[Spawn], enemies: &[Spawn]) -> (Smac, SmacState) {
    let env = Smac::new("test", p).unwrap();
    let mut st = env.blank_state();
    for (i, (k, x, y)) in allies.iter().chain(enemies).enumerate() {
        st.kind[i] = *k;
        st.x[i] = *x;
        st.y[i] = *y;
    }
    env.init_units(&mut st);
    st.max_reward = env.max_reward(&st);
    st.spot_flags.fill(1);
    (env, st)
}

fn rng() -> EnvRng {
    stream(11, 0, 0)
}

fn close(a: f32, b: f32) -> bool {
    (a - b).abs() < 1e-4
}

const P: OpponentKind = OpponentKind::Passive;
const TRIGGER: OpponentKind = OpponentKind::Sc2Trigger;
use UnitKind::*;

#[test]
fn marine_hit_and_cooldown_with_jitter() {
    // Marine vs marine 4 apart: gap 3.25 ≤ 5 → fires in loop 0: 45 − 6 = 39.
    let (env, mut st) = arena(Race::Terran, &[(Marine, 10.0, 10.0)], &[(Marine, 14.0, 10.0)], P);
    let mut r = rng();
    env.step(&mut st, &[6], &mut r);
    assert!(close(st.health[1], 39.0), "{}", st.health[1]);
    // Cooldown set to 13.77 + U[-1, 2) at loop 0, then 7 ticks: [5.77, 8.77).
    assert!(st.cooldown[0] >= 5.77 && st.cooldown[0] < 8.78, "{}", st.cooldown[0]);
    // The whole jitter range is drawn: over 60 seeds about a third of the draws land in each
    // loop-wide third, U[-1, 0) → [5.77, 6.77), U[1, 2) → [7.77, 8.77) (these seeds: 19 and
    // 20; P(< 10 of 60) ≈ 1e-3). With U[-1, 1) none would exceed base + 1.
    let (mut low, mut high) = (0, 0);
    for seed in 0..60 {
        let (env, mut st) =
            arena(Race::Terran, &[(Marine, 10.0, 10.0)], &[(Marine, 14.0, 10.0)], P);
        env.step(&mut st, &[6], &mut stream(seed, 0, 0));
        let c = st.cooldown[0];
        assert!((5.77..8.78).contains(&c), "seed {seed}: {c}");
        low += usize::from(c < 6.77);
        high += usize::from(c > 7.78);
    }
    assert!(low >= 10 && high >= 10, "{low} draws below base, {high} above base + 1");
    // Over 100 steps (800 loops) the period is ceil(13.77 + j) ∈ {13, 14, 15, 16} loops.
    let mut s2 = st.clone();
    s2.health[1] = 1e6;
    let mut shots = 0;
    for _ in 0..100 {
        env.step(&mut s2, &[6], &mut r);
        shots += s2.events.iter().filter(|e| e.kind == EventKind::Shot).count();
    }
    assert!((800 / 16..=800 / 13 + 1).contains(&shots), "{shots}");
}

#[test]
fn simultaneous_shots_resolve_in_random_order_and_the_dead_do_not_fire() {
    // Two marines with 1 HP, both in range and ready in loop 0: one shot kills, the victim
    // does not fire back; which one survives is a fair coin of the per-loop order.
    let mut survivors = [0; 2];
    for seed in 0..40 {
        let (env, mut st) =
            arena(Race::Terran, &[(Marine, 10.0, 10.0)], &[(Marine, 14.0, 10.0)], P);
        (st.health[0], st.health[1]) = (1.0, 1.0);
        st.set_order(1, Order::Attack { target: 0 });
        env.step(&mut st, &[6], &mut stream(seed, 0, 0));
        let shots = st.events.iter().filter(|e| e.kind == EventKind::Shot).count();
        assert_eq!(shots, 1, "seed {seed}: the unit killed first fired");
        assert_ne!(st.alive[0], st.alive[1], "seed {seed}");
        survivors[usize::from(st.alive[1])] += 1;
    }
    assert!(survivors[0] >= 8 && survivors[1] >= 8, "{survivors:?}");
}

#[test]
fn armour_reduces_each_hit_and_min_damage_is_half() {
    // Marine 6 vs marauder armour 1 → 5.
    let (env, mut st) = arena(Race::Terran, &[(Marine, 10.0, 10.0)], &[(Marauder, 14.0, 10.0)], P);
    env.step(&mut st, &[6], &mut rng());
    assert!(close(st.health[1], 120.0));
    // A hit of 1 against armour 1 still does 0.5.
    env.hit(&mut st, 0, 1, 1.0, EventKind::Shot);
    assert!(close(st.health[1], 119.5));
}

#[test]
fn bonus_damage_shields_first_then_armour_on_overflow() {
    // Stalker 13 (+5 armored) vs stalker: 18 to shields, no armour on shields: 80 → 62.
    let (env, mut st) = arena(Race::Protoss, &[(Stalker, 10.0, 10.0)], &[(Stalker, 15.0, 10.0)], P);
    env.step(&mut st, &[6], &mut rng());
    assert!(close(st.shield[1], 62.0) && close(st.health[1], 80.0));
    // Shield 5 left: 18 − 5 = 13 overflow, − armour 1 = 12 → health 68.
    st.shield[1] = 5.0;
    env.hit(&mut st, 0, 1, 18.0, EventKind::Shot);
    assert!(close(st.shield[1], 0.0) && close(st.health[1], 68.0), "{}", st.health[1]);
}

#[test]
fn zealot_two_hits_each_through_shield_and_armour() {
    // Zealot vs zealot (touching): shield 4 left. Hit 1: 4 absorbed, 8 − 4 − 1 = 3 → 97.
    // Hit 2: 8 − 1 = 7 → 90.
    // (Recently hit: the delay holds the shield at 4 through the loop.)
    let (env, mut st) = arena(Race::Protoss, &[(Zealot, 10.0, 10.0)], &[(Zealot, 11.05, 10.0)], P);
    st.shield[1] = 4.0;
    st.shield_delay[1] = 100.0;
    env.step(&mut st, &[6], &mut rng());
    assert!(close(st.shield[1], 0.0) && close(st.health[1], 90.0), "{}", st.health[1]);
}

#[test]
fn melee_chases_into_range_then_hits() {
    // Zealot 2 apart: gap 1.0, range 0.1 → must close 0.9 at 2.25/16 per loop: 7 loops,
    // then fires in loop 8: shield 50 − 16 = 34.
    let (env, mut st) = arena(Race::Protoss, &[(Zealot, 10.0, 10.0)], &[(Zealot, 12.0, 10.0)], P);
    env.step(&mut st, &[6], &mut rng());
    assert!(close(st.x[0], 10.9), "{}", st.x[0]);
    assert!(close(st.shield[1], 34.0), "{}", st.shield[1]);
    // The order persists: the target walks away and is chased.
    st.x[1] = 15.0;
    st.cooldown[0] = 100.0;
    env.step(&mut st, &[0], &mut rng());
    assert!(close(st.x[0], 10.9 + 1.125), "{}", st.x[0]);
}

#[test]
fn firing_is_edge_to_edge_and_masks_are_centre_distance() {
    // Stalkers 7.2 apart: gap 5.95 ≤ 6 → can fire, but the mask (centre 7.2 > 6) says no.
    let (env, mut st) = arena(Race::Protoss, &[(Stalker, 10.0, 10.0)], &[(Stalker, 17.2, 10.0)], P);
    let mut avail = vec![0.0; env.layout().n_actions];
    env.write_avail(&st, 0, &mut avail);
    assert_eq!(avail[6], 0.0);
    st.set_order(0, Order::Attack { target: 1 });
    env.step(&mut st, &[0], &mut rng());
    assert!(close(st.shield[1], 62.0));
    assert!(close(st.x[0], 10.0), "did not move");
    st.x[1] = 16.0;
    env.write_avail(&st, 0, &mut avail);
    assert_eq!(avail[6], 1.0);
    // Melee units get permission at centre distance 2 (min_attack_range).
    let (env, st) = arena(Race::Zerg, &[(Zergling, 10.0, 10.0)], &[(Zergling, 12.0, 10.0)], P);
    env.write_avail(&st, 0, &mut avail);
    assert_eq!(avail[6], 1.0);
}

#[test]
fn move_orders_stop_and_dead_noop() {
    let (env, mut st) = arena(Race::Terran, &[(Marine, 10.0, 10.0)], &[(Marine, 30.0, 30.0)], P);
    env.step(&mut st, &[2], &mut rng());
    // North = +y, 2.25 cells/s · 0.5 s.
    assert!(close(st.y[0], 11.125) && close(st.x[0], 10.0));
    assert_eq!(st.order(0), Order::Move { x: 10.0, y: 12.0 });
    env.step(&mut st, &[5], &mut rng());
    assert!(close(st.x[0], 8.875));
    env.step(&mut st, &[1], &mut rng());
    assert_eq!(st.order(0), Order::Idle);
    assert!(close(st.x[0], 8.875));
    // A move order ends when the point is reached.
    st.set_order(0, Order::Move { x: 8.875, y: 11.5 });
    env.step(&mut st, &[0], &mut rng());
    assert_eq!(st.order(0), Order::Idle);
    assert!(close(st.y[0], 11.5));
    // Dead agents only have no-op.
    env.kill(&mut st, 0);
    let mut avail = vec![9.0; env.layout().n_actions];
    env.write_avail(&st, 0, &mut avail);
    assert_eq!(avail[0], 1.0);
    assert_eq!(avail.iter().sum::<f32>(), 1.0);
}

#[test]
fn move_mask_probes_one_cell_truncated() {
    let (env, mut st) = arena(Race::Terran, &[(Marine, 0.4, 31.2)], &[(Marine, 30.0, 30.0)], P);
    let mut avail = vec![0.0; env.layout().n_actions];
    env.write_avail(&st, 0, &mut avail);
    // N: int(32.2) = 32 out; S ok; E ok; W: int(-0.6) = 0 → allowed.
    assert_eq!(&avail[1..6], &[1.0, 0.0, 1.0, 1.0, 1.0]);
    st.x[0] = 0.0;
    st.y[0] = 30.0;
    env.write_avail(&st, 0, &mut avail);
    assert_eq!(avail[5], 0.0, "int(-1) = -1 is off the map");
}

#[test]
fn allies_never_auto_attack_enemies_do() {
    let (env, mut st) =
        arena(Race::Terran, &[(Marine, 10.0, 10.0)], &[(Marine, 13.0, 10.0)], TRIGGER);
    env.step(&mut st, &[1], &mut rng());
    assert!(close(st.health[1], 45.0), "the passive ally did not shoot");
    assert!(close(st.health[0], 39.0), "the enemy attacked the nearest ally");
    assert_eq!(st.order(1), Order::Attack { target: 0 });
}

#[test]
fn enemy_trigger_targets_nearest_and_retargets_on_death() {
    let allies = [(Marine, 10.0, 10.0), (Marine, 20.0, 10.0)];
    let (env, mut st) = arena(Race::Terran, &allies, &[(Marine, 22.0, 16.0)], TRIGGER);
    st.health[1] = 1000.0;
    env.step(&mut st, &[1, 1], &mut rng());
    assert_eq!(st.order(2), Order::Attack { target: 1 }, "nearest over the map");
    // Chasing: marine 2 walks toward ally 1 until in range (gap ≤ 5).
    env.kill(&mut st, 1);
    env.step(&mut st, &[1, 0], &mut rng());
    env.step(&mut st, &[1, 0], &mut rng());
    assert_eq!(st.order(2), Order::Attack { target: 0 });
}

#[test]
fn idle_enemy_auto_acquires_within_scan_range() {
    let (env, mut st) =
        arena(Race::Terran, &[(Marine, 10.0, 10.0)], &[(Marine, 15.0, 10.0)], TRIGGER);
    // Gap 4.25 ≤ 5: acquired by the engine in any loop, not only by the trigger.
    assert_eq!(env.acquire(&st, 1), Order::Attack { target: 0 });
    st.x[1] = 16.0; // gap 5.25 > 5
    assert_eq!(env.acquire(&st, 1), Order::Idle);
}

#[test]
fn idle_melee_enemy_acquires_at_the_scan_range_not_its_weapon_range() {
    // Zealot (range 0.1) 4.125 from a stalker: gap 4.125 − 0.625 − 0.5 = 3.0 > 0.1 but
    // ≤ max(0.1, 5) = 5 → acquired (it then walks in).
    let (env, mut st) =
        arena(Race::Protoss, &[(Stalker, 10.0, 10.0)], &[(Zealot, 14.125, 10.0)], TRIGGER);
    assert_eq!(env.acquire(&st, 1), Order::Attack { target: 0 });
    st.x[1] = 16.375; // gap 5.25 > 5
    assert_eq!(env.acquire(&st, 1), Order::Idle);
}

#[test]
fn ground_weapons_cannot_target_air() {
    let allies = [(Marauder, 10.0, 10.0), (Marine, 10.0, 12.0)];
    let (env, mut st) = arena(Race::Terran, &allies, &[(Medivac, 13.0, 10.0)], P);
    env.apply_actions(&mut st, &[6, 6]);
    assert_eq!(st.order(0), Order::Idle, "marauder cannot shoot the medivac");
    assert_eq!(st.order(1), Order::Attack { target: 2 });
    // An enemy zergling's trigger order on a nearest medivac fails too.
    let (env, mut st) = arena(
        Race::Terran,
        &[(Medivac, 10.0, 10.0), (Marine, 20.0, 20.0)],
        &[(Marauder, 12.0, 10.0)],
        TRIGGER,
    );
    env.step(&mut st, &[1, 1], &mut rng());
    assert_ne!(st.order(2), Order::Attack { target: 0 });
}

#[test]
fn medivac_heals_with_energy_and_stops_when_full() {
    let allies = [(Marine, 10.0, 10.0), (Medivac, 11.0, 11.0)];
    let (env, mut st) = arena(Race::Terran, &allies, &[(Marine, 30.0, 30.0)], P);
    st.health[0] = 20.0;
    // Heal action of the medivac on ally 0 = 6 + 0.
    env.step(&mut st, &[1, 6], &mut rng());
    // 8 loops × 9/16 = 4.5 HP; energy 50 + 8·0.5625/16 − 4.5/3.
    assert!(close(st.health[0], 24.5), "{}", st.health[0]);
    assert!(close(st.energy[1], 50.0 + 0.28125 - 1.5), "{}", st.energy[1]);
    st.health[0] = 44.0;
    env.step(&mut st, &[1, 0], &mut rng());
    assert!(close(st.health[0], 45.0));
    assert_eq!(st.order(1), Order::Idle);
    // Without energy only the trickle of regenerated energy heals: 3 · 8 · 0.5625/16.
    st.health[0] = 20.0;
    st.energy[1] = 0.0;
    env.step(&mut st, &[1, 6], &mut rng());
    assert!(close(st.health[0], 20.84375), "{}", st.health[0]);
    // Medivacs cannot heal medivacs (or themselves): heal slots of medivacs are masked.
    let mut avail = vec![0.0; env.layout().n_actions];
    env.write_avail(&st, 1, &mut avail);
    assert_eq!(avail[6], 1.0);
    assert_eq!(avail[7], 0.0);
}

#[test]
fn shields_regenerate_after_ten_seconds() {
    let (env, mut st) = arena(Race::Protoss, &[(Stalker, 10.0, 10.0)], &[(Stalker, 30.0, 30.0)], P);
    st.shield[0] = 50.0;
    st.shield_delay[0] = 160.0;
    for _ in 0..20 {
        env.step(&mut st, &[1], &mut rng());
    }
    assert!(close(st.shield[0], 50.0), "no regeneration during the delay");
    env.step(&mut st, &[1], &mut rng());
    assert!(close(st.shield[0], 51.0), "2 per game second: 8 loops = +1");
    // A hit restarts the delay.
    env.hit(&mut st, 1, 0, 1.0, EventKind::Shot);
    env.step(&mut st, &[1], &mut rng());
    assert!(close(st.shield[0], 50.0));
}

#[test]
fn zerg_regenerate_continuously() {
    let (env, mut st) = arena(Race::Zerg, &[(Zergling, 10.0, 10.0)], &[(Zergling, 30.0, 30.0)], P);
    st.health[0] = 20.0;
    env.step(&mut st, &[1], &mut rng());
    env.step(&mut st, &[1], &mut rng());
    assert!(close(st.health[0], 20.2734), "{}", st.health[0]);
}

#[test]
fn colossus_lance_splashes_along_a_perpendicular_segment() {
    let enemies = [
        (Zealot, 16.0, 10.0), // target
        (Zealot, 16.0, 11.1), // on the segment (offset 1.1 ≤ 1.4)
        (Zealot, 16.0, 13.0), // beyond the end: 3 − 1.4 > 0.5 + 0.15
        (Zealot, 17.5, 10.0), // behind the target: 1.5 > 0.65
    ];
    let (env, mut st) = arena(Race::Protoss, &[(Colossus, 10.0, 10.0)], &enemies, P);
    env.step(&mut st, &[6], &mut rng());
    // Two hits of 10 + 5 (light) on shields: 50 − 30 = 20.
    assert!(close(st.shield[1], 20.0), "{}", st.shield[1]);
    assert!(close(st.shield[2], 20.0), "{}", st.shield[2]);
    assert!(close(st.shield[3], 50.0));
    assert!(close(st.shield[4], 50.0));
}

#[test]
fn baneling_bursts_and_dies() {
    // The burst reaches the victim's edge: centre distance ≤ 2.2 + victim radius.
    let allies = [(Baneling, 10.0, 10.0), (Zergling, 9.0, 9.0)];
    let enemies = [
        (Zergling, 10.8, 10.0),  // target, gap 0.05 ≤ 0.25
        (Zergling, 12.4, 10.0),  // centre 2.4 > 2.2, but 2.4 ≤ 2.2 + 0.375
        (Zergling, 10.0, 7.3),   // 2.7 > 2.575
        (Hydralisk, 10.0, 12.7), // centre 2.7 > 2.2, but 2.7 ≤ 2.2 + 0.625
    ];
    let (env, mut st) = arena(Race::Zerg, &allies, &enemies, P);
    env.step(&mut st, &[6, 1], &mut rng());
    assert!(!st.alive[0], "the baneling died");
    assert!(close(st.health[1], 35.0), "no friendly fire");
    assert!(!st.alive[2] && !st.alive[3], "16 + 19 light kills zerglings");
    assert!(st.alive[4] && st.health[4] > 30.0);
    // Hydralisk (enemy, 90 HP) takes 35 (then regenerates in the remaining loops).
    let burst = st.events.iter().find(|e| e.dst == 5).unwrap();
    assert_eq!((burst.kind, burst.amount), (EventKind::Burst, 35.0));
    assert!(st.health[5] >= 55.0 && st.health[5] <= 55.0 + 0.2734 / 2.0);
}

#[test]
fn collisions_separate_ground_units_but_not_walkers_or_flyers() {
    let allies = [(Marine, 10.0, 10.0), (Marine, 10.3, 10.0)];
    let (env, mut st) = arena(Race::Terran, &allies, &[(Medivac, 10.1, 10.0)], P);
    env.separate(&mut st);
    assert!(close(st.x[1] - st.x[0], 0.75), "{}", st.x[1] - st.x[0]);
    assert!(close(st.x[0], 10.15 - 0.375));
    assert!(close(st.x[2], 10.1), "the medivac flies over");
    let (env, mut st) = arena(Race::Protoss, &[(Colossus, 10.0, 10.0)], &[(Zealot, 10.2, 10.0)], P);
    env.separate(&mut st);
    assert!(close(st.x[0], 10.0) && close(st.x[1], 10.2), "colossi walk over ground units");
    // The map edge clamps (no wall deaths).
    st.x[1] = -3.0;
    env.separate(&mut st);
    assert!(close(st.x[1], 0.0) && st.alive[1]);
}

#[test]
fn outcomes_win_loss_draw_and_terran_medivac_rule() {
    let (env, mut st) = arena(Race::Protoss, &[(Stalker, 1.0, 1.0)], &[(Stalker, 9.0, 9.0)], P);
    assert_eq!(env.battle_outcome(&st), Outcome::Running);
    env.kill(&mut st, 1);
    assert_eq!(env.battle_outcome(&st), Outcome::Won);
    env.kill(&mut st, 0);
    assert_eq!(env.battle_outcome(&st), Outcome::Draw);
    let allies = [(Marine, 1.0, 1.0), (Medivac, 2.0, 2.0)];
    let enemies = [(Marine, 20.0, 1.0), (Medivac, 20.0, 3.0)];
    let (env, mut st) = arena(Race::Terran, &allies, &enemies, P);
    env.kill(&mut st, 2);
    assert_eq!(env.battle_outcome(&st), Outcome::Won, "only an enemy medivac left");
    env.kill(&mut st, 0);
    assert_eq!(env.battle_outcome(&st), Outcome::Lost, "the loss rule fires first");
}

#[test]
fn reward_kill_win_and_scaling() {
    // One marine each; max_reward = 10 + 200 + 45 = 255.
    let (env, mut st) = arena(Race::Terran, &[(Marine, 10.0, 10.0)], &[(Marine, 14.0, 10.0)], P);
    assert!(close(st.max_reward, 255.0));
    st.health[1] = 5.0;
    let r = env.step(&mut st, &[6], &mut rng());
    // 5 HP + 10 kill + 200 win, scaled by 20/255.
    assert!(close(r.reward, 215.0 * 20.0 / 255.0), "{}", r.reward);
    assert!(r.terminated && r.won && !r.truncated);
    assert_eq!(st.outcome, Outcome::Won);
}

#[test]
fn reward_is_clipped_at_zero_by_regeneration() {
    let (env, mut st) = arena(Race::Zerg, &[(Zergling, 10.0, 10.0)], &[(Zergling, 30.0, 30.0)], P);
    st.health[1] = 20.0;
    let r = env.step(&mut st, &[1], &mut rng());
    assert_eq!(r.reward, 0.0);
    let mut p = SmacParams::preset(Race::Zerg, 1, 1);
    p.opponent = P;
    p.reward_only_positive = false;
    p.reward_scale = false;
    let (env, mut st) = arena_with(p, &[(Zergling, 10.0, 10.0)], &[(Zergling, 30.0, 30.0)]);
    st.health[1] = 20.0;
    let r = env.step(&mut st, &[1], &mut rng());
    assert!(close(r.reward, -0.2734 / 2.0), "{}", r.reward);
}

#[test]
fn reward_charges_ally_deaths_when_not_only_positive() {
    // The enemy zergling (gap 0.05 ≤ 0.1) kills the 1 HP ally in loop 0; the enemy is at
    // full health, so Δ_e = 0: r = −0.5 · (1 + 10) = −5.5 (defeat adds 0, no scaling).
    let mut p = SmacParams::preset(Race::Zerg, 1, 1);
    p.opponent = P;
    p.reward_only_positive = false;
    p.reward_scale = false;
    let (env, mut st) = arena_with(p, &[(Zergling, 10.0, 10.0)], &[(Zergling, 10.8, 10.0)]);
    st.health[0] = 1.0;
    st.set_order(1, Order::Attack { target: 0 });
    let r = env.step(&mut st, &[1], &mut rng());
    assert!(!st.alive[0] && close(st.health[1], 35.0));
    assert!(close(r.reward, -5.5), "{}", r.reward);
    assert!(r.terminated && !r.won);
    assert_eq!(st.outcome, Outcome::Lost);
}

#[test]
fn time_limit_truncates() {
    let (env, mut st) = arena(Race::Terran, &[(Marine, 1.0, 1.0)], &[(Marine, 30.0, 30.0)], P);
    let mut r = rng();
    for k in 1..=200 {
        let res = env.step(&mut st, &[1], &mut r);
        assert_eq!(res.truncated, k == 200);
        assert!(!res.terminated);
    }
    assert_eq!(st.outcome, Outcome::Timeout);
}

#[test]
fn observation_rows_hand_computed() {
    let allies = [(Stalker, 10.0, 10.0), (Zealot, 13.0, 14.0)];
    let enemies = [(Colossus, 16.0, 10.0), (Stalker, 25.0, 10.0)];
    let (env, mut st) = arena(Race::Protoss, &allies, &enemies, P);
    st.shield[2] = 75.0;
    let lay = env.layout();
    assert_eq!((lay.obs_enemy, lay.obs_ally, lay.obs_own), (9, 9, 7));
    let mut obs = vec![0.0; lay.obs_dim];
    env.write_obs(&st, 0, &mut obs);
    assert_eq!(&obs[0..4], &[1.0, 1.0, 1.0, 1.0]);
    // Enemy 0: distance 6 ≤ 6 → attackable; 6/10; Δ (0.6, 0); health 1; shield 0.5; colossus.
    assert_eq!(&obs[4..13], &[1.0, 0.6, 0.6, 0.0, 1.0, 0.5, 0.0, 0.0, 1.0]);
    // Enemy 1 at 15 > sight 10: zeros.
    assert!(obs[13..22].iter().all(|&v| v == 0.0));
    // Ally 1: distance 5, Δ (0.3, 0.4), zealot.
    assert_eq!(&obs[22..31], &[1.0, 0.5, 0.3, 0.4, 1.0, 1.0, 0.0, 1.0, 0.0]);
    // Own: health, shield, x/32, y/32, stalker.
    assert_eq!(&obs[31..38], &[1.0, 1.0, 10.0 / 32.0, 10.0 / 32.0, 1.0, 0.0, 0.0]);
    let mut state = vec![0.0; lay.state_dim];
    st.cooldown[0] = 17.5;
    st.last_action[1] = 3;
    env.write_state(&st, &mut state);
    // Ally row: health, cooldown/35, (x−16)/32, (y−16)/32, shield, one-hot.
    assert_eq!(&state[0..8], &[1.0, 0.5, -6.0 / 32.0, -6.0 / 32.0, 1.0, 1.0, 0.0, 0.0]);
    // Enemy row: health, (x−16)/32, (y−16)/32, shield, one-hot.
    assert_eq!(&state[16..23], &[1.0, 0.0, -6.0 / 32.0, 0.5, 0.0, 0.0, 1.0]);
    let last = 16 + 14;
    assert_eq!(state[last + lay.n_actions + 3], 1.0);
    assert_eq!(state[last..].iter().sum::<f32>(), 1.0);
}

#[test]
fn medivac_state_row_holds_energy_not_cooldown() {
    // Terran ally rows are 7 wide: health, cooldown (medivac: energy / 200), x, y, one-hot.
    let allies = [(Marine, 10.0, 10.0), (Medivac, 12.0, 18.0)];
    let (env, mut st) = arena(Race::Terran, &allies, &[(Marine, 30.0, 30.0)], P);
    st.energy[1] = 100.0;
    st.cooldown[1] = 3.0;
    let lay = env.layout();
    assert_eq!(lay.state_ally, 7);
    let mut state = vec![0.0; lay.state_dim];
    env.write_state(&st, &mut state);
    // 100 / 200 = 0.5 (the cooldown would give 3 / 200); (12 − 16)/32, (18 − 16)/32; medivac.
    assert_eq!(&state[7..14], &[1.0, 0.5, -4.0 / 32.0, 2.0 / 32.0, 0.0, 0.0, 1.0]);
}

#[test]
fn medivac_attackable_flag_is_the_heal_mask_of_that_ally_index() {
    let allies = [(Marine, 10.0, 10.0), (Medivac, 12.0, 10.0)];
    let enemies = [(Marine, 17.0, 10.0), (Marine, 19.0, 10.0)];
    let (env, st) = arena(Race::Terran, &allies, &enemies, P);
    let lay = env.layout();
    let mut obs = vec![0.0; lay.obs_dim];
    env.write_obs(&st, 1, &mut obs);
    // Enemy row 0 (visible, 5 < 11): flag = "ally 0 healable within 4" = 1.
    assert_eq!(obs[4], 1.0);
    // Enemy row 1: flag = "ally 1 (the medivac itself) healable" = 0.
    assert_eq!(obs[4 + lay.obs_enemy], 0.0);
    assert!(obs[4 + lay.obs_enemy + 1] > 0.0, "row 1 is still filled");
}

#[test]
fn medivac_heal_range_is_raised_to_min_attack_range_like_every_shoot_range() {
    // Ally 0 at 4.5 from the medivac: out of its listed range 4, inside min_attack_range 5.
    let allies = [(Marine, 10.0, 10.0), (Medivac, 14.5, 10.0)];
    let mut p = SmacParams::preset(Race::Terran, 2, 1);
    p.opponent = P;
    let enemy = [(Marine, 20.0, 10.0)];
    let (env, st) = arena_with(p.clone(), &allies, &enemy);
    let lay = env.layout();
    let (mut avail, mut obs) = (vec![0.0; lay.n_actions], vec![0.0; lay.obs_dim]);
    env.write_avail(&st, 1, &mut avail);
    assert_eq!(avail[6], 0.0, "4.5 > 4 at the default min_attack_range 2");
    p.min_attack_range = 5.0;
    let (env, st) = arena_with(p, &allies, &enemy);
    env.write_avail(&st, 1, &mut avail);
    env.write_obs(&st, 1, &mut obs);
    assert_eq!(avail[6], 1.0, "max(4, 5) = 5 ≥ 4.5");
    assert_eq!(obs[4], 1.0, "the enemy row's flag is the same test");
}

#[test]
fn range_tests_agree_with_the_mask_at_the_last_bit() {
    // d² = 3.0000002² + 4² rounds to 25.000002 > 25 = r², while √d² rounds to exactly 5:
    // the mask (d² ≤ r²) and a test on √d² used to disagree here, so the scripted policy
    // chose an attack the mask did not offer.
    let (env, st) = arena(Race::Terran, &[(Marine, 0.0, 0.0)], &[(Marine, 3.000_000_2, 4.0)], P);
    let lay = env.layout();
    let (mut avail, mut obs) = (vec![0.0; lay.n_actions], vec![0.0; lay.obs_dim]);
    env.write_avail(&st, 0, &mut avail);
    env.write_obs(&st, 0, &mut obs);
    assert_eq!(avail[6], 0.0, "d² > r²");
    assert_eq!(obs[4], 0.0, "the attackable flag is the mask");
    assert!(!env.can_target_slot(&st, 0, 0, false), "the policies' test is the mask's");
}

#[test]
fn visibility_graph_uses_each_agents_sight() {
    // Zergling sight 8, hydralisk sight 9: at distance 8.5 only the hydralisk sees.
    let allies = [(Hydralisk, 10.0, 10.0), (Zergling, 18.5, 10.0)];
    let (env, st) = arena(Race::Zerg, &allies, &[(Zergling, 30.0, 30.0)], P);
    let Views { vis, alive, .. } = views_of(&env, &st);
    assert_eq!(vis, vec![0.0, 1.0, 0.0, 0.0]);
    assert_eq!(alive, vec![1.0, 1.0]);
}

#[test]
fn faithful_quirk_blanks_enemy_rows_below_an_unspotted_enemy() {
    let enemies = [(Marine, 14.0, 10.0), (Marine, 30.0, 30.0)];
    for quirks in [false, true] {
        let mut p = SmacParams::preset(Race::Terran, 1, 2);
        p.opponent = P;
        p.faithful_quirks = quirks;
        let (env, mut st) = arena_with(p, &[(Marine, 10.0, 10.0)], &enemies);
        st.spot_flags.fill(0);
        env.spot_pass(&mut st, &mut rng());
        let mut obs = vec![0.0; env.layout().obs_dim];
        env.write_obs(&st, 0, &mut obs);
        // Enemy 1 is never spotted, so with the quirk row 0 is zeroed too.
        assert_eq!(obs[4] == 0.0, quirks, "quirks = {quirks}");
        if quirks {
            assert_eq!(st.spot_tag[0], 0, "agent 0 spotted enemy 0");
            assert_eq!(st.spot_tag[1], state::NO_UNIT);
        }
    }
}

#[test]
fn faithful_quirk_freezes_the_first_reward_scale() {
    for quirks in [false, true] {
        let mut p = SmacParams::preset(Race::Protoss, 5, 5);
        p.faithful_quirks = quirks;
        let env = Smac::new("protoss_5_vs_5", p).unwrap();
        let mut st = env.blank_state();
        let mut r = rng();
        env.reset(&mut st, &mut r);
        let first = st.max_reward;
        let mut changed = false;
        for _ in 0..20 {
            env.reset(&mut st, &mut r);
            changed |= st.max_reward != first;
            if !quirks {
                assert_eq!(st.max_reward, env.max_reward(&st));
            }
        }
        assert_eq!(changed, !quirks);
    }
}

#[test]
fn team_generation_rejects_all_exception_teams_and_copies_allies() {
    // A single terran unit with medivac weight 0.99 must still be a marine.
    let mut p = SmacParams::preset(Race::Terran, 1, 1);
    p.weights = vec![0.01, 0.0, 0.99];
    let env = Smac::new("t", p).unwrap();
    let mut st = env.blank_state();
    let mut r = rng();
    for _ in 0..50 {
        env.reset(&mut st, &mut r);
        assert_eq!(st.kind[0], Marine);
        assert_eq!(st.kind[1], Marine);
    }
    // 20 vs 23: the first 20 enemies have the allies' composition.
    let env = Smac::new("z", SmacParams::preset(Race::Zerg, 20, 23)).unwrap();
    let mut st = env.blank_state();
    for _ in 0..20 {
        env.reset(&mut st, &mut r);
        let count = |r: std::ops::Range<usize>, k| r.filter(|&u| st.kind[u] == k).count();
        for k in Race::Zerg.kinds() {
            assert_eq!(count(0..20, k), count(20..40, k));
        }
        // Agent order: by alphabetical type rank, then x.
        for a in 1..20 {
            let (p, q) = (st.kind[a - 1].sort_rank(), st.kind[a].sort_rank());
            assert!(p < q || (p == q && st.x[a - 1] <= st.x[a]));
        }
    }
}

#[test]
fn start_layouts_reflect_and_surrounded() {
    let mut p = SmacParams::preset(Race::Protoss, 10, 10);
    p.start_positions_p = 1.0; // u > 1 never: reflect
    let env = Smac::new("p", p.clone()).unwrap();
    let mut st = env.blank_state();
    let mut r = rng();
    for _ in 0..20 {
        env.reset(&mut st, &mut r);
        assert!((0..10).all(|a| st.x[a] < 16.0), "allies on the left");
        assert!((10..20).all(|e| st.x[e] > 16.0), "enemies on the right");
    }
    p.start_positions_p = 0.0; // surrounded (u > 0 almost surely)
    let env = Smac::new("p", p).unwrap();
    for _ in 0..200 {
        env.reset(&mut st, &mut r);
        // Allies centred; an enemy group spawned near the centre (2.8 from it at t = 1)
        // pushes the ally cluster out by up to about 4.4 (2 000 episodes).
        let far = (0..10).map(|a| (st.x[a] - 16.0).hypot(st.y[a] - 16.0));
        assert!(far.fold(0.0f32, f32::max) < 5.0, "allies centred");
        // Enemies lie near the diagonals |x − 16| = |y − 16|.
        for e in 10..20 {
            let (dx, dy) = ((st.x[e] - 16.0).abs(), (st.y[e] - 16.0).abs());
            assert!((dx - dy).abs() < 6.0, "({}, {})", st.x[e], st.y[e]);
        }
        // No overlapping units of one class after the spawn pass.
        for i in 0..20 {
            for j in i + 1..20 {
                let (a, b) = (env.unit(&st, i), env.unit(&st, j));
                if a.mover == b.mover {
                    let d = (st.x[i] - st.x[j]).hypot(st.y[i] - st.y[j]);
                    assert!(d > a.radius + b.radius - 0.05, "{i} {j} {d}");
                }
            }
        }
    }
}

/// The deepest overlap of two units of one collision class, and whether two share a point.
fn worst_overlap(env: &Smac, st: &SmacState) -> (f32, bool) {
    let units = st.n_units_total();
    let (mut worst, mut stacked) = (f32::NEG_INFINITY, false);
    for i in 0..units {
        for j in i + 1..units {
            let (a, b) = (env.unit(st, i), env.unit(st, j));
            if a.mover == b.mover {
                let d = (st.x[i] - st.x[j]).hypot(st.y[i] - st.y[j]);
                worst = worst.max(a.radius + b.radius - d);
                stacked |= d < 1e-5;
            }
        }
    }
    (worst, stacked)
}

#[test]
fn spawns_leave_no_units_stacked_or_overlapping_even_in_a_corner() {
    // A surrounded group near a corner is pushed against both walls; the clamp used to pin
    // several units onto the corner itself, where a pair at one point had no push direction.
    for race in [Race::Protoss, Race::Terran, Race::Zerg] {
        for (n, m) in [(10, 10), (20, 23)] {
            for p_reflect in [0.0, 1.0] {
                let mut p = SmacParams::preset(race, n, m);
                p.start_positions_p = p_reflect;
                let env = Smac::new("p", p).unwrap();
                let mut st = env.blank_state();
                let mut r = rng();
                for episode in 0..300 {
                    env.reset(&mut st, &mut r);
                    let (worst, stacked) = worst_overlap(&env, &st);
                    let what = format!("{race:?} {n}v{m} p = {p_reflect} episode {episode}");
                    assert!(!stacked, "{what}: two units at one point");
                    assert!(worst < 1.5e-3, "{what}: overlap {worst}");
                }
            }
        }
    }
}

#[test]
fn units_stacked_in_a_corner_separate_in_play() {
    let allies = [(Marine, 0.0, 0.0), (Marine, 0.0, 0.0), (Marine, 0.0, 0.0)];
    let (env, mut st) = arena(Race::Terran, &allies, &[(Marine, 30.0, 30.0)], P);
    env.step(&mut st, &[1, 1, 1], &mut rng());
    let (worst, stacked) = worst_overlap(&env, &st);
    assert!(!stacked);
    assert!(worst < 0.2, "{worst}");
}

#[test]
fn a_reflected_enemy_mirrors_its_ally_unless_pushed() {
    let mut p = SmacParams::preset(Race::Protoss, 5, 5);
    p.start_positions_p = 1.0;
    let env = Smac::new("p", p).unwrap();
    let mut st = env.blank_state();
    let mut r = rng();
    let mut mirrored = 0;
    for _ in 0..200 {
        env.reset(&mut st, &mut r);
        for e in 5..10 {
            let mirror = |a: usize| 32.0 - st.x[a] == st.x[e] && st.y[a] == st.y[e];
            mirrored += usize::from((0..5).any(mirror));
        }
    }
    // Only units that overlapped another are moved (an overlap of two random points of the
    // 15 × 32 half is rare); a jitter for every unit would leave none mirrored.
    assert!(mirrored > 950, "{mirrored} of 1000");
}

#[test]
fn focus_fire_attacks_the_weakest_in_range() {
    let allies = [(Marine, 10.0, 10.0), (Marine, 10.0, 11.0)];
    let enemies = [(Marine, 14.0, 10.0), (Marine, 14.0, 11.0), (Marine, 28.0, 28.0)];
    let (env, mut st) = arena(Race::Terran, &allies, &enemies, P);
    st.health[3] = 10.0;
    let mut acts = [0u32; 2];
    env.focus_fire(&st, &mut acts);
    assert_eq!(acts, [7, 7]);
    // With no enemy seen, walk toward the enemy centroid (east/north here).
    let (env, st) = arena(Race::Terran, &[(Marine, 2.0, 2.0)], &[(Marine, 28.0, 3.0)], P);
    let mut acts = [0u32; 1];
    env.focus_fire(&st, &mut acts);
    assert_eq!(acts, [4]);
}

mod properties {
    use super::*;
    use proptest::prelude::*;

    proptest! {
        /// A hit removes exactly what it reports, never more than the hit's damage (or the
        /// 0.5 floor), never makes health or shield negative.
        #[test]
        fn hit_conserves_health_and_shield(
            damage in 0.0f32..60.0,
            shield in 0.0f32..80.0,
            health in 0.1f32..80.0,
        ) {
            let (env, mut st) = arena(Race::Protoss, &[(Stalker, 1.0, 1.0)], &[(Stalker, 9.0, 9.0)], P);
            st.shield[1] = shield;
            st.health[1] = health;
            env.hit(&mut st, 0, 1, damage, EventKind::Shot);
            let dealt = st.events.last().unwrap().amount;
            prop_assert!(st.health[1] >= 0.0 && st.shield[1] >= 0.0);
            prop_assert!((shield + health - st.shield[1] - st.health[1] - dealt).abs() < 1e-3);
            prop_assert!(dealt <= damage.max(0.5) + 1e-4);
            if shield == 0.0 {
                prop_assert!(dealt >= 0.5f32.min(health) - 1e-4);
            }
            prop_assert_eq!(st.alive[1], st.health[1] > 0.0);
        }
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(8))]
        /// Under random play from any seed, on every scenario, every ally has an available
        /// action at every step: a living one at least stop, a dead one the no-op alone.
        #[test]
        fn every_ally_has_an_action_and_the_dead_only_the_no_op(seed in any::<u64>()) {
            let names: Vec<&str> = entries().iter().map(|e| e.name).collect();
            prop_assert_eq!(names.len(), 15);
            for name in names {
                let env = make_env(name, &toml::Table::new()).unwrap();
                let (n, k) = (env.spec().n_agents, env.spec().n_actions);
                let (mut st, mut r) = (env.blank_state(), stream(seed, 0, 0));
                let mut pick = stream(seed, 1, 0);
                env.reset(&mut st, &mut r);
                let (mut row, mut acts) = (vec![0.0; k], vec![0u32; n]);
                for _ in 0..150 {
                    for (a, act) in acts.iter_mut().enumerate() {
                        env.write_avail(&st, a, &mut row);
                        if st.alive[a] {
                            prop_assert_eq!(row[1], 1.0, "{} agent {} can always stop", name, a);
                        } else {
                            let only_noop = row[0] == 1.0 && row[1..].iter().all(|&x| x == 0.0);
                            prop_assert!(only_noop, "{} dead agent {}: {:?}", name, a, row);
                        }
                        let ok: Vec<u32> = (0..k as u32).filter(|&j| row[j as usize] > 0.0).collect();
                        *act = ok[engine::below(&mut pick, ok.len())];
                    }
                    if env.step(&mut st, &acts, &mut r).done() {
                        env.reset(&mut st, &mut r);
                    }
                }
            }
        }
    }
}

#[test]
fn steps_do_not_reallocate_buffers() {
    let env = Smac::new("zerg_20_vs_23", SmacParams::preset(Race::Zerg, 20, 23)).unwrap();
    let mut st = env.blank_state();
    let mut r = rng();
    env.reset(&mut st, &mut r);
    let before =
        (st.events.as_ptr(), st.events.capacity(), st.x.as_ptr(), st.spawn_scratch.as_ptr());
    let mut acts = vec![1u32; 20];
    for _ in 0..600 {
        env.focus_fire(&st, &mut acts);
        if env.step(&mut st, &acts, &mut r).done() {
            env.reset(&mut st, &mut r);
        }
    }
    let after =
        (st.events.as_ptr(), st.events.capacity(), st.x.as_ptr(), st.spawn_scratch.as_ptr());
    assert_eq!(before, after);
    assert_eq!(st.events_dropped, 0);
}

#[test]
fn coarser_ticks_keep_rates_per_game_second() {
    // With 2-loop ticks a marine still walks 1.125 cells per step and zerg regenerate the same.
    let mut p = SmacParams::preset(Race::Zerg, 1, 1);
    p.opponent = P;
    p.tick_loops = 2;
    let (env, mut st) = arena_with(p, &[(Zergling, 10.0, 10.0)], &[(Zergling, 30.0, 30.0)]);
    st.health[0] = 20.0;
    env.step(&mut st, &[2], &mut rng());
    env.step(&mut st, &[0], &mut rng());
    assert!(close(st.health[0], 20.2734), "{}", st.health[0]);
    assert!(close(st.y[0], 12.0), "reached the first move point: {}", st.y[0]);
    assert_eq!(st.game_loop, 16);
    let mut p = SmacParams::preset(Race::Zerg, 1, 1);
    p.tick_loops = 3;
    assert!(p.validate("z").unwrap_err().to_string().contains("tick_loops"));
}

/// FNV-1a digest of the dynamic per-unit state of `st`.
fn state_digest(mut h: u64, st: &SmacState) -> u64 {
    let u = st.n_units_total();
    let floats = [&st.x, &st.y, &st.health, &st.shield, &st.energy, &st.cooldown, &st.shield_delay];
    let bytes = floats
        .into_iter()
        .flat_map(|v| v[..u].iter().flat_map(|x| x.to_bits().to_le_bytes()))
        .chain(st.ord_kind[..u].iter().copied())
        .chain(st.ord_target[..u].iter().flat_map(|t| t.to_le_bytes()));
    for b in bytes {
        h = (h ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3);
    }
    h
}

/// `steps` steps of random available actions (resets on done); the digest of every state and
/// of every step's observations, global state, masks and visibility.
fn random_run(name: &str, steps: usize) -> u64 {
    random_run_with(name, &toml::Table::new(), steps)
}

/// [`random_run`] of scenario `name` with `overrides`.
fn random_run_with(name: &str, overrides: &toml::Table, steps: usize) -> u64 {
    let env = make_env(name, overrides).unwrap();
    let n = env.spec().n_agents;
    let (mut st, mut r, mut pick) = (env.blank_state(), stream(5, 0, 0), stream(6, 0, 0));
    env.reset(&mut st, &mut r);
    let k = env.spec().n_actions;
    let (mut row, mut acts) = (vec![0.0; k], vec![0u32; n]);
    let (o, sd) = (env.spec().obs_dim, env.spec().state_dim);
    let (mut obs, mut state, mut avail) = (vec![0.0; n * o], vec![0.0; sd], vec![0.0; n * k]);
    let (mut visible, mut alive) = (vec![0.0; n * n], vec![0.0; n]);
    let mut h = 0xcbf2_9ce4_8422_2325;
    for _ in 0..steps {
        for (a, act) in acts.iter_mut().enumerate() {
            env.write_avail(&st, a, &mut row);
            let ok: Vec<u32> = (0..k as u32).filter(|&j| row[j as usize] > 0.0).collect();
            *act = ok[engine::below(&mut pick, ok.len())];
        }
        if env.step(&mut st, &acts, &mut r).done() {
            env.reset(&mut st, &mut r);
        }
        // Every state of play is one a snapshot restore accepts.
        env.validate_state(&st).unwrap_or_else(|e| panic!("{name}: {e}"));
        h = state_digest(h, &st);
        let views = EnvViews {
            obs: &mut obs,
            state: &mut state,
            avail: &mut avail,
            visible: &mut visible,
            alive: &mut alive,
        };
        env.observe(&st, views);
        for v in [&obs, &state, &avail, &visible, &alive] {
            for b in v.iter().flat_map(|x| x.to_bits().to_le_bytes()) {
                h = (h ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3);
            }
        }
    }
    h
}

#[test]
#[cfg(target_arch = "x86_64")]
fn avx2_and_portable_kernels_give_identical_episodes() {
    if !std::arch::is_x86_feature_detected!("avx2") {
        return;
    }
    // Shields, splash, medivacs, banelings, 43 units (6 chunks, the last one partly padding),
    // an enemy block that ends past the padding (10 v 11).
    for name in ["protoss_20_vs_23", "terran_10_vs_11", "zerg_10_vs_10", "protoss_5_vs_5"] {
        let simd = random_run(name, 400);
        engine::force_portable(true);
        let portable = random_run(name, 400);
        engine::force_portable(false);
        assert_eq!(simd, portable, "{name}");
    }
}

#[test]
#[cfg(target_arch = "x86_64")]
fn avx2_and_portable_kernels_agree_for_every_team_size_up_to_five_chunks() {
    if !std::arch::is_x86_feature_detected!("avx2") {
        return;
    }
    // Every unit count from 2 to 40 (each padding of the last chunk; permutes up to 4 chunks,
    // gathers at 5), with enemy blocks that start and end inside a chunk, on a chunk
    // boundary and at the last unit of the padded arrays.
    let races = ["protoss_5_vs_5", "terran_5_vs_5", "zerg_5_vs_5"];
    for total in 2..=40usize {
        let splits = [(1, total - 1), (total / 2, total - total / 2), (total - 1, 1)];
        for (i, &(n, m)) in splits.iter().enumerate() {
            let name = races[(total + i) % races.len()];
            let mut o = toml::Table::new();
            o.insert("n_units".into(), toml::Value::Integer(n as i64));
            o.insert("n_enemies".into(), toml::Value::Integer(m as i64));
            let simd = random_run_with(name, &o, 60);
            engine::force_portable(true);
            let portable = random_run_with(name, &o, 60);
            engine::force_portable(false);
            assert_eq!(simd, portable, "{name} with {n} v {m}");
        }
    }
}

#[test]
fn an_order_on_a_unit_outside_the_arrays_panics_in_both_kernel_builds() {
    // The sentinel `NO_UNIT` as an attack target must stop at a bounds check, never reach
    // the gathers of the AVX2 plan.
    for portable in [false, true] {
        let mut p = SmacParams::preset(Race::Zerg, 1, 1);
        p.opponent = P;
        let (env, mut st) = arena_with(p, &[(Zergling, 10.0, 10.0)], &[(Zergling, 12.0, 10.0)]);
        st.set_order(0, Order::Attack { target: state::NO_UNIT });
        let stepped = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
            #[cfg(target_arch = "x86_64")]
            engine::force_portable(portable);
            env.step(&mut st, &[0], &mut rng());
        }));
        #[cfg(target_arch = "x86_64")]
        engine::force_portable(false);
        let message = stepped.expect_err("the step went on");
        let message = message
            .downcast_ref::<String>()
            .map(String::as_str)
            .or_else(|| message.downcast_ref::<&str>().copied())
            .unwrap_or_default();
        assert!(message.contains("out of"), "portable {portable}: {message}");
    }
}

/// SMACv2's listed data of a kind for the observation and state (docs/envs/smac.md §4 and
/// SMACv2's range tables): (sight, listed attack range, ally health max, enemy health max,
/// shield max, cooldown normaliser, one-hot bit).
fn listed(k: UnitKind) -> (f32, f32, f32, f32, f32, f32, usize) {
    match k {
        Stalker => (10.0, 6.0, 80.0, 80.0, 80.0, 35.0, 0),
        Zealot => (9.0, 0.1, 100.0, 100.0, 50.0, 22.0, 1),
        Colossus => (10.0, 7.0, 200.0, 200.0, 150.0, 24.0, 2),
        Marine => (9.0, 5.0, 45.0, 45.0, 0.0, 15.0, 0),
        Marauder => (10.0, 6.0, 125.0, 125.0, 0.0, 25.0, 1),
        Medivac => (11.0, 4.0, 150.0, 150.0, 0.0, 200.0, 2),
        Zergling => (8.0, 0.1, 35.0, 35.0, 0.0, 11.0, 0),
        Hydralisk => (9.0, 5.0, 80.0, 90.0, 0.0, 10.0, 1),
        Baneling => (8.0, 0.25, 30.0, 30.0, 0.0, 1.0, 2),
    }
}

/// The observation of agent `a` and the global state built feature by feature from the
/// index tables of docs/envs/smac.md §7–§8 (every enemy spotted, default parameters).
fn documented_views(env: &Smac, st: &SmacState, a: usize) -> (Vec<f32>, Vec<f32>) {
    let (n, m, na) = (env.n, env.m, env.params().n_actions());
    let sh = usize::from(env.params().race == Race::Protoss);
    let (e_w, a_w, own_w) = (4 + 1 + sh + 3, 4 + 1 + sh + 3, 1 + sh + 2 + 3);
    let mut obs = vec![0.0; 4 + m * e_w + (n - 1) * a_w + own_w];
    let hmax = |u: usize| if u < n { listed(st.kind[u]).2 } else { listed(st.kind[u]).3 };
    let smax = |u: usize| listed(st.kind[u]).4;
    // [h/h_max, (s/s_max), one-hot] of unit u.
    let unit_feats = |u: usize| {
        let mut v = vec![st.health[u] / hmax(u)];
        if sh == 1 {
            v.push(st.shield[u] / smax(u));
        }
        let mut hot = [0.0; 3];
        hot[listed(st.kind[u]).6] = 1.0;
        v.extend(hot);
        v
    };
    if st.alive[a] {
        let (sight, range) = (listed(st.kind[a]).0, listed(st.kind[a]).1.max(2.0));
        for (k, (dx, dy)) in [(0.0, 1.0), (0.0, -1.0), (1.0, 0.0), (-1.0, 0.0)].iter().enumerate() {
            let (px, py) = ((st.x[a] + dx) as i32, (st.y[a] + dy) as i32);
            obs[k] = f32::from(u8::from((0..32).contains(&px) && (0..32).contains(&py)));
        }
        let rel = |u: usize| {
            let (dx, dy) = (st.x[u] - st.x[a], st.y[u] - st.y[a]);
            ((dx * dx + dy * dy).sqrt(), dx, dy)
        };
        for j in 0..m {
            let e = n + j;
            let (d, dx, dy) = rel(e);
            if !st.alive[e] || d >= sight {
                continue;
            }
            let flag = if st.kind[a] == Medivac {
                j < n && j != a && st.alive[j] && st.kind[j] != Medivac && rel(j).0 <= range
            } else {
                d <= range
            };
            let row = 4 + j * e_w;
            obs[row..row + 4].copy_from_slice(&[
                f32::from(u8::from(flag)),
                d / sight,
                dx / sight,
                dy / sight,
            ]);
            obs[row + 4..row + e_w].copy_from_slice(&unit_feats(e));
        }
        for (slot, b) in (0..n).filter(|&b| b != a).enumerate() {
            let (d, dx, dy) = rel(b);
            if !st.alive[b] || d >= sight {
                continue;
            }
            let row = 4 + m * e_w + slot * a_w;
            obs[row..row + 4].copy_from_slice(&[1.0, d / sight, dx / sight, dy / sight]);
            obs[row + 4..row + a_w].copy_from_slice(&unit_feats(b));
        }
        let own = obs.len() - own_w;
        let f = unit_feats(a);
        obs[own] = f[0];
        if sh == 1 {
            obs[own + 1] = f[1];
        }
        obs[own + 1 + sh] = st.x[a] / 32.0;
        obs[own + 2 + sh] = st.y[a] / 32.0;
        obs[own + 3 + sh..].copy_from_slice(&f[1 + sh..]);
    }
    let (sa, se) = (4 + sh + 3, 3 + sh + 3);
    let mut state = vec![0.0; n * sa + m * se + n * na];
    for u in (0..n + m).filter(|&u| st.alive[u]) {
        let f = unit_feats(u);
        let (px, py) = ((st.x[u] - 16.0) / 32.0, (st.y[u] - 16.0) / 32.0);
        let row = if u < n {
            let timer = if st.kind[u] == Medivac { st.energy[u] } else { st.cooldown[u] };
            [f[0], timer / listed(st.kind[u]).5, px, py].to_vec()
        } else {
            [f[0], px, py].to_vec()
        };
        let start = if u < n { u * sa } else { n * sa + (u - n) * se };
        state[start..start + row.len()].copy_from_slice(&row);
        state[start + row.len()..start + row.len() + f.len() - 1].copy_from_slice(&f[1..]);
    }
    for b in 0..n {
        let act = st.last_action[b] as usize;
        if act < na {
            state[n * sa + m * se + b * na + act] = 1.0;
        }
    }
    (obs, state)
}

/// Compare every agent's observation and the state of `st` with [`documented_views`].
fn assert_views_follow_the_documented_tables(env: &Smac, st: &SmacState) {
    let (lay, n) = (env.layout(), env.n);
    let Views { obs, state, .. } = views_of(env, st);
    for a in 0..n {
        let (want_obs, want_state) = documented_views(env, st, a);
        assert_eq!(want_obs.len(), lay.obs_dim);
        assert_eq!(want_state.len(), lay.state_dim);
        let got = &obs[a * lay.obs_dim..(a + 1) * lay.obs_dim];
        for (i, (g, w)) in got.iter().zip(&want_obs).enumerate() {
            assert!((g - w).abs() < 1e-6, "agent {a} obs[{i}] = {g}, documented {w}");
        }
        for (i, (g, w)) in state.iter().zip(&want_state).enumerate() {
            assert!((g - w).abs() < 1e-6, "state[{i}] = {g}, documented {w}");
        }
    }
}

/// Damage, timers and last actions of a hand-placed arena: every feature block non-trivial.
fn scuff(st: &mut SmacState, n: usize, m: usize) {
    for u in 0..n + m {
        st.health[u] = st.hp_max[u] * (0.3 + 0.05 * (u % 7) as f32);
        st.shield[u] = st.sh_max[u] * (0.2 + 0.1 * (u % 5) as f32);
        st.cooldown[u] = (u % 4) as f32 * 3.5;
        st.energy[u] = 40.0 + u as f32;
    }
    for a in 0..n {
        st.last_action[a] = if a == 1 { u32::MAX } else { (a as u32 * 3 + 1) % (6 + m as u32) };
    }
}

#[test]
fn observation_and_state_follow_the_documented_index_tables_for_every_race() {
    let cases: [(Race, [UnitKind; 3]); 3] = [
        (Race::Protoss, [Stalker, Zealot, Colossus]),
        (Race::Terran, [Marine, Marauder, Medivac]),
        (Race::Zerg, [Zergling, Hydralisk, Baneling]),
    ];
    for (race, [k0, k1, k2]) in cases {
        // Distances from agent 0: ally 1 at 5, ally 2 at 3.6, enemy 0 at 4 (in range), enemy 1
        // at 7 (in sight, out of most ranges), enemy 2 at 9.5, enemy 3 far, enemy 4 dead.
        let allies = [(k0, 10.0, 10.0), (k1, 13.0, 14.0), (k2, 7.0, 8.0), (k1, 0.3, 31.6)];
        let enemies = [
            (k2, 14.0, 10.0),
            (k0, 10.0, 3.0),
            (k1, 19.5, 10.0),
            (k0, 30.0, 30.0),
            (k2, 11.0, 11.0),
        ];
        let (env, mut st) = arena(race, &allies, &enemies, P);
        scuff(&mut st, 4, 5);
        env.kill(&mut st, 4 + 4);
        assert_views_follow_the_documented_tables(&env, &st);
        if race == Race::Terran {
            // The medivac (agent 2) sees enemy 0 and may heal ally 0 (3.6 ≤ 4): flag 1.
            let mut obs = vec![0.0; env.layout().obs_dim];
            env.write_obs(&st, 2, &mut obs);
            assert_eq!(obs[4], 1.0);
        }
        // A dead agent observes zeros; its state row is zero, its last action stays.
        env.kill(&mut st, 2);
        assert_views_follow_the_documented_tables(&env, &st);
    }
}

#[test]
fn the_extra_enemy_group_of_20_vs_23_has_rows_in_the_observation_and_state() {
    for race in [Race::Protoss, Race::Terran, Race::Zerg] {
        let kinds = race.kinds();
        let allies: Vec<Spawn> = (0..20)
            .map(|a| (kinds[a % 3], 2.0 + (a % 5) as f32 * 1.5, 2.0 + (a / 5) as f32 * 1.5))
            .collect();
        // Enemies 20..23 (the extra group) sit within every ally's sight.
        let enemies: Vec<Spawn> = (0..23)
            .map(|j| {
                if j < 20 {
                    (kinds[j % 3], 30.0 - (j % 5) as f32, 30.0 - (j / 5) as f32)
                } else {
                    (kinds[j % 3], 5.0 + (j - 20) as f32, 6.0)
                }
            })
            .collect();
        let (env, mut st) = arena(race, &allies, &enemies, P);
        scuff(&mut st, 20, 23);
        assert_views_follow_the_documented_tables(&env, &st);
        let lay = env.layout();
        assert_eq!(lay.n_actions, 29);
        let mut obs = vec![0.0; lay.obs_dim];
        env.write_obs(&st, 0, &mut obs);
        let last_enemy = 4 + 22 * lay.obs_enemy;
        assert!(obs[last_enemy + 1] > 0.0, "{race:?}: enemy 22 is observed");
    }
}

#[test]
fn team_draws_follow_the_weights_and_the_extra_group_rejects_all_exception_draws() {
    // Zerg 20 v 23 with the config weights: type frequencies of the ally team.
    let env = Smac::new("z", SmacParams::preset(Race::Zerg, 20, 23)).unwrap();
    let mut st = env.blank_state();
    let mut r = rng();
    let mut counts = [0usize; 3];
    let episodes = 2000;
    for _ in 0..episodes {
        env.reset(&mut st, &mut r);
        for a in 0..20 {
            counts[st.kind[a].type_index()] += 1;
        }
    }
    let total = (20 * episodes) as f64;
    let freq = counts.map(|c| c as f64 / total);
    // zergling 0.45, hydralisk 0.45, baneling 0.10 (± 5 standard errors of 40 000 draws).
    for (f, want) in freq.iter().zip([0.45, 0.45, 0.10]) {
        assert!((f - want).abs() < 0.013, "frequencies {freq:?}");
    }
    // Banelings drawn 90 % of the time: an extra group of 3 would be all banelings in 73 %
    // of the draws, but such a group is redrawn, as is an all-baneling ally team.
    let mut p = SmacParams::preset(Race::Zerg, 2, 5);
    p.weights = vec![0.05, 0.9, 0.05];
    p.start_positions_p = 1.0;
    let env = Smac::new("z", p).unwrap();
    let mut st = env.blank_state();
    let mut extra_banelings = 0;
    for _ in 0..500 {
        env.reset(&mut st, &mut r);
        let is_bane = |u: usize| st.kind[u] == Baneling;
        assert!(!(0..2).all(is_bane), "ally team of banelings only");
        assert!(!(4..7).all(is_bane), "extra group of banelings only");
        extra_banelings += (4..7).filter(|&u| is_bane(u)).count();
        // The extra enemies of a reflect episode lie on the right half.
        assert!((4..7).all(|u| st.x[u] >= 16.0 - 0.7), "{:?}", &st.x[4..7]);
    }
    assert!(extra_banelings > 500, "banelings still drawn in the extra group: {extra_banelings}");
}

/// Runs `check` on the AVX2 kernels (where the CPU has them) and on the portable ones.
fn on_both_kernels(check: impl Fn()) {
    #[cfg(target_arch = "x86_64")]
    for portable in [false, true] {
        engine::force_portable(portable);
        check();
    }
    #[cfg(target_arch = "x86_64")]
    engine::force_portable(false);
    #[cfg(not(target_arch = "x86_64"))]
    check();
}

/// Every view of `st`, as `write_views` writes them.
struct Views {
    obs: Vec<f32>,
    state: Vec<f32>,
    vis: Vec<f32>,
    alive: Vec<f32>,
}

/// [`Views`] of `st`.
fn views_of(env: &Smac, st: &SmacState) -> Views {
    let (lay, n) = (env.layout(), env.n);
    let mut v = Views {
        obs: vec![0.0; n * lay.obs_dim],
        state: vec![0.0; lay.state_dim],
        vis: vec![0.0; n * n],
        alive: vec![0.0; n],
    };
    let mut avail = vec![0.0; n * lay.n_actions];
    let views = EnvViews {
        obs: &mut v.obs,
        state: &mut v.state,
        avail: &mut avail,
        visible: &mut v.vis,
        alive: &mut v.alive,
    };
    env.write_views(st, views);
    v
}

/// Observations `[N·O]` and visibility `[N·N]` of `st`.
fn obs_and_visibility(env: &Smac, st: &SmacState) -> (Vec<f32>, Vec<f32>) {
    let v = views_of(env, st);
    (v.obs, v.vis)
}

fn assert_row(got: &[f32], want: &[f32], what: &str) {
    assert_eq!(got.len(), want.len(), "{what}");
    assert!(got.iter().zip(want).all(|(&a, &b)| close(a, b)), "{what}: {got:?} vs {want:?}");
}

#[test]
fn move_mask_rejects_probes_past_the_east_and_north_edges() {
    // N int(32.3) = 32 and E int(32.2) = 32 are off the [0, 32) map; S and W stay on it.
    let (env, mut st) = arena(Race::Terran, &[(Marine, 31.2, 31.3)], &[(Marine, 5.0, 5.0)], P);
    let lay = env.layout();
    let (mut avail, mut obs) = (vec![0.0; lay.n_actions], vec![0.0; lay.obs_dim]);
    env.write_avail(&st, 0, &mut avail);
    env.write_obs(&st, 0, &mut obs);
    assert_eq!(&avail[2..6], &[0.0, 1.0, 0.0, 1.0]);
    assert_eq!(&obs[0..4], &avail[2..6], "the move features are the move mask");
    // At 30.9 the probe int(31.9) = 31 is the last cell.
    st.x[0] = 30.9;
    st.y[0] = 30.9;
    env.write_avail(&st, 0, &mut avail);
    assert_eq!(&avail[2..6], &[1.0, 1.0, 1.0, 1.0]);
}

#[test]
fn a_move_to_the_edge_ends_there_and_keeps_the_moves_along_it() {
    // East from x = 30.9 (probe int(31.9) = 31, allowed): the order targets the last
    // coordinate on the map, not 32.9 off it; 2.25 cells/s · 0.5 s = 1.125 ≥ 1.1 reaches it.
    let (env, mut st) = arena(Race::Terran, &[(Marine, 30.9, 16.0)], &[(Marine, 5.0, 5.0)], P);
    let mut avail = vec![0.0; env.layout().n_actions];
    env.write_avail(&st, 0, &mut avail);
    assert_eq!(avail[4], 1.0, "east is open");
    env.step(&mut st, &[4], &mut rng());
    assert_eq!(st.x[0], engine::MAP_MAX);
    assert_eq!(st.order(0), Order::Idle, "arrived: the order ended");
    // On the edge: north and south stay open (int(31.999998) = 31), east is closed.
    env.write_avail(&st, 0, &mut avail);
    assert_eq!(&avail[2..6], &[1.0, 1.0, 0.0, 1.0]);
    // The same at the north edge, and a push into the corner stays on the map.
    st.y[0] = 30.9;
    env.step(&mut st, &[2], &mut rng());
    assert_eq!((st.x[0], st.y[0]), (engine::MAP_MAX, engine::MAP_MAX));
    env.write_avail(&st, 0, &mut avail);
    assert_eq!(&avail[2..6], &[0.0, 1.0, 0.0, 1.0]);
    assert!(engine::MAP_MAX < engine::MAP_SIZE && engine::MAP_MAX as i32 == 31);
}

#[test]
fn sight_is_strict_and_range_inclusive_on_both_kernels() {
    // Stalker sight 10, range 6: ally 1 and enemy 0 at exactly 10 are unseen (d < sight);
    // enemy 1 at exactly 6 is seen and attackable (d ≤ range).
    let allies = [(Stalker, 10.0, 10.0), (Stalker, 20.0, 10.0)];
    let enemies = [(Stalker, 10.0, 20.0), (Stalker, 16.0, 10.0)];
    let (env, st) = arena(Race::Protoss, &allies, &enemies, P);
    on_both_kernels(|| {
        let lay = env.layout();
        let (obs, vis) = obs_and_visibility(&env, &st);
        let mut avail = vec![0.0; lay.n_actions];
        env.write_avail(&st, 0, &mut avail);
        assert!(obs[4..13].iter().all(|&v| v == 0.0), "enemy 0 at the sight radius");
        assert_row(&obs[13..22], &[1.0, 0.6, 0.6, 0.0, 1.0, 1.0, 1.0, 0.0, 0.0], "enemy 1");
        assert!(obs[22..31].iter().all(|&v| v == 0.0), "ally 1 at the sight radius");
        assert_eq!(&vis[0..2], &[0.0, 0.0]);
        assert_eq!(&avail[6..8], &[0.0, 1.0]);
    });
}

#[test]
fn medivac_heals_neither_itself_nor_another_medivac() {
    // Terran 3 v 1 has 6 + 3 actions; heal slots are ally ids. Both other allies are within 4.
    let allies = [(Medivac, 10.0, 10.0), (Medivac, 12.0, 10.0), (Marine, 13.0, 10.0)];
    let (env, st) = arena(Race::Terran, &allies, &[(Marine, 30.0, 30.0)], P);
    let mut avail = vec![0.0; env.layout().n_actions];
    env.write_avail(&st, 0, &mut avail);
    assert_eq!(&avail[6..9], &[0.0, 0.0, 1.0]);
    assert!(!env.can_target_slot(&st, 0, 1, true), "no medivac target even unranged");
}

/// A terran marine at (10, 10) against two marine `enemies`, SMACv2's quirks on, after a
/// spotting pass from unspotted flags.
fn one_marine_with_quirks_against(enemies: &[Spawn; 2]) -> (Smac, SmacState) {
    let mut p = SmacParams::preset(Race::Terran, 1, 2);
    p.opponent = P;
    p.faithful_quirks = true;
    let (env, mut st) = arena_with(p, &[(Marine, 10.0, 10.0)], enemies);
    st.spot_flags.fill(0);
    env.spot_pass(&mut st, &mut rng());
    (env, st)
}

#[test]
fn faithful_quirk_keeps_the_rows_above_the_highest_unspotted_enemy() {
    // Enemy 0 is out of sight and never spotted, enemy 1 at 4 is: blank_upto = 1 blanks row 0
    // only, row 1 = [4 ≤ 5, 4/9, 4/9, 0, health 1, marine].
    let enemies = [(Marine, 30.0, 30.0), (Marine, 14.0, 10.0)];
    let (env, mut st) = one_marine_with_quirks_against(&enemies);
    assert_eq!(st.blank_upto[0], 1);
    let e = env.layout().obs_enemy;
    let row1 = [1.0, 4.0 / 9.0, 4.0 / 9.0, 0.0, 1.0, 1.0, 0.0, 0.0];
    on_both_kernels(|| {
        let (obs, _) = obs_and_visibility(&env, &st);
        assert!(obs[4..4 + e].iter().all(|&v| v == 0.0), "row 0 unspotted");
        assert_row(&obs[4 + e..4 + 2 * e], &row1, "row 1");
    });
    // Enemy 0 comes into sight: everything spotted, nothing blanked.
    st.x[1] = 12.0;
    st.y[1] = 10.0;
    env.spot_pass(&mut st, &mut rng());
    assert_eq!(st.blank_upto[0], 0);
    on_both_kernels(|| {
        let (obs, _) = obs_and_visibility(&env, &st);
        assert_row(&obs[4..4 + e], &[1.0, 2.0 / 9.0, 2.0 / 9.0, 0.0, 1.0, 1.0, 0.0, 0.0], "row 0");
        assert_row(&obs[4 + e..4 + 2 * e], &row1, "row 1");
    });
}

#[test]
fn a_dead_enemy_in_sight_is_spotted_again_at_its_last_position() {
    // Both enemies are spotted; enemy 1 dies in sight. Its flags and tag are cleared, then
    // agent 0, which sees its stored position, tags it again: no unspotted enemy, no blanking.
    let enemies = [(Marine, 14.0, 10.0), (Marine, 12.0, 10.0)];
    let (env, mut st) = one_marine_with_quirks_against(&enemies);
    assert_eq!(st.blank_upto[0], 0);
    env.kill(&mut st, 2);
    env.spot_pass(&mut st, &mut rng());
    assert_eq!((st.spot_tag[1], st.spot_flags[1]), (0, 1));
    assert_eq!(st.blank_upto[0], 0);
    let mut obs = vec![0.0; env.layout().obs_dim];
    env.write_obs(&st, 0, &mut obs);
    assert_eq!(obs[4], 1.0, "row 0 is not blanked");
}

#[test]
fn with_prob_obs_enemy_zero_only_the_spotter_sees_the_enemy() {
    let mut p = SmacParams::preset(Race::Terran, 2, 1);
    p.opponent = P;
    p.prob_obs_enemy = 0.0;
    let allies = [(Marine, 10.0, 10.0), (Marine, 10.0, 12.0)];
    let (env, mut st) = arena_with(p, &allies, &[(Marine, 14.0, 10.0)]);
    st.spot_flags.fill(0);
    env.spot_pass(&mut st, &mut rng());
    let spotter = usize::from(st.spot_tag[0]);
    assert!(spotter < 2);
    let (obs, _) = obs_and_visibility(&env, &st);
    let o = env.layout().obs_dim;
    for a in 0..2 {
        assert_eq!(obs[a * o + 5] > 0.0, a == spotter, "agent {a}, spotter {spotter}");
    }
}

#[test]
fn own_features_hold_x_then_y_over_the_map_size() {
    let (env, st) = arena(Race::Terran, &[(Marauder, 8.0, 24.0)], &[(Marine, 30.0, 2.0)], P);
    let lay = env.layout();
    let mut obs = vec![0.0; lay.obs_dim];
    env.write_obs(&st, 0, &mut obs);
    // health, x/32, y/32, marauder.
    assert_eq!(&obs[lay.obs_dim - 6..], &[1.0, 0.25, 0.75, 0.0, 1.0, 0.0]);
    let mut state = vec![0.0; lay.state_dim];
    env.write_state(&st, &mut state);
    // health, cooldown, (x − 16)/32, (y − 16)/32, marauder.
    assert_eq!(&state[0..7], &[1.0, 0.0, -0.25, 0.25, 0.0, 1.0, 0.0]);
}

#[test]
fn max_reward_counts_every_enemy_with_its_shield() {
    let enemies = [(Stalker, 20.0, 10.0), (Zealot, 20.0, 14.0)];
    let (_, st) = arena(Race::Protoss, &[(Stalker, 10.0, 10.0)], &enemies, P);
    // 10 · 2 + 200 + (80 + 80) + (100 + 50).
    assert!(close(st.max_reward, 530.0), "{}", st.max_reward);
}

#[test]
fn episode_stats_report_outcome_survivors_damage_and_scale() {
    let allies = [(Marine, 1.0, 1.0), (Marine, 2.0, 2.0)];
    let enemies = [(Marine, 20.0, 1.0), (Marine, 20.0, 3.0), (Marine, 20.0, 5.0)];
    let (env, mut st) = arena(Race::Terran, &allies, &enemies, P);
    env.kill(&mut st, 0);
    env.kill(&mut st, 3);
    st.damage_dealt = 30.0;
    st.damage_taken = 12.0;
    st.outcome = Outcome::Draw;
    let mut s = vec![0.0; STAT_NAMES.len()];
    env.episode_stats(&st, &mut s);
    // won, draw, lost, timeout, allies, enemies, dealt, taken, 10·3 + 200 + 3·45.
    assert_eq!(s, vec![0.0, 1.0, 0.0, 0.0, 1.0, 2.0, 30.0, 12.0, 365.0]);
    st.outcome = Outcome::Timeout;
    env.episode_stats(&st, &mut s);
    assert_eq!(&s[..4], &[0.0, 0.0, 0.0, 1.0]);
}

#[test]
fn replay_frame_lists_sides_positions_and_who_hit_whom() {
    let allies = [(Marine, 10.0, 10.0), (Marine, 10.0, 12.0)];
    let (env, mut st) = arena(Race::Terran, &allies, &[(Marine, 14.0, 10.0)], P);
    env.step(&mut st, &[6, 1], &mut rng());
    let f = env.frame(&st);
    let units = f["units"].as_array().unwrap();
    let sides: Vec<&str> = units.iter().map(|u| u["side"].as_str().unwrap()).collect();
    assert_eq!(sides, ["ally", "ally", "enemy"]);
    assert_eq!((units[1]["x"].as_f64(), units[1]["y"].as_f64()), (Some(10.0), Some(12.0)));
    assert_eq!(units[0]["last_action"], 6);
    assert!(units[2]["last_action"].is_null());
    // Only ally 0 fired (a passive enemy): one 6-damage shot of unit 0 on unit 2.
    let events = f["events"].as_array().unwrap();
    assert!(!events.is_empty());
    for e in events {
        assert_eq!((e[2].as_u64(), e[3].as_u64(), e[4].as_f64()), (Some(0), Some(2), Some(6.0)));
    }
}

#[test]
fn dead_units_have_zero_state_rows() {
    let allies = [(Stalker, 10.0, 10.0), (Zealot, 12.0, 10.0)];
    let enemies = [(Stalker, 20.0, 10.0), (Zealot, 22.0, 10.0)];
    let (env, mut st) = arena(Race::Protoss, &allies, &enemies, P);
    env.kill(&mut st, 1);
    env.kill(&mut st, 2);
    let lay = env.layout();
    let mut state = vec![0.0; lay.state_dim];
    env.write_state(&st, &mut state);
    // Ally rows are 8 wide, enemy rows 7: ally 1 at 8..16, enemy 0 at 16..23.
    assert!(state[8..16].iter().all(|&v| v == 0.0), "dead ally: {:?}", &state[8..16]);
    assert!(state[16..23].iter().all(|&v| v == 0.0), "dead enemy: {:?}", &state[16..23]);
    assert_eq!(state[0], 1.0);
    assert_eq!(state[23], 1.0);
}

/// A state read back from a snapshot that does not fit the scenario is refused, naming what
/// does not fit, before a step could index out of bounds with it.
#[test]
fn a_state_that_does_not_fit_the_scenario_is_refused() {
    let env = make_env("protoss_5_vs_5", &toml::Table::new()).unwrap();
    let mut st = env.blank_state();
    env.reset(&mut st, &mut rng());
    env.step(&mut st, &[1, 2, 3, 4, 6], &mut rng());
    env.validate_state(&st).unwrap();
    let small =
        make_env("protoss_5_vs_5", &toml::from_str("n_units = 3\nn_enemies = 3").unwrap()).unwrap();
    let err = env.validate_state(&small.blank_state()).unwrap_err();
    assert_eq!(err, "`kind` holds 6 values, expected 10");
    type Damage = fn(&mut SmacState);
    let cases: [(Damage, &str); 10] = [
        (|s| s.x.push(0.0), "`x` holds 17 values, expected 16"),
        (|s| s.set_order(0, Order::Attack { target: 10 }), "ord_target[0] = 10 is not below 10"),
        (|s| s.ord_kind[2] = 4, "ord_kind[2] = 4 is not below 4"),
        (|s| s.last_action[1] = 11, "last_action[1] = 11 is not below 11"),
        (|s| s.spot_tag[0] = 5, "spot_tag[0] = 5 is not below 5"),
        (|s| s.update_order[3] = 10, "update_order[3] = 10 is not below 10"),
        (|s| s.health[4] = f32::NAN, "`health` holds a non-finite value at index 4"),
        (|s| s.max_reward = 0.0, "max_reward = 0 is not positive"),
        (|s| (s.alive[12], s.class[12]) = (true, 0.0), "padding unit 12 is alive"),
        (|s| s.class[0] = -1.0, "unit 0: alive = true but collision class -1"),
    ];
    for (damage, says) in cases {
        let mut bad = st.clone();
        damage(&mut bad);
        assert_eq!(env.validate_state(&bad).unwrap_err(), says);
    }
}

#[test]
fn an_enemy_whose_target_dies_in_the_last_loop_is_retargeted_by_the_next_trigger() {
    // Enemy 3 chases ally 0 from afar (no ally within its scan range of 5); enemy 2 stands
    // next to ally 0 (1 HP) with its weapon ready. Enemy 2 kills ally 0 in loop 7, the last
    // loop of the step: enemy 3's order ends with that loop, so the trigger at loop 0 of the
    // next step sends it at ally 1 — 1 loop after the kill, within the ≤ 8 of spec §9.1. An
    // order that ended only in the next loop's plan would miss that trigger and leave the
    // enemy idle until loop 8, 9 loops after the kill.
    let allies = [(Marine, 10.0, 10.0), (Marine, 10.0, 30.0)];
    let enemies = [(Marine, 11.0, 10.0), (Marine, 30.0, 10.0)];
    let (env, mut st) = arena(Race::Terran, &allies, &enemies, TRIGGER);
    st.health[0] = 1.0;
    st.set_order(2, Order::Attack { target: 0 });
    st.set_order(3, Order::Attack { target: 0 });
    let mut r = rng();
    env.game_loop(&mut st, 7, &mut r);
    assert!(!st.alive[0], "enemy 2 killed ally 0");
    assert_eq!(st.order(3), Order::Idle, "the chase ended with the killing loop");
    assert_eq!(st.order(2), Order::Idle);
    env.game_loop(&mut st, 0, &mut r);
    assert_eq!(st.order(3), Order::Attack { target: 1 }, "re-targeted by the next trigger");
    assert_eq!(st.order(2), Order::Attack { target: 1 });
}
