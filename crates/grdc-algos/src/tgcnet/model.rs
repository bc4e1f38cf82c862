//! TGCNet's actor on the MAPPO chassis, for all agents of `T = L·G` teams (rows
//! `r = (l·G + g)·N + i`; spec `baselines.md` §3.3, the original's `tgcnet.py`).
//!
//! ```text
//! (T1) h_i = LN(GRU(MLP(LN(x_i)), h_i^{t−1}))                       MAPPO's recurrent body
//! (T2) ℓ_ij^k = W_s^k tanh(W_q^k h_i + W_κ^k h_j) + b_s^k ∈ ℝ²      graph head k = 1..K_e
//!      (graph = "code": W_q^k c + W_κ^k c with c = [h_1 ‖ … ‖ h_N], the same for every pair)
//! (T3) y_ij^k = [ℓ_ij,on^k + g_ij,on^k > ℓ_ij,off^k + g_ij,off^k],
//!      ∂y/∂ℓ = ∂ softmax((ℓ + g)/τ)_on / ∂ℓ            (straight-through; "code": none)
//! (T4) a_ij = 1 − Π_k (1 − y_ij^k)  for living i ≠ j,   a_ii = 1,   else 0
//! (T5) m_i = ReLU(W_e [a_i1 h_1 ‖ … ‖ a_iN h_N] + b_e)
//! (T6) x^0 = m;  z = LN(x + MHA(x)),  x ← LN(z + W_2 ReLU(W_1 z))    L_d blocks,
//!      MHA: K_d heads of size d over the living teammates and i itself,
//!      head_i = Σ_j softmax_j(q_i·k_j / √d) v_j, MHA(x) = W_o [head_1 ‖ … ‖ head_K_d]
//! (T7) logits_i = W_2 LN(act(W_1 [h_i ‖ x_i]))
//! ```
//! (T3) is the hard Gumbel-softmax over the two logits (on, off) of an edge; (T4) is the
//! original's "OR across heads" (the maximum of 0/1 values) written so that its gradient
//! reaches every head. (T5) is the original's linear layer on the masked concatenation of
//! all hidden states: one weight block per agent index, so the layer grows with `N`.
//! Messages are those of the same step and do not enter the recurrence (porting rule C5).

use grdc_nn::ops::Activation;
use grdc_nn::{LayerNorm, Linear, ParamStore, Tape, Var};
use rand_chacha::ChaCha8Rng;

use super::config::{GraphMode, TgcConfig, TgcCritic};
use crate::comm::model::CommInput;
use crate::keyed::{GraphCritic, KeyedActor, KeyedNoise, edge_density};
use crate::mappo::{ModelConfig, PolicyMlp, RecurrentBody};
use crate::options::OptionError;
use crate::policy::ChunkBatch;

/// One head of the hard-attention graph, (T2).
#[derive(Debug, Clone)]
pub struct GraphHead {
    /// `W_q^k` (receiver query).
    pub query: Linear,
    /// `W_κ^k` (sender key).
    pub key: Linear,
    /// `W_s^k, b_s^k`: the two logits (off, on).
    pub score: Linear,
}

/// One transformer block across agents, (T6).
#[derive(Debug, Clone)]
pub struct Block {
    /// Query, key and value projections (all heads side by side).
    pub qkv: [Linear; 3],
    /// The output projection of the heads.
    pub out: Linear,
    /// LayerNorm after the attention residual.
    pub ln_attn: LayerNorm,
    /// `W_1` (`H → 2H`).
    pub ffn_in: Linear,
    /// `W_2` (`2H → H`).
    pub ffn_out: Linear,
    /// LayerNorm after the feed-forward residual.
    pub ln_ffn: LayerNorm,
}

/// The actor's parameters (registered under `actor.*`).
#[derive(Debug, Clone)]
pub struct TgcActor {
    /// The trajectory encoder, (T1).
    pub body: RecurrentBody,
    /// The graph heads, (T2).
    pub graph: Vec<GraphHead>,
    /// `W_e, b_e` of (T5) (`N·H → H`).
    pub encoder: Linear,
    /// The blocks, (T6).
    pub blocks: Vec<Block>,
    /// Policy MLP, (T7).
    pub policy: PolicyMlp,
    /// Hidden size `H`.
    pub hidden: usize,
    /// Actor input size (observation plus optional agent id).
    pub input: usize,
    /// Agents per team `N`.
    pub n: usize,
    cfg: TgcConfig,
}

