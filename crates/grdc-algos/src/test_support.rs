//! Shared helpers of the policies' unit tests: the sizes of a small team, its observations
//! and visibility, one joint step of `B` envs, acting on it, the one-step chunk batch of
//! what was acted, and `L`-step episodes acted step by step into a chunk batch.

use crate::mappo::ModelConfig;
use grdc_nn::{Adam, AdamConfig, Grads, Linear, ParamStore, Tape};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use crate::comm::model::CommInput;
use crate::policy::{ActMode, ChunkBatch, MacroStep, Policy, StepInput, StepOutput};

/// Agents per team.
pub(crate) const N: usize = 5;
/// Observation size.
pub(crate) const O: usize = 6;
/// Actions.
pub(crate) const A: usize = 4;
/// Hidden size.
pub(crate) const H: usize = 8;
/// State size.
pub(crate) const S: usize = 7;
/// Envs of a joint step.
pub(crate) const B: usize = 2;

/// MAPPO's network options at hidden size `H`.
pub(crate) fn model() -> ModelConfig {
    ModelConfig { hidden: H, ..Default::default() }
}

/// Deterministic observations `[groups, N, O]`.
pub(crate) fn obs(groups: usize, salt: f32) -> Vec<f32> {
    (0..groups * N * O).map(|i| ((i as f32 + salt) * 0.731).sin()).collect()
}

/// `x Wᵀ + b` of `lin` on one row, from the parameters in `store`.
pub(crate) fn apply(store: &ParamStore, lin: &Linear, x: &[f32]) -> Vec<f32> {
    let w = store.get(lin.weight).data();
    let b = lin.bias.map(|b| store.get(b).data());
    (0..lin.out_features)
        .map(|o| {
            let dot: f32 = (0..lin.in_features).map(|i| w[o * lin.in_features + i] * x[i]).sum();
            dot + b.map_or(0.0, |b| b[o])
        })
        .collect()
}

/// Change one agent's observation row in a way its input LayerNorm does not remove (a
/// constant shift of the row would be).
pub(crate) fn perturb(row: &mut [f32]) {
    row.iter_mut().enumerate().for_each(|(c, v)| *v += if c % 2 == 0 { 2.0 } else { -1.5 });
}

