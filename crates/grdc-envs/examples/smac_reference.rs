//! Reference table of the SMACv2 scenarios: win rate, draw rate, episode length and return of
//! the `random` and `focus_fire` policies (`docs/envs/smac.md`).
//!
//! ```text
//! cargo run --release -p grdc-envs --example smac_reference -- [--set TOML] [EPISODES] [SCENARIO ...]
//! ```
//!
//! `--set TOML` applies scenario overrides to every scenario (e.g. `--set "tick_loops = 2"`, to
//! see what a coarser clock changes in the dynamics).

use grdc_envs::rng::{self, domain};
use grdc_envs::{VecEnvApi, make};

/// Parallel envs per run.
const ENVS: usize = 16;

struct Row {
    episodes: usize,
    won: usize,
    draw: usize,
    length: f64,
    ret: f64,
    enemies_alive: f64,
}

fn run(name: &str, overrides: &toml::Table, policy: &str, episodes: usize, seed: u64) -> Row {
    let mut env: Box<dyn VecEnvApi> =
        make(name, overrides, ENVS, seed, domain::EVAL_ENV).unwrap_or_else(|e| fail(&e));
    let n = env.spec().n_agents;
    let stats = env.spec().stat_names.clone();
    let idx_draw = stats.iter().position(|s| *s == "draw").unwrap();
    let idx_enemy = stats.iter().position(|s| *s == "enemies_alive").unwrap();
    let mut acts = vec![0u32; ENVS * n];
    let mut rng = rng::stream(seed, domain::ACTION, 0);
    let mut row = Row { episodes: 0, won: 0, draw: 0, length: 0.0, ret: 0.0, enemies_alive: 0.0 };
    while row.episodes < episodes {
        env.scripted_actions(policy, &mut rng, &mut acts).expect("policy");
        env.step(&acts).expect("valid actions");
        let k = stats.len();
        for (i, info) in env.finished().iter().enumerate() {
            if row.episodes >= episodes {
                break;
            }
            let s = &env.finished_stats()[i * k..(i + 1) * k];
            row.episodes += 1;
            row.won += usize::from(info.won);
            row.draw += usize::from(s[idx_draw] > 0.5);
            row.length += f64::from(info.length);
            row.ret += info.episode_return;
            row.enemies_alive += s[idx_enemy];
        }
    }
    row
}

/// Print `e` with the usage line and exit with status 2.
fn fail(e: &dyn std::fmt::Display) -> ! {
    eprintln!("smac_reference: {e}\nusage: smac_reference [--set TOML] [EPISODES] [SCENARIO ...]");
    std::process::exit(2)
}

/// `[--set TOML] [EPISODES] [SCENARIO ...]`: the overrides, the episode count, the scenarios.
fn parse_args(args: &[String]) -> Result<(toml::Table, usize, Vec<String>), String> {
    let mut overrides = toml::Table::new();
    let mut rest = args;
    if let Some(flag) = rest.first().filter(|a| *a == "--set") {
        let text = rest.get(1).ok_or_else(|| format!("`{flag}` needs a TOML argument"))?;
        overrides = toml::from_str(text).map_err(|e| format!("--set `{text}`: {e}"))?;
        rest = &rest[2..];
    }
    let episodes = match rest.first() {
        None => 200,
        Some(a) => match a.parse::<usize>() {
            Ok(k) if k > 0 => k,
            _ => return Err(format!("EPISODES = `{a}` is not a positive integer")),
        },
    };
    let names = rest.iter().skip(1).cloned().collect();
    Ok((overrides, episodes, names))
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let (overrides, episodes, mut names) = parse_args(&args).unwrap_or_else(|e| fail(&e));
    if names.is_empty() {
        names = [
            "protoss_5_vs_5",
            "protoss_10_vs_10",
            "protoss_20_vs_23",
            "terran_5_vs_5",
            "terran_10_vs_10",
            "terran_20_vs_23",
            "zerg_5_vs_5",
            "zerg_10_vs_10",
            "zerg_20_vs_23",
        ]
        .map(String::from)
        .to_vec();
    }
    for name in &names {
        // Check every scenario and the overrides before the table starts.
        make(name, &overrides, 1, 0, domain::EVAL_ENV).unwrap_or_else(|e| fail(&e));
    }
    println!(
        "| scenario | policy | episodes | win % | draw % | mean length | mean return | enemies left |"
    );
    println!("|---|---|---|---|---|---|---|---|");
    for name in &names {
        for policy in ["random", "focus_fire"] {
            let r = run(name, &overrides, policy, episodes, 2026);
            let e = r.episodes as f64;
            println!(
                "| {name} | {policy} | {} | {:.1} | {:.1} | {:.1} | {:.2} | {:.2} |",
                r.episodes,
                100.0 * r.won as f64 / e,
                100.0 * r.draw as f64 / e,
                r.length / e,
                r.ret / e,
                r.enemies_alive / e
            );
        }
    }
}

#[cfg(test)]
mod tests {
    use super::parse_args;

    fn args(a: &[&str]) -> Vec<String> {
        a.iter().map(|s| (*s).to_owned()).collect()
    }

    #[test]
    fn defaults_overrides_and_scenarios() {
        let (o, k, names) = parse_args(&[]).unwrap();
        assert!(o.is_empty() && k == 200 && names.is_empty());
        let (o, k, names) =
            parse_args(&args(&["--set", "tick_loops = 2", "50", "zerg_5_vs_5"])).unwrap();
        assert_eq!((o["tick_loops"].as_integer(), k), (Some(2), 50));
        assert_eq!(names, ["zerg_5_vs_5"]);
    }

    #[test]
    fn bad_arguments_are_named() {
        for (bad, names) in [
            (&["--set"][..], "`--set` needs"),
            (&["--set", "x"], "--set `x`"),
            (&["0"], "EPISODES = `0`"),
            (&["many"], "EPISODES = `many`"),
        ] {
            let e = parse_args(&args(bad)).err().unwrap();
            assert!(e.contains(names), "{bad:?}: {e}");
        }
    }
}
