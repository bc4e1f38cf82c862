//! Evaluation episodes: a learned policy (greedy or sampled) or a reference policy
//! (`random`, or the env's scripted heuristic) on evaluation envs with their own streams
//! ([`grdc_envs::rng::domain::EVAL_ENV`]).

use grdc_algos::{ActMode, Policy, StepInput, StepOutput};
use grdc_envs::{EnvError, VecEnvApi, rng};

use crate::evalfile::Episode;

/// Who acts in an evaluation.
pub enum Actor<'a> {
    /// A learned policy; `greedy` = arg-max actions.
    Learned {
        /// The policy.
        policy: &'a mut dyn Policy,
        /// Arg-max (true) or sampled actions.
        greedy: bool,
    },
    /// A reference policy of the env: `random` or a scripted one.
    Scripted(&'a str),
}

/// Per-env episode quotas: `episodes` split as evenly as possible over `num_envs` envs, so
/// the result does not favour short episodes.
fn quotas(episodes: usize, num_envs: usize) -> Vec<usize> {
    (0..num_envs).map(|e| episodes / num_envs + usize::from(e < episodes % num_envs)).collect()
}

/// Id of the `k`-th episode of env `e` of `b`: `k · b + e`, the order of an evaluation's
/// episodes and the `episode` of its telemetry.
fn episode_id(k: usize, b: usize, e: usize) -> usize {
    k * b + e
}

/// Run `episodes` episodes on `env` (a freshly built vector: its current outputs start the
/// first episodes) and return them in episode-id order (`k · B + e` for the `k`-th episode of
/// env `e`, as [`StepTelemetry::episode`]), not in the order they finish: two evaluations on
/// the same envs and seed list the episodes that start from the same states at the same
/// positions, whatever their lengths, which is what a paired comparison needs. `seed` seeds
/// the action stream of sampled and scripted actors.
pub fn run_episodes(
    env: &mut dyn VecEnvApi,
    actor: Actor<'_>,
    episodes: usize,
    seed: u64,
) -> Result<Vec<Episode>, EnvError> {
    let mut actor = actor;
    play(env, &mut actor, episodes, seed, None)
}

/// One step of one env of an evaluation, handed to the observer of
/// [`run_episodes_observed`] right after the policy acted.
pub struct StepTelemetry {
    /// Episode id, unique within the evaluation (`per-env episode number × B + env`).
    pub episode: u64,
    /// Step within the episode.
    pub step: u32,
    /// Env index.
    pub env: u32,
    /// [`Policy::step_telemetry`] of that env.
    pub data: serde_json::Value,
}

/// [`run_episodes`] that also hands every counted step's policy telemetry (when the policy
/// records any) to `observe`: a learned policy records it at every step, greedy or sampled,
/// for the length of the call ([`Policy::set_telemetry`]).
pub fn run_episodes_observed(
    env: &mut dyn VecEnvApi,
    actor: Actor<'_>,
    episodes: usize,
    seed: u64,
    observe: &mut dyn FnMut(StepTelemetry),
) -> Result<Vec<Episode>, EnvError> {
    let mut actor = actor;
    set_telemetry(&mut actor, true);
    let out = play(env, &mut actor, episodes, seed, Some(observe));
    set_telemetry(&mut actor, false);
    out
}

/// [`Policy::set_telemetry`] of a learned actor.
fn set_telemetry(actor: &mut Actor<'_>, on: bool) {
    if let Actor::Learned { policy, .. } = actor {
        policy.set_telemetry(on);
    }
}