/// `f` on the inputs of one team step of `N` agents at an episode start: actor inputs `x`,
/// `alive`, zero recurrent states of `state` values per agent, the [`visibility`] below.
pub(crate) fn with_team_step<R>(
    x: &[f32],
    alive: &[f32],
    state: usize,
    f: impl FnOnce(&CommInput<'_>) -> R,
) -> R {
    let h0 = vec![0.0; N * state];
    let vis = visibility();
    f(&CommInput { steps: 1, groups: 1, n: N, x, visible: &vis, alive, masks: &[0.0], h0: &h0 })
}

/// Visibility of one team: 0 ↔ 1 and 2 → 3 (one-sided); 4 isolated.
pub(crate) fn visibility() -> Vec<f32> {
    let mut v = vec![0.0; N * N];
    v[1] = 1.0;
    v[N] = 1.0;
    v[2 * N + 3] = 1.0;
    v
}

/// The inputs of one joint step of `B` envs of `N` agents (shapes of [`StepInput`];
/// `h [B, N, H]` serves as both recurrent states).
pub(crate) struct StepData {
    pub obs: Vec<f32>,
    pub state: Vec<f32>,
    pub avail: Vec<f32>,
    pub visible: Vec<f32>,
    pub alive: Vec<f32>,
    pub masks: Vec<f32>,
    pub h: Vec<f32>,
}

impl StepData {
    fn envs(&self) -> usize {
        self.masks.len()
    }
}

/// `policy.act` on `d`; returns `(actions, log_probs, values)`.
pub(crate) fn act(
    policy: &mut dyn Policy,
    d: &StepData,
    mode: ActMode<'_>,
) -> (Vec<u32>, Vec<f32>, Vec<f32>) {
    let b = d.envs();
    let dims = policy.dims();
    let rows = b * dims.n_agents;
    let input = StepInput {
        num_envs: b,
        obs: &d.obs,
        state: &d.state,
        avail: &d.avail,
        visible: &d.visible,
        alive: &d.alive,
        masks: &d.masks,
        h_actor: &d.h,
        h_critic: &d.h,
    };
    let (mut a, mut lp, mut v) = (vec![0u32; rows], vec![0.0; rows], vec![0.0; rows]);
    let mut aux = vec![0u32; rows];
    let mut ha = vec![0.0; rows * dims.actor_hidden];
    let mut hc = vec![0.0; rows * dims.critic_hidden];
    let mut out = StepOutput {
        actions: &mut a,
        aux_actions: &mut aux,
        log_probs: &mut lp,
        values: &mut v,
        h_actor: &mut ha,
        h_critic: &mut hc,
        macro_step: None,
    };
    policy.act(&input, mode, &mut out);
    (a, lp, v)
}

/// The chunk batch of one step (`L = 1`, `C = B`) holding `d` and what was acted on it.
pub(crate) fn batch(d: &StepData, actions: Vec<u32>, lp: Vec<f32>, v: Vec<f32>) -> ChunkBatch {
    let rows = actions.len();
    ChunkBatch {
        len: 1,
        chunks: d.envs(),
        obs: d.obs.clone(),
        state: d.state.clone(),
        avail: d.avail.clone(),
        visible: d.visible.clone(),
        alive: d.alive.clone(),
        masks: d.masks.clone(),
        valid: vec![1.0; d.envs()],
        rewards: vec![0.0; d.envs()],
        active: d.alive.clone(),
        actions,
        aux_actions: vec![0; rows],
        old_log_probs: lp,
        advantages: vec![0.0; rows],
        old_values: v.clone(),
        returns: v,
        h_actor0: d.h.clone(),
        h_critic0: d.h.clone(),
        ..ChunkBatch::default()
    }
}

/// `L` steps of `B` envs: observations, states, visibility, a death in env 1 from step 1,
/// and an episode start of env 0 at step 2.
pub(crate) struct Steps {
    pub l: usize,
    pub obs: Vec<f32>,
    pub state: Vec<f32>,
    pub avail: Vec<f32>,
    pub visible: Vec<f32>,
    pub alive: Vec<f32>,
    pub masks: Vec<f32>,
}

pub(crate) fn steps(l: usize) -> Steps {
    let mut alive = vec![1.0; l * B * N];
    let mut masks = vec![1.0; l * B];
    for t in 0..l {
        if t >= 1 {
            alive[(t * B + 1) * N + 2] = 0.0;
        }
        if t == 2 {
            masks[t * B] = 0.0;
        }
    }
    masks[0] = 0.0;
    masks[1] = 0.0;
    Steps {
        l,
        obs: (0..l).flat_map(|t| obs(B, t as f32 * 1.7)).collect(),
        state: (0..l * B * S).map(|i| (i as f32 * 0.3).cos()).collect(),
        avail: vec![1.0; l * B * N * A],
        visible: (0..l * B).flat_map(|_| visibility()).collect(),
        alive,
        masks,
    }
}

/// Act step by step (sampling with `seed`), returning the chunk batch of what was acted
/// (`C = B` chunks of length `L`) with the team rewards `rewards`.
pub(crate) fn rollout(p: &mut dyn Policy, d: &Steps, seed: u64) -> ChunkBatch {
    let dims = p.dims();
    let (ha, hc) = (dims.actor_hidden, dims.critic_hidden);
    let rows = B * N;
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let (mut h_actor, mut h_critic) = (vec![0.0; rows * ha], vec![0.0; rows * hc]);
    let mut batch = ChunkBatch { len: d.l, chunks: B, ..ChunkBatch::default() };
    batch.h_actor0 = h_actor.clone();
    batch.h_critic0 = h_critic.clone();
    for t in 0..d.l {
        let sl = |v: &[f32], w: usize| v[t * B * w..(t + 1) * B * w].to_vec();
        let input = StepInput {
            num_envs: B,
            obs: &sl(&d.obs, N * O),
            state: &sl(&d.state, S),
            avail: &sl(&d.avail, N * A),
            visible: &sl(&d.visible, N * N),
            alive: &sl(&d.alive, N),
            masks: &sl(&d.masks, 1),
            h_actor: &h_actor,
            h_critic: &h_critic,
        };
        let (mut flags, mut macro_lp) = (vec![0.0; B], vec![0.0; rows]);
        let macro_step = p.macro_critic().then_some((&mut flags[..], &mut macro_lp[..]));
        let (a, lp, v, ha2, hc2, aux) = act_with(p, &input, ActMode::Sample(&mut rng), macro_step);
        if p.macro_critic() {
            batch.macro_flags.extend(flags);
            batch.macro_old_log_probs.extend(macro_lp);
        }
        batch.actions.extend(a);
        batch.aux_actions.extend(aux);
        batch.old_log_probs.extend(lp);
        batch.old_values.extend(v);
        (h_actor, h_critic) = (ha2, hc2);
    }
    batch.obs = d.obs.clone();
    batch.state = d.state.clone();
    batch.avail = d.avail.clone();
    batch.visible = d.visible.clone();
    batch.alive = d.alive.clone();
    batch.masks = d.masks.clone();
    batch.valid = vec![1.0; d.l * B];
    batch.active = d.alive.clone();
    batch.rewards = (0..d.l * B).map(|i| (i as f32 * 0.9).sin()).collect();
    batch.advantages = vec![0.0; d.l * B * N];
    batch.returns = batch.old_values.clone();
    batch
}

/// The team-step input of `B` envs from step 0 of `d`, with recurrent states `h_actor`
/// and `h_critic`.
pub(crate) fn first_step_input<'a>(
    d: &'a Steps,
    h_actor: &'a [f32],
    h_critic: &'a [f32],
) -> StepInput<'a> {
    StepInput {
        num_envs: B,
        obs: &d.obs[..B * N * O],
        state: &d.state[..B * S],
        avail: &d.avail[..B * N * A],
        visible: &d.visible[..B * N * N],
        alive: &d.alive[..B * N],
        masks: &d.masks[..B],
        h_actor,
        h_critic,
    }
}

