//! [`T2macPolicy`]: T2MAC on the MAPPO chassis — the actor of [`super::model`] with
//! MAPPO's centralised recurrent critic and loss, plus the target selector's cross-entropy
//! as the auxiliary actor loss. The original's QMIX mixer is replaced by the chassis'
//! critic (porting rule C4 of spec `baselines.md`), and its selector, trained there by a
//! separate Adam inside the forward pass, is trained here by the actor's optimiser in the
//! PPO update.
//!
//! The actor has no noise: the update's re-evaluation of a stored step gives the rollout's
//! sends whenever the parameters have not moved.

use grdc_nn::{ParamStore, Tape};
use rand_chacha::ChaCha8Rng;

use super::config::T2macConfig;
use super::fusion::uncertainty;
use super::model::{T2macActor, T2macBuffers};
use crate::comm::model::CommInput;
use crate::keyed::edge_density;
use crate::mappo::{MappoPolicy, ModelConfig};
use crate::options::OptionError;
use crate::policy::{
    ActMode, ActorEval, ChunkBatch, Policy, PolicyDims, StepInput, StepOutput, act_on_tape,
    actor_inputs,
};

/// The metric keys of [`T2macPolicy`].
const METRICS: [&str; 5] = [
    "t2mac/send_rate",
    "t2mac/label_rate",
    "t2mac/selector_loss",
    "t2mac/uncertainty",
    "t2mac/received_share",
];

/// T2MAC.
pub struct T2macPolicy {
    dims: PolicyDims,
    model: ModelConfig,
    cfg: T2macConfig,
    actor_store: ParamStore,
    actor: T2macActor,
    /// MAPPO's critic (its actor half is unused).
    critic: MappoPolicy,
    scratch: Scratch,
}

#[derive(Default)]
struct Scratch {
    x: Vec<f32>,
    selector_x: Vec<f32>,
    bufs: T2macBuffers,
    arena: Option<grdc_nn::Arena>,
}

impl T2macPolicy {
    /// Build T2MAC with parameters initialised from `rng`.
    pub fn new(
        n_agents: usize,
        obs_dim: usize,
        state_dim: usize,
        n_actions: usize,
        model: ModelConfig,
        cfg: T2macConfig,
        rng: &mut ChaCha8Rng,
    ) -> Result<Self, OptionError> {
        cfg.validate()?;
        model.validate()?;
        let input = obs_dim + if model.actor_agent_id { n_agents } else { 0 };
        let mut actor_store = ParamStore::new();
        let actor = T2macActor::new(
            &mut actor_store,
            n_agents,
            obs_dim,
            input,
            n_actions,
            &model,
            &cfg,
            rng,
        );
        let critic = MappoPolicy::new(n_agents, obs_dim, state_dim, n_actions, model.clone(), rng);
        // The chassis' sizes: the actor's recurrent state has MAPPO's width.
        let dims = critic.dims();
        Ok(Self { dims, model, cfg, actor_store, actor, critic, scratch: Scratch::default() })
    }

    /// The actor network.
    pub fn actor(&self) -> &T2macActor {
        &self.actor
    }

    /// The actor's inputs and the selector's (every observation row with its agent id).
    fn fill_inputs(&self, obs: &[f32], x: &mut Vec<f32>, selector_x: &mut Vec<f32>) {
        let (n, o) = (self.dims.n_agents, self.dims.obs_dim);
        actor_inputs(obs, o, n, self.model.actor_agent_id, x);
        actor_inputs(obs, o, n, true, selector_x);
    }
}

impl Policy for T2macPolicy {
    fn name(&self) -> &str {
        "t2mac"
    }

    crate::policy::chassis_accessors!();

    fn act(&mut self, input: &StepInput<'_>, mode: ActMode<'_>, out: &mut StepOutput<'_>) {
        let n = self.dims.n_agents;
        let mut s = std::mem::take(&mut self.scratch);
        self.fill_inputs(input.obs, &mut s.x, &mut s.selector_x);
        let inp = CommInput::of_step(input, n, &s.x);
        act_on_tape(&self.actor_store, &mut s.arena, input.avail, mode, out, |tape| {
            let fwd = self.actor.forward(tape, &inp, &s.selector_x, &mut s.bufs);
            (fwd.hs, fwd.logits)
        });
        self.scratch = s;
        self.critic.critic_values(None, input, out.values, out.h_critic);
    }

    fn evaluate_actor(
        &self,
        tape: &mut Tape<'_>,
        batch: &ChunkBatch,
        _rng: &mut ChaCha8Rng,
    ) -> ActorEval {
        let PolicyDims { n_agents: n, n_actions: a, .. } = self.dims;
        let rows = batch.len * batch.chunks * n;
        let (mut x, mut selector_x) = (Vec::new(), Vec::new());
        self.fill_inputs(&batch.obs, &mut x, &mut selector_x);
        let inp = CommInput::of_batch(batch, n, &x);
        let mut bufs = T2macBuffers::default();
        let fwd = self.actor.forward(tape, &inp, &selector_x, &mut bufs);
        let avail = tape.constant_slice([rows, a], &batch.avail);
        let dist = tape.masked_categorical(fwd.logits, Some(avail), &batch.actions);
        let send_rate = edge_density(&bufs.send, &batch.alive, &batch.active, n);
        let (u, received) = final_opinions(
            tape.data(fwd.evidence),
            &bufs.fused,
            &batch.active,
            self.cfg.fused_scale,
            a,
        );
        let (ce, label_rate) =
            self.actor.selector_loss(tape, &fwd, &batch.alive, &batch.active, &mut bufs);
        let stats = vec![
            (METRICS[0], send_rate),
            (METRICS[1], label_rate),
            (METRICS[2], tape.item(ce)),
            (METRICS[3], u),
            (METRICS[4], received),
        ];
        let aux_loss =
            (self.cfg.selector_coef > 0.0).then(|| tape.scale(ce, self.cfg.selector_coef));
        ActorEval::of(dist, aux_loss, stats)
    }

    fn metric_keys(&self) -> Vec<String> {
        METRICS.iter().map(|k| k.to_string()).collect()
    }
}

/// Two means over the rows weighted by `weights` of the final opinions of (E8),
/// `E = e + β ê`: the uncertainty `A / (Σ_k E_k + A)` and the received share of the
/// evidence `Σ_k β ê_k / Σ_k E_k`.
///
/// # Shapes
/// `evidence [R, A]`, `fused [R, A]`, `weights [R]`.
pub(crate) fn final_opinions(
    evidence: &[f32],
    fused: &[f32],
    weights: &[f32],
    beta: f32,
    a: usize,
) -> (f32, f32) {
    let (mut u, mut share, mut total) = (0.0f64, 0.0f64, 0.0f64);
    let beta = f64::from(beta);
    for (r, &w) in weights.iter().enumerate().filter(|(_, w)| **w > 0.0) {
        let own: f64 = evidence[r * a..(r + 1) * a].iter().map(|&e| f64::from(e)).sum();
        let got: f64 = beta * fused[r * a..(r + 1) * a].iter().map(|&e| f64::from(e)).sum::<f64>();
        let w = f64::from(w);
        u += w * uncertainty(own + got, a);
        if own + got > 0.0 {
            share += w * got / (own + got);
        }
        total += w;
    }
    if total == 0.0 { (0.0, 0.0) } else { ((u / total) as f32, (share / total) as f32) }
}