/// Buffers of a forward, kept between rollout steps so that a step allocates nothing.
#[derive(Debug, Default)]
pub struct TgcBuffers {
    /// `[T, N, N]`: 1 for living pairs `i ≠ j`.
    pairs: Vec<f32>,
    /// `[T, N, N]`: the identity of every team.
    eye: Vec<f32>,
    /// `[T, N, N]`: the attention mask of (T6), living pairs and `i` itself.
    attend: Vec<f32>,
    /// One head's noise `[T·N·N, 2]`, or the hard edges of the `code` graph.
    head: Vec<f32>,
    /// The outputs of a block's attention heads.
    heads: Vec<Var>,
}

/// Values of one forward (vars on the caller's tape; `R = T·N`).
#[derive(Debug, Clone, Copy)]
pub struct TgcOutput {
    /// `h [R, H]`, (T1).
    pub h: Var,
    /// Raw GRU states `[L, G·N, H]` (the recurrent state to store).
    pub hs: Var,
    /// The adjacency `a [T, N, N]` of (T4), self loops included.
    pub adjacency: Var,
    /// The messages `m [R, H]` of (T5).
    pub message: Var,
    /// Action logits `[R, A]`, (T7).
    pub logits: Var,
}

impl KeyedActor for TgcActor {
    type Config = TgcConfig;
    type Output = TgcOutput;
    type Buffers = TgcBuffers;
    const NAME: &'static str = "tgcnet";
    const NOISE_DOMAIN: u64 = 0x5447_434e_6574;
    const NOISE: KeyedNoise = KeyedNoise::Gumbel;

    fn validate(cfg: &TgcConfig) -> Result<(), OptionError> {
        cfg.validate()
    }

    /// Register the actor under `actor.*` in `store` for teams of `n` agents.
    fn new(
        store: &mut ParamStore,
        n: usize,
        input: usize,
        n_actions: usize,
        model: &ModelConfig,
        cfg: &TgcConfig,
        rng: &mut ChaCha8Rng,
    ) -> Self {
        let h = model.hidden;
        let body = RecurrentBody::new(store, "actor", input, model, rng);
        let graph_in = match cfg.graph {
            GraphMode::Paper => h,
            GraphMode::Code => n * h,
        };
        let d = cfg.graph_dim;
        let graph = (0..cfg.graph_heads)
            .map(|k| {
                let name = |what: &str| format!("actor.tgc.graph.{k}.{what}");
                GraphHead {
                    query: Linear::new(store, &name("query"), graph_in, d, 1.0, rng),
                    key: Linear::with_bias(store, &name("key"), graph_in, d, 1.0, false, rng),
                    score: Linear::new(store, &name("score"), d, 2, 1.0, rng),
                }
            })
            .collect();
        let relu = 2f32.sqrt();
        let encoder = Linear::new(store, "actor.tgc.encoder", n * h, h, relu, rng);
        let width = cfg.block_heads * cfg.head_dim;
        let blocks = (0..cfg.blocks)
            .map(|b| {
                let name = |what: &str| format!("actor.tgc.block.{b}.{what}");
                Block {
                    qkv: [
                        Linear::new(store, &name("query"), h, width, 1.0, rng),
                        Linear::new(store, &name("key"), h, width, 1.0, rng),
                        Linear::new(store, &name("value"), h, width, 1.0, rng),
                    ],
                    out: Linear::new(store, &name("out"), width, h, 1.0, rng),
                    ln_attn: LayerNorm::new(store, &name("ln_attn"), h),
                    ffn_in: Linear::new(store, &name("ffn_in"), h, 2 * h, relu, rng),
                    ffn_out: Linear::new(store, &name("ffn_out"), 2 * h, h, 1.0, rng),
                    ln_ffn: LayerNorm::new(store, &name("ln_ffn"), h),
                }
            })
            .collect();
        let policy = PolicyMlp::new(store, 2 * h, n_actions, model, rng);
        Self { body, graph, encoder, blocks, policy, hidden: h, input, n, cfg: cfg.clone() }
    }

