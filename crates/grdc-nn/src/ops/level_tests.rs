//! Every op family at every kernel level this CPU has: forward values and input gradients
//! must equal the baseline build's bit for bit, so a run's numbers do not depend on which of
//! the engine's kernel levels the machine offers. Products that matrixmultiply computes
//! (here the weight gradients `gᵀx`, whose `A` is transposed) use its own micro-kernel at
//! every level, so they agree here trivially; docs/engine.md says where their bits may differ
//! between machines. Sizes are odd and above the vector widths so both the vector bodies and
//! the scalar tails run.

use std::sync::Arc;

use crate::kernels::{testable_levels, with_level_cap};
use crate::ops::grdc_ops::EdgeList;
use crate::{Activation, AgentRows, Grads, ParamStore, Tape, Tensor, Var};

/// A deterministic tensor with values in `[-2, 2)`.
fn values(shape: &[usize], seed: u64) -> Tensor {
    let mut s = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
    let n: usize = shape.iter().product();
    let data = (0..n)
        .map(|_| {
            s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            ((s >> 40) as f32 / (1u64 << 24) as f32) * 4.0 - 2.0
        })
        .collect();
    Tensor::from_vec(shape, data)
}

/// A 0/1 tensor with about a quarter zeros, never a row of only zeros (rows of `row` values).
fn mask(shape: &[usize], row: usize, seed: u64) -> Tensor {
    let v = values(shape, seed);
    let data = v
        .data()
        .iter()
        .enumerate()
        .map(|(i, &x)| if i % row == 0 || x > -1.0 { 1.0 } else { 0.0 })
        .collect();
    Tensor::from_vec(shape, data)
}