pub(crate) fn greedy(p: &mut dyn Policy, d: &Steps) -> Vec<u32> {
    let dims = p.dims();
    let rows = B * N;
    let (ha, hc) = (vec![0.0; rows * dims.actor_hidden], vec![0.0; rows * dims.critic_hidden]);
    act_on(p, &first_step_input(d, &ha, &hc), ActMode::Greedy).0
}

/// What one `act` wrote: `(actions, log_probs, values, h_actor, h_critic, aux_actions)`.
pub(crate) type Acted = (Vec<u32>, Vec<f32>, Vec<f32>, Vec<f32>, Vec<f32>, Vec<u32>);

/// `p.act` on `input`.
pub(crate) fn act_on(p: &mut dyn Policy, input: &StepInput<'_>, mode: ActMode<'_>) -> Acted {
    act_with(p, input, mode, None)
}

/// `p.act` on `input`, the macro choice written to `macro_step = (flags [B], log_probs
/// [B·N])` where given.
fn act_with(
    p: &mut dyn Policy,
    input: &StepInput<'_>,
    mode: ActMode<'_>,
    macro_step: Option<(&mut [f32], &mut [f32])>,
) -> Acted {
    let dims = p.dims();
    let rows = input.num_envs * N;
    let (mut a, mut lp, mut v) = (vec![0u32; rows], vec![0.0; rows], vec![0.0; rows]);
    let (mut ha, mut hc) =
        (vec![0.0; rows * dims.actor_hidden], vec![0.0; rows * dims.critic_hidden]);
    let mut aux = vec![0u32; rows];
    let mut out = StepOutput {
        actions: &mut a,
        aux_actions: &mut aux,
        log_probs: &mut lp,
        values: &mut v,
        h_actor: &mut ha,
        h_critic: &mut hc,
        macro_step: macro_step.map(|(flags, log_probs)| MacroStep { flags, log_probs }),
    };
    p.act(input, mode, &mut out);
    (a, lp, v, ha, hc, aux)
}

/// `steps` Adam steps (learning rate `lr`) on the auxiliary loss of `p` alone over the fixed
/// `batch`; the loss before the first and before the last step.
pub(crate) fn aux_loss_descent(
    p: &mut dyn Policy,
    batch: &ChunkBatch,
    lr: f32,
    steps: usize,
) -> (f32, f32) {
    let mut adam = Adam::new(AdamConfig { lr, ..AdamConfig::default() }, p.actor_params());
    let (mut first, mut last) = (None, 0.0);
    for _ in 0..steps {
        let mut tape = Tape::new(p.actor_params());
        let ev = p.evaluate_actor(&mut tape, batch, &mut ChaCha8Rng::seed_from_u64(0));
        let aux = ev.aux_loss.expect("an auxiliary loss");
        last = tape.item(aux);
        first.get_or_insert(last);
        let mut g = Grads::new();
        tape.backward(aux, 1.0, &mut g);
        drop(tape);
        adam.step(p.actor_params_mut(), &g);
    }
    (first.expect("at least one step"), last)
}
