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

/// What the command line asks for.
struct Args {
    name: String,
    b: usize,
    /// `Some(K)`: exactly `K` rounds of 64 steps, with the digest; `None`: run for `secs`.
    rounds: Option<u64>,
    secs: f64,
    overrides: toml::Table,
}

/// `SCENARIO B SECONDS [TOML]`, each argument checked, with a message naming a bad one.
fn parse_args(args: &[String]) -> Result<Args, String> {
    if args.len() > 4 {
        return Err(format!("expected at most 4 arguments, got {}", args.len()));
    }
    let name = args.first().map_or("protoss_5_vs_5", String::as_str).to_owned();
    let b = match args.get(1) {
        None => 1,
        Some(a) => match a.parse::<usize>() {
            Ok(b) if b > 0 => b,
            _ => return Err(format!("B = `{a}` is not a positive integer")),
        },
    };
    let budget = args.get(2).map_or("3", String::as_str);
    let (rounds, secs) = match budget.strip_prefix("steps=") {
        Some(k) => match k.parse::<u64>() {
            Ok(k) if k > 0 => (Some(k), f64::INFINITY),
            _ => return Err(format!("`{budget}`: K in steps=K must be a positive integer")),
        },
        None => match budget.parse::<f64>() {
            Ok(s) if s.is_finite() && s > 0.0 => (None, s),
            _ => return Err(format!("SECONDS = `{budget}` is not a positive number")),
        },
    };
    let text = args.get(3).map_or("", String::as_str);
    let overrides = toml::from_str(text).map_err(|e| format!("TOML overrides `{text}`: {e}"))?;
    Ok(Args { name, b, rounds, secs, overrides })
}

/// Print `e` with the usage line and exit with status 2.
fn fail(e: &dyn std::fmt::Display) -> ! {
    eprintln!("smac_speed: {e}\nusage: smac_speed SCENARIO B SECONDS|steps=K [TOML]");
    std::process::exit(2)
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let Args { name, b, rounds, secs, overrides } = parse_args(&args).unwrap_or_else(|e| fail(&e));
    let mut env = make(&name, &overrides, b, 1, domain::ENV).unwrap_or_else(|e| fail(&e));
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

#[cfg(test)]
mod tests {
    use super::parse_args;

    fn args(a: &[&str]) -> Vec<String> {
        a.iter().map(|s| (*s).to_owned()).collect()
    }

    #[test]
    fn defaults_and_a_full_command_line() {
        let d = parse_args(&[]).unwrap();
        assert_eq!((d.name.as_str(), d.b, d.rounds, d.secs), ("protoss_5_vs_5", 1, None, 3.0));
        let a = parse_args(&args(&["zerg_10_vs_10", "64", "steps=5", "tick_loops = 2"])).unwrap();
        assert_eq!((a.name.as_str(), a.b, a.rounds), ("zerg_10_vs_10", 64, Some(5)));
        assert_eq!(a.overrides["tick_loops"].as_integer(), Some(2));
    }

    #[test]
    fn bad_arguments_are_named() {
        for (bad, names) in [
            (&["p", "x"][..], "B = `x`"),
            (&["p", "0"], "B = `0`"),
            (&["p", "1", "-1"], "SECONDS = `-1`"),
            (&["p", "1", "inf"], "SECONDS = `inf`"),
            (&["p", "1", "steps=0"], "`steps=0`"),
            (&["p", "1", "2", "tick_loops"], "TOML overrides `tick_loops`"),
            (&["p", "1", "2", "", "extra"], "at most 4 arguments"),
        ] {
            let e = parse_args(&args(bad)).err().unwrap();
            assert!(e.contains(names), "{bad:?}: {e}");
        }
    }
}