/// The bits of `Σ f(inputs) ⊙ probe`'s output and of every input's gradient.
fn outputs(inputs: &[Tensor], f: &dyn Fn(&mut Tape<'_>, &[Var]) -> Var) -> Vec<Vec<u32>> {
    let store = ParamStore::new();
    let mut tape = Tape::new(&store);
    let vars: Vec<Var> = inputs.iter().map(|t| tape.input_with_grad(t)).collect();
    let out = f(&mut tape, &vars);
    let probe = values(tape.shape(out).dims(), 7);
    let p = tape.constant(&probe);
    let prod = tape.mul(out, p);
    let loss = tape.sum(prod);
    tape.backward(loss, 1.0, &mut Grads::new());
    let bits = |d: &[f32]| d.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
    let mut all = vec![bits(tape.data(out))];
    for (v, t) in vars.iter().zip(inputs) {
        let g = tape.grad(*v).unwrap_or_else(|| Tensor::zeros(t.shape()));
        all.push(bits(g.data()));
    }
    all
}

/// Assert that every level gives the baseline's bits.
#[track_caller]
fn same_at_every_level(what: &str, inputs: &[Tensor], f: impl Fn(&mut Tape<'_>, &[Var]) -> Var) {
    let base = with_level_cap(0, || outputs(inputs, &f));
    for l in testable_levels() {
        let got = with_level_cap(l, || outputs(inputs, &f));
        for (i, (g, b)) in got.iter().zip(&base).enumerate() {
            let part =
                if i == 0 { "value".to_string() } else { format!("gradient of input {}", i - 1) };
            assert!(g == b, "{what}: {part} at level {l} differs from the baseline");
        }
    }
}

#[test]
fn linear_layers_and_their_activations() {
    let (x, w, b) = (values(&[67, 37], 1), values(&[45, 37], 2), values(&[45], 3));
    for act in [Activation::Identity, Activation::Relu, Activation::Tanh] {
        same_at_every_level(
            &format!("linear_act {act:?}"),
            &[x.clone(), w.clone(), b.clone()],
            |t, v| t.linear_act(v[0], v[1], Some(v[2]), act),
        );
    }
    same_at_every_level("bmm", &[values(&[3, 5, 19], 4), values(&[3, 19, 23], 5)], |t, v| {
        t.bmm(v[0], v[1])
    });
}

#[test]
fn normalisation_softmax_and_elementwise() {
    let x = values(&[5, 37], 11);
    let m = mask(&[5, 37], 37, 12);
    same_at_every_level(
        "layer_norm",
        &[x.clone(), values(&[37], 13), values(&[37], 14)],
        |t, v| t.layer_norm(v[0], Some(v[1]), Some(v[2]), 1e-5),
    );
    same_at_every_level("softmax masked", std::slice::from_ref(&x), |t, v| {
        let m = t.constant(&m);
        t.softmax(v[0], Some(m))
    });
    same_at_every_level("log_softmax + entropy", std::slice::from_ref(&x), |t, v| {
        let lp = t.log_softmax(v[0], None);
        let h = t.categorical_entropy(lp);
        let h = t.reshape(h, [5, 1]);
        let lp = t.narrow(lp, 1, 0, 1);
        t.add(lp, h)
    });
    same_at_every_level("tanh, sigmoid, exp", std::slice::from_ref(&x), |t, v| {
        let a = t.tanh(v[0]);
        let b = t.sigmoid(v[0]);
        let c = t.exp(a);
        let ab = t.mul(a, b);
        t.add(ab, c)
    });
}

#[test]
fn recurrent_and_replicated_rows() {
    let (t_len, b, h) = (3, 4, 21);
    let masks = Tensor::from_vec([t_len, b], vec![1., 1., 0., 1., 1., 0., 1., 1., 0., 1., 1., 1.]);
    let inputs = [
        values(&[t_len, b, 3 * h], 21),
        values(&[b, h], 22),
        values(&[3 * h, h], 23),
        values(&[3 * h], 24),
    ];
    same_at_every_level("gru_sequence", &inputs, |t, v| {
        let m = t.constant(&masks);
        t.gru_sequence(v[0], v[1], Some(m), v[2], Some(v[3]))
    });
    let state = values(&[2, 17], 25);
    let alive = Tensor::from_vec([2, 3], vec![1.0, 0.0, 1.0, 1.0, 1.0, 1.0]);
    let opts = AgentRows { agents: 3, agent_id: true, death_mask: true, eps: 1e-5 };
    let d = 17 + 3;
    let inputs = [values(&[19, d], 26), values(&[19], 27), values(&[d], 28), values(&[d], 29)];
    same_at_every_level("agent_state_linear", &inputs, |t, v| {
        let (s, a) = (t.constant(&state), t.constant(&alive));
        t.agent_state_linear(
            s,
            Some(a),
            opts,
            Some((v[2], v[3])),
            v[0],
            Some(v[1]),
            Activation::Tanh,
        )
    });
}

#[test]
fn attention_pairs_and_edges() {
    let (g, n, e) = (2, 5, 19);
    let m = mask(&[g, n, n], n, 31);
    let qkv = values(&[g, n, 3 * e], 32);
    same_at_every_level("attention_qkv", std::slice::from_ref(&qkv), |t, v| {
        let m = t.constant(&m);
        t.attention_qkv(v[0], Some(m), 0.4).0
    });
    let inputs = [values(&[g, n, e], 33), values(&[g, n, e], 34), values(&[g, n, 23], 35)];
    same_at_every_level("masked_attention", &inputs, |t, v| {
        let m = t.constant(&m);
        t.masked_attention(v[0], v[1], v[2], Some(m), 0.4).0
    });
    same_at_every_level(
        "pair_tanh",
        &[values(&[g * n, e], 36), values(&[g * n, e], 37)],
        |t, v| t.pair_tanh(v[0], v[1], n),
    );
    let mut el = EdgeList::new();
    for i in 0..n {
        for j in 0..n {
            if (i + 2 * j) % 3 != 0 || i == j {
                el.push(j as u32);
            }
        }
        el.end_row();
    }
    let el = Arc::new(el);
    let inputs = [values(&[n, e], 38), values(&[n, e], 39), values(&[n, 23], 40)];
    same_at_every_level("edge_attention", &inputs, |t, v| {
        t.edge_attention(v[0], v[1], v[2], &el, None, 0.4).0
    });
}