    /// Values of keyed noise per observation row that a forward reads: `K_e · N · 2`, in
    /// the order (head, sender, off/on).
    fn noise_per_row(&self) -> usize {
        self.cfg.graph_heads * self.n * 2
    }

    /// The full forward, (T1)–(T7). `noise [R, K_e·N·2]` (see [`Self::noise_per_row`]) is
    /// the Gumbel noise of the graph; `None` (greedy acting) takes the arg-max of the edge
    /// logits.
    ///
    /// # Shapes
    /// See [`CommInput`] (`visible` is not read) and [`TgcOutput`]; `R = L·G·N`.
    fn forward(
        &self,
        tape: &mut Tape<'_>,
        inp: &CommInput<'_>,
        noise: Option<&[f32]>,
        bufs: &mut TgcBuffers,
    ) -> TgcOutput {
        let (l, g, n, hid) = (inp.steps, inp.groups, inp.n, self.hidden);
        assert_eq!(n, self.n, "TgcActor: built for {} agents, input has {n}", self.n);
        let t = l * g;
        if let Some(z) = noise {
            assert_eq!(z.len(), t * n * self.noise_per_row(), "TgcActor: noise size");
        }
        // (T1)
        let (h, hs) =
            self.body.forward_teams(tape, (l, g, n), self.input, inp.x, inp.h0, inp.masks);
        fill_masks(inp.alive, t, n, bufs);
        // (T2)–(T4)
        let edges = self.graph_edges(tape, h, t, noise, bufs);
        let pairs = tape.constant_slice([t, n, n], &bufs.pairs);
        let eye = tape.constant_slice([t, n, n], &bufs.eye);
        let a = tape.mul(edges, pairs);
        let a = tape.add(a, eye);
        // (T5) as Σ_j a_ij W_e^{(j)} h_j: the weight blocks `W_e [H, N·H]` → `[N, H, H]`
        // apply to the agents of their index, then the adjacency sums the senders.
        let w = tape.param(self.encoder.weight);
        let w = tape.reshape(w, [hid, n, hid]);
        let w = tape.transpose(w, 0, 1);
        let by_slot = tape.reshape(h, [t, n, hid]);
        let by_slot = tape.transpose(by_slot, 0, 1);
        let projected = tape.bmm_t(by_slot, w, false, true);
        let projected = tape.transpose(projected, 0, 1);
        let summed = tape.bmm(a, projected);
        let summed = tape.reshape(summed, [t * n, hid]);
        let bias = tape.param(self.encoder.bias.expect("the encoder has a bias"));
        let summed = tape.add(summed, bias);
        let message = tape.relu(summed);
        let mut x = message;
        // (T6)
        let attend = tape.constant_slice([t, n, n], &bufs.attend);
        for block in &self.blocks {
            x = self.block(tape, block, x, attend, t, &mut bufs.heads);
        }
        // (T7)
        let pin = tape.concat(&[h, x], 1);
        let logits = self.policy.forward(tape, pin);
        TgcOutput { h, hs, adjacency: a, message, logits }
    }

    fn step_outputs(out: &TgcOutput) -> (Var, Var) {
        (out.hs, out.logits)
    }

    fn metric_keys(&self) -> Vec<String> {
        vec!["tgcnet/edge_density".to_string()]
    }

    fn graph_critic(&self) -> Option<GraphCritic> {
        let with_state = match self.cfg.critic {
            TgcCritic::State => return None,
            TgcCritic::Coarsened => false,
            TgcCritic::CoarsenedState => true,
        };
        Some(GraphCritic { dim: self.cfg.coarsen_dim, with_state })
    }

    fn adjacency(out: &TgcOutput) -> Option<Var> {
        Some(out.adjacency)
    }

