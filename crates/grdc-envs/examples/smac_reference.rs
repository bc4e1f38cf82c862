//! Reference table of the SMACv2 scenarios: win rate, draw rate, episode length and return of
//! the `random` and `focus_fire` policies (`docs/envs/smac.md`).
//!
//! ```text
//! cargo run --release -p grdc-envs --example smac_reference -- [EPISODES] [SCENARIO ...]
//! ```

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

fn run(name: &str, policy: &str, episodes: usize, seed: u64) -> Row {
    let mut env: Box<dyn VecEnvApi> =
        make(name, &toml::Table::new(), ENVS, seed, domain::EVAL_ENV).expect("registered");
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

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let episodes: usize = args.first().and_then(|a| a.parse().ok()).unwrap_or(200);
    let mut names: Vec<String> = args.iter().skip(1).cloned().collect();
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
    println!(
        "| scenario | policy | episodes | win % | draw % | mean length | mean return | enemies left |"
    );
    println!("|---|---|---|---|---|---|---|---|");
    for name in &names {
        for policy in ["random", "focus_fire"] {
            let r = run(name, policy, episodes, 2026);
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
