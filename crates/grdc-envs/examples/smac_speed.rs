//! Env-steps per second of one SMACv2 scenario with random available actions.
//!
//! ```text
//! cargo run --release -p grdc-envs --example smac_speed -- SCENARIO B SECONDS [TOML]
//! ```
//!
//! `SECONDS` may also be `steps=K`: exactly `K` rounds of 64 steps (for instruction counts,
//! e.g. under `valgrind --tool=callgrind`); it also prints an FNV-1a digest of every step's
//! outputs (obs, state, avail, visible, alive, reward, final obs/state, terminated and
//! truncated flags) so two builds can be checked for bitwise-equal results.

use std::time::Instant;

use grdc_envs::make;
use grdc_envs::rng::{self, domain};

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let name = args.first().map_or("protoss_5_vs_5", String::as_str);
    let b: usize = args.get(1).and_then(|a| a.parse().ok()).unwrap_or(1);
    let budget = args.get(2).map_or("3", String::as_str);
    let rounds: Option<u64> = budget.strip_prefix("steps=").map(|k| k.parse().expect("steps=K"));
    let secs: f64 = if rounds.is_some() { f64::INFINITY } else { budget.parse().expect("SECONDS") };
    let overrides: toml::Table =
        toml::from_str(args.get(3).map_or("", String::as_str)).expect("TOML overrides");
    let mut env = make(name, &overrides, b, 1, domain::ENV).expect("registered");
    let n = env.spec().n_agents;
    let mut acts = vec![0u32; b * n];
    let mut r = rng::stream(1, domain::ACTION, 0);
    let mut steps = 0u64;
    let mut digest = FNV_OFFSET;
    let t0 = Instant::now();
    while t0.elapsed().as_secs_f64() < secs && rounds.is_none_or(|k| steps < k * 64 * b as u64) {
        for _ in 0..64 {
            env.scripted_actions("random", &mut r, &mut acts).unwrap();
            env.step(&acts).unwrap();
            if rounds.is_some() {
                let o = env.outputs();
                for v in [o.obs, o.state, o.avail, o.visible, o.alive, o.reward] {
                    digest = fnv(digest, v.iter().flat_map(|x| x.to_bits().to_le_bytes()));
                }
                for v in [o.final_obs, o.final_state] {
                    digest = fnv(digest, v.iter().flat_map(|x| x.to_bits().to_le_bytes()));
                }
                let flags = o.terminated.iter().chain(o.truncated).map(|&f| u8::from(f));
                digest = fnv(digest, flags);
            }
        }
        steps += 64 * b as u64;
    }
    let dt = t0.elapsed().as_secs_f64();
    println!(
        "{name} B={b} {overrides:?}: {:.0} env-steps/s ({steps} steps in {dt:.2} s)",
        steps as f64 / dt
    );
    if rounds.is_some() {
        println!("outputs digest {digest:016x}");
    }
}

/// FNV-1a offset basis.
const FNV_OFFSET: u64 = 0xcbf2_9ce4_8422_2325;

/// Fold `bytes` into the FNV-1a digest `h`.
fn fnv(mut h: u64, bytes: impl IntoIterator<Item = u8>) -> u64 {
    for b in bytes {
        h = (h ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3);
    }
    h
}