    fn evaluate_terms(
        &self,
        tape: &mut Tape<'_>,
        out: &TgcOutput,
        inp: &CommInput<'_>,
        batch: &ChunkBatch,
    ) -> (Option<Var>, Vec<(&'static str, f32)>) {
        let density = edge_density(tape.data(out.adjacency), &batch.alive, &batch.active, inp.n);
        (None, vec![("tgcnet/edge_density", density)])
    }
}

impl TgcActor {
    /// The edge indicators `[T, N, N]` of (T2)–(T4) before the living-pair mask: the OR
    /// over the graph heads.
    fn graph_edges(
        &self,
        tape: &mut Tape<'_>,
        h: Var,
        t: usize,
        noise: Option<&[f32]>,
        bufs: &mut TgcBuffers,
    ) -> Var {
        let (n, per_row) = (self.n, self.noise_per_row());
        let mut none_off: Option<Var> = None;
        for (k, head) in self.graph.iter().enumerate() {
            let y = match self.cfg.graph {
                GraphMode::Paper => {
                    let logits = pair_logits(tape, head, h, n);
                    head_noise(noise, k, t, n, per_row, &mut bufs.head);
                    let z = tape.constant_slice([t * n * n, 2], &bufs.head);
                    let y = tape.gumbel_softmax(logits, z, self.cfg.tau, true, None);
                    let on = tape.narrow(y, 1, 1, 1);
                    tape.reshape(on, [t, n, n])
                }
                GraphMode::Code => {
                    let c = tape.reshape(h, [t, n * self.hidden]);
                    let q = head.query.forward(tape, c);
                    let kk = head.key.forward(tape, c);
                    let s = tape.add(q, kk);
                    let s = tape.tanh(s);
                    let logits = head.score.forward(tape, s);
                    code_edges(tape.data(logits), noise, k, t, n, per_row, &mut bufs.head);
                    tape.constant_slice([t, n, n], &bufs.head)
                }
            };
            // 1 − y, multiplied over the heads.
            let off = tape.neg(y);
            let off = tape.add_scalar(off, 1.0);
            none_off = Some(match none_off {
                None => off,
                Some(p) => tape.mul(p, off),
            });
        }
        let p = none_off.expect("at least one graph head");
        let p = tape.neg(p);
        tape.add_scalar(p, 1.0)
    }

    /// One block of (T6) on `x [R, H]`.
    fn block(
        &self,
        tape: &mut Tape<'_>,
        b: &Block,
        x: Var,
        attend: Var,
        t: usize,
        heads: &mut Vec<Var>,
    ) -> Var {
        let (n, d) = (self.n, self.cfg.head_dim);
        let [wq, wk, wv] = &b.qkv;
        let (q, k, v) = (wq.forward(tape, x), wk.forward(tape, x), wv.forward(tape, x));
        let scale = 1.0 / (d as f32).sqrt();
        heads.clear();
        for j in 0..self.cfg.block_heads {
            let part = |tape: &mut Tape<'_>, m: Var| {
                let m = tape.narrow(m, 1, j * d, d);
                tape.reshape(m, [t, n, d])
            };
            let (qh, kh, vh) = (part(tape, q), part(tape, k), part(tape, v));
            heads.push(tape.masked_attention(qh, kh, vh, Some(attend), scale).0);
        }
        let cat = tape.concat(heads, 2);
        let cat = tape.reshape(cat, [t * n, self.cfg.block_heads * d]);
        let o = b.out.forward(tape, cat);
        let z = tape.add(x, o);
        let z = b.ln_attn.forward(tape, z);
        let f = b.ffn_in.forward_act(tape, z, Activation::Relu);
        let f = b.ffn_out.forward(tape, f);
        let y = tape.add(z, f);
        b.ln_ffn.forward(tape, y)
    }
}

/// The edge logits `[T·N·N, 2]` of one graph head in the `paper` mode, (T2): row
/// `(t, i, j)` scores receiver `i`'s query against sender `j`'s key.
fn pair_logits(tape: &mut Tape<'_>, head: &GraphHead, h: Var, n: usize) -> Var {
    let q = head.query.forward(tape, h);
    let k = head.key.forward(tape, h);
    let s = tape.pair_tanh(q, k, n);
    head.score.forward(tape, s)
}

/// Head `k`'s noise `[T·N·N, 2]` out of the per-row noise (row `(t, i)` holds, for every
/// head and sender `j`, the values of (off, on)); zeros when there is none (greedy).
fn head_noise(
    noise: Option<&[f32]>,
    k: usize,
    t: usize,
    n: usize,
    per_row: usize,
    out: &mut Vec<f32>,
) {
    out.clear();
    out.resize(t * n * n * 2, 0.0);
    if let Some(z) = noise {
        for r in 0..t * n {
            let src = &z[r * per_row + k * n * 2..r * per_row + (k + 1) * n * 2];
            out[r * n * 2..(r + 1) * n * 2].copy_from_slice(src);
        }
    }
}

