//! Train GRDC or MAPPO on a particle task with the chassis and evaluate greedily.
//!
//! `cargo run --release -p grdc-algos --example grdc_train -- <grdc|mappo|grdc_no_comm…> <env> <seed> <env_steps>`
//!
//! Prints one JSON line every 10 iterations (training mean step reward, active roles) and a
//! final line with the mean step reward of 32 greedy evaluation episodes (team return /
//! episode length, the paper's metric).

use grdc_algos::grdc::{GrdcConfig, GrdcPolicy};
use grdc_algos::mappo::{ActivationKind, MappoPolicy, ModelConfig};
use grdc_algos::policy::{ActMode, Policy, StepInput, StepOutput};
use grdc_algos::trainer::{CriticTarget, PpoConfig, Trainer};
use grdc_envs::{VecEnvApi, rng};

fn evaluate(policy: &mut dyn Policy, env: &mut dyn VecEnvApi, episodes: usize) -> Vec<f64> {
    env.reset_all();
    let d = policy.dims();
    let b = env.num_envs();
    let bn = b * d.n_agents;
    let (mut ha, mut hc) = (vec![0.0; bn * d.actor_hidden], vec![0.0; bn * d.critic_hidden]);
    let (mut ha2, mut hc2) = (ha.clone(), hc.clone());
    let mut masks = vec![0.0f32; b];
    let (mut actions, mut lp, mut v) = (vec![0u32; bn], vec![0.0; bn], vec![0.0; bn]);
    let mut aux = vec![0u32; bn];
    let mut out = Vec::new();
    while out.len() < episodes {
        {
            let o = env.outputs();
            let input = StepInput {
                num_envs: b,
                obs: o.obs,
                state: o.state,
                avail: o.avail,
                visible: o.visible,
                alive: o.alive,
                masks: &masks,
                h_actor: &ha,
                h_critic: &hc,
            };
            let mut so = StepOutput {
                actions: &mut actions,
                aux_actions: &mut aux,
                log_probs: &mut lp,
                values: &mut v,
                h_actor: &mut ha2,
                h_critic: &mut hc2,
                macro_step: None,
            };
            policy.act(&input, ActMode::Greedy, &mut so);
        }
        std::mem::swap(&mut ha, &mut ha2);
        std::mem::swap(&mut hc, &mut hc2);
        env.step(&actions).expect("env step");
        masks.fill(1.0);
        for e in env.finished() {
            masks[e.env_index] = 0.0;
            if out.len() < episodes {
                out.push(e.episode_return / f64::from(e.length.max(1)));
            }
        }
    }
    out
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let algo = args.get(1).map_or("grdc", String::as_str).to_string();
    let env_name = args.get(2).map_or("pp", String::as_str).to_string();
    let seed: u64 = args.get(3).and_then(|s| s.parse().ok()).unwrap_or(0);
    let steps: u64 = args.get(4).and_then(|s| s.parse().ok()).unwrap_or(200_000);
    let num_envs = 32;
    let mut env = grdc_envs::make(&env_name, &toml::Table::new(), num_envs, seed, rng::domain::ENV)
        .expect("env");
    let mut eval_env =
        grdc_envs::make(&env_name, &toml::Table::new(), 32, seed, rng::domain::EVAL_ENV)
            .expect("eval env");
    let spec = env.spec().clone();
    let model = ModelConfig { hidden: 64, activation: ActivationKind::Tanh, ..Default::default() };
    let mut ppo = PpoConfig {
        num_envs,
        rollout_len: 25,
        epochs: 5,
        minibatches: 1,
        chunk_len: 10,
        lr: 7e-4,
        critic_lr: 7e-4,
        shards: 2,
        ..Default::default()
    };
    let mut init = rng::stream(seed, rng::domain::INIT, 0);
    let policy: Box<dyn Policy> = if let Some(ablation) = algo.strip_prefix("grdc") {
        let name = if ablation.is_empty() { "grdc" } else { ablation.trim_start_matches('_') };
        let mut cfg =
            GrdcConfig::ablation(name).unwrap_or_else(|| panic!("unknown GRDC ablation {name}"));
        // Optional overrides for quick experiments: GRDC_KAPPA, GRDC_PRUNE_START.
        if let Some(k) = std::env::var("GRDC_KAPPA").ok().and_then(|v| v.parse().ok()) {
            cfg.kappa = k;
        }
        if let Some(s) = std::env::var("GRDC_PRUNE_START").ok().and_then(|v| v.parse().ok()) {
            cfg.prune_start = s;
        }
        ppo.critic_target = CriticTarget::TdTarget;
        Box::new(
            GrdcPolicy::new(
                spec.n_agents,
                spec.obs_dim,
                spec.state_dim,
                spec.n_actions,
                model,
                cfg,
                seed,
                &mut init,
            )
            .expect("grdc config"),
        )
    } else {
        Box::new(MappoPolicy::new(
            spec.n_agents,
            spec.obs_dim,
            spec.state_dim,
            spec.n_actions,
            model,
            &mut init,
        ))
    };
    let mut trainer = Trainer::new(ppo, policy, &*env, seed, steps).expect("trainer");
    let iters = steps.div_ceil(trainer.steps_per_iteration());
    let t0 = std::time::Instant::now();
    let every: u64 =
        std::env::var("GRDC_LOG_EVERY").ok().and_then(|v| v.parse().ok()).unwrap_or(10);
    let mut window: Vec<f64> = Vec::new();
    for it in 1..=iters {
        let st = trainer.iterate(&mut *env).expect("iterate");
        // GRDC's prune lines, on standard error beside the JSON lines.
        st.update.notes.iter().for_each(|n| eprintln!("{n}"));
        for (r, l) in st.rollout.returns.iter().zip(&st.rollout.lengths) {
            window.push(r / f64::from((*l).max(1)));
        }
        if it % every == 0 || it == iters {
            let mean = window.iter().sum::<f64>() / window.len().max(1) as f64;
            window.clear();
            let active = st.update.extra.iter().find(|(k, _)| k == "roles/active").map(|x| x.1);
            let finite = st.update.policy_loss.is_finite() && st.update.value_loss.is_finite();
            println!(
                "{}",
                serde_json::json!({
                    "algo": algo, "env": env_name, "seed": seed, "iteration": it,
                    "env_step": it * trainer.steps_per_iteration(), "train_step_reward": mean,
                    "roles_active": active, "entropy": st.update.entropy, "finite": finite,
                    "actor_grad_norm": st.update.actor_grad_norm, "approx_kl": st.update.approx_kl,
                    "clip_frac": st.update.clip_frac, "value_loss": st.update.value_loss,
                    "secs": t0.elapsed().as_secs_f64(),
                })
            );
        }
    }
    let ev = evaluate(&mut *trainer.policy, &mut *eval_env, 32);
    let mean = ev.iter().sum::<f64>() / ev.len() as f64;
    println!(
        "{}",
        serde_json::json!({"final": true, "algo": algo, "env": env_name, "seed": seed, "env_steps": steps,
            "eval_mean_step_reward": mean, "episodes": ev.len(), "secs": t0.elapsed().as_secs_f64(),
            "extra": trainer.policy.extra_state()})
    );
}