/// The episode loop of [`run_episodes`], handing each counted step's telemetry to
/// `observe` when given.
fn play(
    env: &mut dyn VecEnvApi,
    actor: &mut Actor<'_>,
    episodes: usize,
    seed: u64,
    mut observe: Option<&mut dyn FnMut(StepTelemetry)>,
) -> Result<Vec<Episode>, EnvError> {
    let spec = env.spec().clone();
    let b = env.num_envs();
    let n = spec.n_agents;
    let quota = quotas(episodes, b);
    let mut done_count = vec![0usize; b];
    let mut out = Vec::with_capacity(episodes);
    let mut actions = vec![0u32; b * n];
    let mut rng = rng::stream(seed, rng::domain::EVAL_ENV, u64::MAX);
    let (mut lp, mut values) = (vec![0.0f32; b * n], vec![0.0f32; b * n]);
    let mut aux = vec![0u32; b * n];
    let mut masks = vec![0.0f32; b];
    let mut policy_bufs = match actor {
        Actor::Learned { policy, .. } => {
            let d = policy.dims();
            Some((
                vec![0.0f32; b * n * d.actor_hidden],
                vec![0.0f32; b * n * d.critic_hidden],
                vec![0.0f32; b * n * d.actor_hidden],
                vec![0.0f32; b * n * d.critic_hidden],
            ))
        }
        Actor::Scripted(_) => None,
    };
    let max_steps = (episodes.div_ceil(b) + 1) * spec.episode_limit.max(1) * 4 + 16;
    let mut steps = 0usize;
    let mut ep_step = vec![0u32; b];
    while out.len() < episodes {
        match actor {
            Actor::Learned { policy, greedy } => {
                let (ha, hc, ha2, hc2) = policy_bufs.as_mut().expect("learned actor buffers");
                let o = env.outputs();
                let input = StepInput {
                    num_envs: b,
                    obs: o.obs,
                    state: o.state,
                    avail: o.avail,
                    visible: o.visible,
                    alive: o.alive,
                    masks: &masks,
                    h_actor: ha,
                    h_critic: hc,
                };
                let mut so = StepOutput {
                    actions: &mut actions,
                    aux_actions: &mut aux,
                    log_probs: &mut lp,
                    values: &mut values,
                    h_actor: ha2,
                    h_critic: hc2,
                    macro_step: None,
                };
                let mode = if *greedy { ActMode::Greedy } else { ActMode::Sample(&mut rng) };
                policy.act(&input, mode, &mut so);
                for e in 0..b {
                    if let Some(observe) = observe.as_mut()
                        && done_count[e] < quota[e]
                        && let Some(data) = policy.step_telemetry(e)
                    {
                        observe(StepTelemetry {
                            episode: episode_id(done_count[e], b, e) as u64,
                            step: ep_step[e],
                            env: e as u32,
                            data,
                        });
                    }
                }
                std::mem::swap(ha, ha2);
                std::mem::swap(hc, hc2);
            }
            Actor::Scripted(name) => env.scripted_actions(name, &mut rng, &mut actions)?,
        }
        env.step(&actions)?;
        let o = env.outputs();
        for (e, ((m, &term), &trunc)) in
            masks.iter_mut().zip(o.terminated).zip(o.truncated).enumerate()
        {
            *m = if term || trunc { 0.0 } else { 1.0 };
            ep_step[e] = if term || trunc { 0 } else { ep_step[e] + 1 };
        }
        for info in env.finished() {
            let e = info.env_index;
            if done_count[e] < quota[e] {
                let id = episode_id(done_count[e], b, e);
                done_count[e] += 1;
                let episode = Episode {
                    episode_return: info.episode_return,
                    length: info.length,
                    won: spec.has_win.then_some(info.won),
                };
                out.push((id, episode));
            }
        }
        steps += 1;
        if steps > max_steps {
            break;
        }
    }
    out.sort_unstable_by_key(|&(id, _)| id);
    Ok(out.into_iter().map(|(_, episode)| episode).collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quotas_sum_to_episodes() {
        assert_eq!(quotas(32, 5), vec![7, 7, 6, 6, 6]);
        assert_eq!(quotas(3, 8).iter().sum::<usize>(), 3);
    }

    #[test]
    fn random_episodes_are_reproducible() {
        let make =
            || grdc_envs::make("cn3", &toml::Table::new(), 4, 3, rng::domain::EVAL_ENV).unwrap();
        let a = run_episodes(make().as_mut(), Actor::Scripted("random"), 6, 1).unwrap();
        let b = run_episodes(make().as_mut(), Actor::Scripted("random"), 6, 1).unwrap();
        assert_eq!(a.len(), 6);
        assert_eq!(a, b);
        assert!(a.iter().all(|e| e.length == 25));
    }

    #[test]
    fn episodes_come_back_by_env_not_by_the_step_they_end() {
        // Env `e`'s stream depends on the seed and `e` only, and focus fire draws no random
        // numbers, so envs 0..6 of a 12-env vector play the episodes of a 6-env vector.
        let run = |b| {
            let mut env =
                grdc_envs::make("protoss_5_vs_5", &toml::Table::new(), b, 0, rng::domain::EVAL_ENV)
                    .unwrap();
            run_episodes(env.as_mut(), Actor::Scripted("focus_fire"), b, 0).unwrap()
        };
        let (six, twelve) = (run(6), run(12));
        assert_eq!(six[..], twelve[..6]);
        // The lengths differ, so the order in which the episodes end is not the env order.
        assert!(twelve.windows(2).any(|w| w[0].length > w[1].length), "{twelve:?}");
    }
}