/// The hard edges `[T, N, N]` of one head in the `code` mode, (T3) without a gradient: the
/// team's logits `[T, 2]` (the same for every pair) plus each pair's noise.
fn code_edges(
    logits: &[f32],
    noise: Option<&[f32]>,
    k: usize,
    t: usize,
    n: usize,
    per_row: usize,
    out: &mut Vec<f32>,
) {
    out.clear();
    out.resize(t * n * n, 0.0);
    for team in 0..t {
        let (off, on) = (logits[team * 2], logits[team * 2 + 1]);
        for i in 0..n {
            for j in 0..n {
                let (g_off, g_on) = match noise {
                    Some(z) => {
                        let at = (team * n + i) * per_row + (k * n + j) * 2;
                        (z[at], z[at + 1])
                    }
                    None => (0.0, 0.0),
                };
                out[(team * n + i) * n + j] = f32::from(u8::from(on + g_on > off + g_off));
            }
        }
    }
}

/// The constant masks of a forward from `alive [T, N]`: living pairs `i ≠ j`, the identity,
/// the attention mask (living pairs and the diagonal).
fn fill_masks(alive: &[f32], t: usize, n: usize, bufs: &mut TgcBuffers) {
    assert_eq!(alive.len(), t * n, "TgcActor: alive has {} values for [{t}, {n}]", alive.len());
    for v in [&mut bufs.pairs, &mut bufs.eye, &mut bufs.attend] {
        v.clear();
        v.resize(t * n * n, 0.0);
    }
    for team in 0..t {
        let al = &alive[team * n..(team + 1) * n];
        for i in 0..n {
            for j in 0..n {
                let at = (team * n + i) * n + j;
                let living = al[i] > 0.5 && al[j] > 0.5;
                if i == j {
                    bufs.eye[at] = 1.0;
                    bufs.attend[at] = 1.0;
                } else if living {
                    bufs.pairs[at] = 1.0;
                    bufs.attend[at] = 1.0;
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use grdc_nn::{ParamId, ParamStore, Tape};
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    use super::TgcActor;
    use crate::keyed::KeyedActor;
    use crate::mappo::ModelConfig;
    use crate::tgcnet::config::TgcConfig;

    /// Overwrite parameter `id` with `values` (its size must match).
    fn set(store: &mut ParamStore, id: ParamId, values: &[f32]) {
        store.get_mut(id).data_mut().copy_from_slice(values);
    }

    #[test]
    fn a_block_is_scaled_dot_product_attention_then_the_feed_forward_by_hand() {
        // (T6) for one team of N = 2 agents, H = 3, one head of size d = 2, every bias 0 and
        // the LayerNorms' gains 1 (as built), with the hand-set weights
        //   W_q = [[1,0,0],[0,1,0]],  W_k = [[1,1,0],[0,1,0]],  W_v = [[1,0,0],[0,1,0]],
        //   W_o = [[1,0],[0,1],[0,0]],  W_1 rows (1,0,0), (−1,0,0), 0, 0, 0, 0,
        //   W_2 with W_2[1][0] = 0.5 and W_2[2][1] = 1, else 0,
        // on x_0 = (1, 0, 0), x_1 = (0, 2, 0):
        //   q_0 = (1, 0), q_1 = (0, 2);  k_0 = (1, 0), k_1 = (2, 2);  v_0 = (1, 0), v_1 = (0, 2)
        //   s_ij = q_i·k_j / √d:  s_0 = (1, 2)/√2,  s_1 = (0, 4)/√2
        //   w_i = softmax_j(s_i):  w_0 = (0.3302385, 0.6697615),  w_1 = (0.0558072, 0.9441928)
        //   o_i = W_o Σ_j w_ij v_j:  o_0 = (0.3302385, 1.3395230, 0),  o_1 = (0.0558072, 1.8883856, 0)
        //   z_i = LN(x_i + o_i) (eps 1e-5):  z_0 = (0.6997079, 0.7144621, −1.4141701),
        //                                    z_1 = (−0.6917186, 1.4141006, −0.7223820)
        //   f_i = W_2 ReLU(W_1 z_i) = (0, 0.5·ReLU(z_i0), ReLU(−z_i0)):
        //       f_0 = (0, 0.3498540, 0),  f_1 = (0, 0, 0.6917186)
        //   y_i = LN(z_i + f_i).
        // A scale of 1/d gives y_0 = (0.6176, 0.7929, −1.4106), none (1) gives
        // (0.4253, 0.9554, −1.3807), and the identity for the ReLU y_1 = (−1.1118, 1.3128, −0.2011).
        let want = [0.5336612, 0.8673615, -1.4010227, -1.0488638, 1.3459513, -0.2970875];
        let cfg = TgcConfig { blocks: 1, block_heads: 1, head_dim: 2, ..TgcConfig::default() };
        let model = ModelConfig { hidden: 3, ..ModelConfig::default() };
        let mut store = ParamStore::new();
        let mut rng = ChaCha8Rng::seed_from_u64(0);
        let a = TgcActor::new(&mut store, 2, 4, 3, &model, &cfg, &mut rng);
        let b = &a.blocks[0];
        let [wq, wk, wv] = &b.qkv;
        set(&mut store, wq.weight, &[1.0, 0.0, 0.0, 0.0, 1.0, 0.0]);
        set(&mut store, wk.weight, &[1.0, 1.0, 0.0, 0.0, 1.0, 0.0]);
        set(&mut store, wv.weight, &[1.0, 0.0, 0.0, 0.0, 1.0, 0.0]);
        set(&mut store, b.out.weight, &[1.0, 0.0, 0.0, 1.0, 0.0, 0.0]);
        let mut w1 = [0.0; 18];
        (w1[0], w1[3]) = (1.0, -1.0);
        set(&mut store, b.ffn_in.weight, &w1);
        let mut w2 = [0.0; 18];
        (w2[6], w2[2 * 6 + 1]) = (0.5, 1.0);
        set(&mut store, b.ffn_out.weight, &w2);
        for l in [wq, wk, wv, &b.out, &b.ffn_in, &b.ffn_out] {
            let bias = l.bias.expect("the block's layers have biases");
            store.get_mut(bias).data_mut().fill(0.0);
        }
        let mut tape = Tape::inference(&store);
        let x = tape.constant_slice([2, 3], &[1.0, 0.0, 0.0, 0.0, 2.0, 0.0]);
        let attend = tape.constant_slice([1, 2, 2], &[1.0; 4]);
        let y = a.block(&mut tape, b, x, attend, 1, &mut Vec::new());
        let got = tape.data(y);
        assert_eq!(got.len(), want.len(), "{got:?}");
        for (c, (w, g)) in want.iter().zip(got).enumerate() {
            assert!((w - g).abs() < 1e-5, "value {c}: {g}, by hand {w} ({got:?})");
        }
    }

    /// `y = W x + b` for `W [out, in]`.
    fn affine(store: &ParamStore, l: &grdc_nn::Linear, x: &[f32]) -> Vec<f32> {
        let w = store.get(l.weight).data();
        let b = l.bias.map(|b| store.get(b).data());
        (0..l.out_features)
            .map(|o| {
                let dot: f32 = (0..l.in_features).map(|i| w[o * l.in_features + i] * x[i]).sum();
                dot + b.map_or(0.0, |b| b[o])
            })
            .collect()
    }

    /// LayerNorm with the population variance.
    fn layer_norm(store: &ParamStore, ln: &grdc_nn::LayerNorm, x: &[f32]) -> Vec<f32> {
        let c = x.len() as f32;
        let mean = x.iter().sum::<f32>() / c;
        let var = x.iter().map(|v| (v - mean) * (v - mean)).sum::<f32>() / c;
        let (g, b) = (store.get(ln.weight).data(), store.get(ln.bias).data());
        x.iter()
            .enumerate()
            .map(|(i, v)| (v - mean) / (var + ln.eps).sqrt() * g[i] + b[i])
            .collect()
    }

    /// `Σ_c u_c w_c`.
    fn dot(u: &[f32], w: &[f32]) -> f32 {
        u.iter().zip(w).map(|(a, b)| a * b).sum()
    }

    #[test]
    fn each_head_attends_with_its_own_slice_of_the_projections() {
        // (T6) with two heads of size d = 3 on H = 4 (so the heads' width 6 differs from H),
        // two teams of N = 3, every parameter (biases and LayerNorm gains included) set to
        // distinct values, and a mask that hides agent 2 from agent 0 in team 0 and agent 0
        // from agent 1 in team 1. Head j must use columns j·d .. (j+1)·d of q, k and v and feed
        // rows j·d .. (j+1)·d of the output projection's input; a head reading another head's
        // slice, or the mask ignored, fails the tolerance.
        let (t, n, h, heads, d) = (2, 3, 4, 2, 3);
        let cfg = TgcConfig { blocks: 1, block_heads: heads, head_dim: d, ..TgcConfig::default() };
        let model = ModelConfig { hidden: h, ..ModelConfig::default() };
        let mut store = ParamStore::new();
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let a = TgcActor::new(&mut store, n, 4, 3, &model, &cfg, &mut rng);
        let ids: Vec<ParamId> = store.ids().collect();
        for (p, id) in ids.into_iter().enumerate() {
            let data = store.get_mut(id).data_mut();
            for (i, v) in data.iter_mut().enumerate() {
                *v = (((p * 31 + i * 17) % 23) as f32 - 11.0) / 15.0;
            }
        }
        let x: Vec<f32> = (0..t * n * h).map(|i| ((i * 7 % 13) as f32 - 6.0) / 4.0).collect();
        let mut attend = vec![1.0; t * n * n];
        attend[2] = 0.0; // team 0: agent 0 does not attend to agent 2
        attend[n * n + n] = 0.0; // team 1: agent 1 does not attend to agent 0
        let b = &a.blocks[0];
        let [wq, wk, wv] = &b.qkv;
        let row = |r: usize| &x[r * h..(r + 1) * h];
        let proj = |l| (0..t * n).map(|r| affine(&store, l, row(r))).collect::<Vec<_>>();
        let (q, k, v) = (proj(wq), proj(wk), proj(wv));
        let mut want = Vec::new();
        for team in 0..t {
            for i in 0..n {
                let r = team * n + i;
                let mut cat = vec![0.0; heads * d];
                for j in 0..heads {
                    let cols = j * d..(j + 1) * d;
                    let score: Vec<Option<f32>> = (0..n)
                        .map(|m| {
                            let (s, visible) = (team * n + m, attend[team * n * n + i * n + m]);
                            let qk = dot(&q[r][cols.clone()], &k[s][cols.clone()]);
                            (visible > 0.0).then(|| qk / (d as f32).sqrt())
                        })
                        .collect();
                    let top = score.iter().flatten().fold(f32::NEG_INFINITY, |a, &b| a.max(b));
                    let e: Vec<f32> =
                        score.iter().map(|s| s.map_or(0.0, |s| (s - top).exp())).collect();
                    let total: f32 = e.iter().sum();
                    for m in 0..n {
                        for c in 0..d {
                            cat[j * d + c] += e[m] / total * v[team * n + m][j * d + c];
                        }
                    }
                }
                let o = affine(&store, &b.out, &cat);
                let z: Vec<f32> = row(r).iter().zip(&o).map(|(a, b)| a + b).collect();
                let z = layer_norm(&store, &b.ln_attn, &z);
                let f: Vec<f32> =
                    affine(&store, &b.ffn_in, &z).iter().map(|v| v.max(0.0)).collect();
                let f = affine(&store, &b.ffn_out, &f);
                let y: Vec<f32> = z.iter().zip(&f).map(|(a, b)| a + b).collect();
                want.extend(layer_norm(&store, &b.ln_ffn, &y));
            }
        }
        let mut tape = Tape::inference(&store);
        let xv = tape.constant_slice([t * n, h], &x);
        let mask = tape.constant_slice([t, n, n], &attend);
        let y = a.block(&mut tape, b, xv, mask, t, &mut Vec::new());
        let got = tape.data(y);
        assert_eq!(got.len(), want.len());
        for (c, (w, g)) in want.iter().zip(got).enumerate() {
            assert!((w - g).abs() < 1e-4, "value {c}: {g}, by hand {w}");
        }
    }
}
