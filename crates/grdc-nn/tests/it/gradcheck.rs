//! Finite-difference checks of every op's backward: `loss = Σ op(inputs) ⊙ probe`,
//! analytic gradients from the tape vs central differences in `f32`.

#![allow(clippy::cloned_ref_to_slice_refs)] // clones keep the input lists readable

use grdc_nn::ops::{Binary, Unary};
use grdc_nn::{Activation, Grads, ParamStore, Tape, Tensor, ValueLossConfig, Var};

/// A deterministic pseudo-random tensor in `[lo, hi)`.
pub fn rand_tensor(shape: &[usize], seed: u64, lo: f32, hi: f32) -> Tensor {
    let n: usize = shape.iter().product();
    let mut s = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
    let data = (0..n)
        .map(|_| {
            s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            let u = ((s >> 40) as f32) / (1u64 << 24) as f32;
            lo + (hi - lo) * u
        })
        .collect();
    Tensor::from_vec(shape, data)
}

/// Compare tape gradients of `Σ f(xs) ⊙ probe` w.r.t. every input with central differences.
#[track_caller]
fn check(name: &str, inputs: &[Tensor], f: impl Fn(&mut Tape<'_>, &[Var]) -> Var) {
    let store = ParamStore::new();
    let mut tape = Tape::new(&store);
    let vars: Vec<Var> = inputs.iter().map(|t| tape.input_with_grad(t)).collect();
    let out = f(&mut tape, &vars);
    let probe = rand_tensor(tape.shape(out).dims(), 99, -1.0, 1.0);
    let p = tape.constant(&probe);
    let prod = tape.mul(out, p);
    let loss = tape.sum(prod);
    let mut grads = Grads::new();
    tape.backward(loss, 1.0, &mut grads);
    let analytic: Vec<Tensor> = vars
        .iter()
        .zip(inputs)
        .map(|(&v, t)| tape.grad(v).unwrap_or_else(|| Tensor::zeros(t.shape())))
        .collect();
    drop(tape);
    let eval = |xs: &[Tensor]| -> f64 {
        let mut tape = Tape::inference(&store);
        let vars: Vec<Var> = xs.iter().map(|t| tape.constant(t)).collect();
        let out = f(&mut tape, &vars);
        tape.data(out).iter().zip(probe.data()).map(|(&a, &b)| a as f64 * b as f64).sum()
    };
    for (k, x) in inputs.iter().enumerate() {
        let scale = analytic[k].data().iter().fold(0.0f32, |m, v| m.max(v.abs())).max(1e-2);
        for i in 0..x.numel() {
            let h = 1e-2f32 * x.data()[i].abs().max(0.1);
            let mut xs = inputs.to_vec();
            xs[k].data_mut()[i] += h;
            let up = eval(&xs);
            xs[k].data_mut()[i] -= 2.0 * h;
            let down = eval(&xs);
            let numeric = ((up - down) / (2.0 * h as f64)) as f32;
            let a = analytic[k].data()[i];
            let tol = 2e-2 * (a.abs() + 0.1 * scale);
            assert!(
                (a - numeric).abs() <= tol,
                "{name}: d input{k}[{i}] analytic {a} vs numeric {numeric} (tol {tol})"
            );
        }
    }
}

fn pos(shape: &[usize], seed: u64) -> Tensor {
    rand_tensor(shape, seed, 0.5, 2.0)
}

fn sym(shape: &[usize], seed: u64) -> Tensor {
    rand_tensor(shape, seed, -1.0, 1.0)
}

/// Values bounded away from 0 (for kinks at 0: ReLU, abs).
fn off_zero(shape: &[usize], seed: u64) -> Tensor {
    let mut t = sym(shape, seed);
    t.data_mut().iter_mut().for_each(|v| *v = if *v < 0.0 { *v - 0.2 } else { *v + 0.2 });
    t
}

#[test]
fn unary_ops() {
    for (kind, x) in [
        (Unary::Relu, off_zero(&[3, 4], 1)),
        (Unary::Tanh, sym(&[3, 4], 2)),
        (Unary::Sigmoid, sym(&[3, 4], 3)),
        (Unary::Exp, sym(&[3, 4], 4)),
        (Unary::Log, pos(&[3, 4], 5)),
        (Unary::Sqrt, pos(&[3, 4], 6)),
        (Unary::Square, sym(&[3, 4], 7)),
        (Unary::Scale(-1.5), sym(&[3, 4], 8)),
        (Unary::AddScalar(0.7), sym(&[3, 4], 9)),
        (Unary::Abs, off_zero(&[3, 4], 10)),
        (Unary::Softplus, sym(&[3, 4], 11)),
    ] {
        check(&format!("{kind:?}"), &[x], |t, v| t.unary(v[0], kind));
    }
}

#[test]
fn binary_ops_with_broadcasting() {
    let shapes: [(&[usize], &[usize]); 5] = [
        (&[3, 4], &[3, 4]),
        (&[3, 4], &[4]),
        (&[3, 4], &[3, 1]),
        (&[2, 3, 4], &[3, 1]),
        (&[1, 4], &[3, 1]),
    ];
    for kind in [Binary::Add, Binary::Sub, Binary::Mul, Binary::Div, Binary::Max, Binary::Min] {
        for (i, (sa, sb)) in shapes.iter().enumerate() {
            let a = sym(sa, 10 + i as u64);
            // Keep divisors away from 0 and max/min away from ties.
            let b =
                if kind == Binary::Div { pos(sb, 20 + i as u64) } else { sym(sb, 20 + i as u64) };
            check(&format!("{kind:?} {sa:?} {sb:?}"), &[a, b], |t, v| t.binary(v[0], v[1], kind));
        }
        // One var on both sides: its two gradients accumulate in one slot.
        let a = if kind == Binary::Div { pos(&[3, 4], 30) } else { sym(&[3, 4], 30) };
        check(&format!("{kind:?} of a var with itself"), &[a], |t, v| {
            let y = t.binary(v[0], v[0], kind);
            t.mul(y, v[0])
        });
    }
}

#[test]
fn linear_and_matmuls() {
    for act in [Activation::Identity, Activation::Relu, Activation::Tanh] {
        let x = off_zero(&[2, 3, 4], 31);
        let w = sym(&[5, 4], 32);
        let b = sym(&[5], 33);
        check(&format!("linear {act:?}"), &[x.clone(), w.clone(), b], |t, v| {
            t.linear_act(v[0], v[1], Some(v[2]), act)
        });
        check("linear no bias", &[x, w], |t, v| t.linear_act(v[0], v[1], None, act));
    }
    // Small (direct loops) and large (GEMM crate) sizes, all transposes.
    for &(m, k, n) in &[(3, 4, 5), (40, 33, 30)] {
        for (ta, tb) in [(false, false), (true, false), (false, true), (true, true)] {
            let a = sym(&(if ta { [k, m] } else { [m, k] }), 41);
            let b = sym(&(if tb { [n, k] } else { [k, n] }), 42);
            if m * n > 100 {
                // Spot-check the large case on a few elements only through the op's linearity:
                // compare with the small-size code path instead of full finite differences.
                check_matmul_against_naive(m, k, n, ta, tb, &a, &b);
            } else {
                check(&format!("matmul ta={ta} tb={tb}"), &[a, b], |t, v| {
                    t.matmul_t(v[0], v[1], ta, tb)
                });
            }
        }
    }
    for (ta, tb) in [(false, false), (true, false), (false, true), (true, true)] {
        let a = sym(if ta { &[2, 4, 3] } else { &[2, 3, 4] }, 51);
        let b = sym(if tb { &[2, 5, 4] } else { &[2, 4, 5] }, 52);
        check(&format!("bmm ta={ta} tb={tb}"), &[a, b], |t, v| t.bmm_t(v[0], v[1], ta, tb));
    }
}

/// Gradients of a large matmul equal `G op(B)ᵀ` and `op(A)ᵀ G` computed naively.
fn check_matmul_against_naive(
    m: usize,
    k: usize,
    n: usize,
    ta: bool,
    tb: bool,
    a: &Tensor,
    b: &Tensor,
) {
    let store = ParamStore::new();
    let mut tape = Tape::new(&store);
    let (av, bv) = (tape.input_with_grad(a), tape.input_with_grad(b));
    let c = tape.matmul_t(av, bv, ta, tb);
    let g = sym(&[m, n], 43);
    let mut grads = Grads::new();
    tape.backward_with(c, &g, &mut grads);
    let at = |i: usize, p: usize| if ta { a.data()[p * m + i] } else { a.data()[i * k + p] };
    let bt = |p: usize, j: usize| if tb { b.data()[j * k + p] } else { b.data()[p * n + j] };
    let (da, db) = (tape.grad(av).expect("da"), tape.grad(bv).expect("db"));
    for i in 0..m {
        for j in 0..n {
            let want: f32 = (0..k).map(|p| at(i, p) * bt(p, j)).sum();
            assert!((tape.data(c)[i * n + j] - want).abs() < 1e-4, "matmul value");
        }
    }
    for i in 0..m {
        for p in 0..k {
            let want: f32 = (0..n).map(|j| g.data()[i * n + j] * bt(p, j)).sum();
            let got = if ta { da.data()[p * m + i] } else { da.data()[i * k + p] };
            assert!((got - want).abs() < 1e-4, "dA ta={ta} tb={tb} ({i},{p}): {got} vs {want}");
        }
    }
    for p in 0..k {
        for j in 0..n {
            let want: f32 = (0..m).map(|i| at(i, p) * g.data()[i * n + j]).sum();
            let got = if tb { db.data()[j * k + p] } else { db.data()[p * n + j] };
            assert!((got - want).abs() < 1e-4, "dB ta={ta} tb={tb} ({p},{j}): {got} vs {want}");
        }
    }
}

#[test]
fn shape_ops() {
    let x = sym(&[3, 4, 2], 61);
    check("reshape", &[x.clone()], |t, v| {
        let r = t.reshape(v[0], [4, 6]);
        t.square(r)
    });
    check("narrow axis 0 (view)", &[x.clone()], |t, v| t.narrow(v[0], 0, 1, 2));
    check("narrow axis 1 (copy)", &[x.clone()], |t, v| t.narrow(v[0], 1, 1, 2));
    let y = sym(&[3, 2, 2], 62);
    check("concat", &[x.clone(), y], |t, v| t.concat(&[v[0], v[1], v[0]], 1));
    check("split", &[x.clone()], |t, v| {
        let parts = t.split(v[0], &[1, 3], 1);
        let a = t.sum_axis(parts[0], 1, false);
        let b = t.sum_axis(parts[1], 1, false);
        t.mul(a, b)
    });
    check("transpose 0,2", &[x.clone()], |t, v| t.transpose(v[0], 0, 2));
    check("transpose 1,2", &[x.clone()], |t, v| t.transpose(v[0], 1, 2));
    check("transpose 0,1 with a trailing axis", &[x.clone()], |t, v| t.transpose(v[0], 0, 1));
    check("transpose 0,2 of 4-D", &[sym(&[2, 3, 2, 2], 65)], |t, v| t.transpose(v[0], 2, 0));
    check("narrow of a reshaped view", &[x.clone()], |t, v| {
        let r = t.reshape(v[0], [6, 4]);
        let n = t.narrow(r, 0, 2, 3);
        t.square(n)
    });
    let m = sym(&[4, 5], 63);
    check("gather_last", &[m.clone()], |t, v| t.gather_last(v[0], &[0, 4, 2, 2]));
    check("index_select", &[m.clone()], |t, v| t.index_select(v[0], &[3, 0, 3]));
    let mut mask = Tensor::zeros([4, 5]);
    mask.data_mut().iter_mut().enumerate().for_each(|(i, v)| *v = f32::from(i % 3 != 0));
    check("masked_fill", &[m.clone()], move |t, v| {
        let mk = t.constant(&mask);
        t.masked_fill(v[0], mk, -3.0)
    });
    check("stack", &[m.clone(), sym(&[4, 5], 64)], |t, v| t.stack(&[v[0], v[1]]));
    check("copy", &[m], |t, v| t.copy(v[0]));
}

#[test]
fn reductions() {
    let x = sym(&[3, 4, 2], 71);
    check("sum", &[x.clone()], |t, v| t.sum(v[0]));
    check("mean", &[x.clone()], |t, v| t.mean(v[0]));
    check("sum_scaled", &[x.clone()], |t, v| t.sum_scaled(v[0], 0.3));
    for axis in 0..3 {
        for keep in [false, true] {
            check(&format!("sum_axis {axis} {keep}"), &[x.clone()], |t, v| {
                t.sum_axis(v[0], axis, keep)
            });
            check(&format!("mean_axis {axis} {keep}"), &[x.clone()], |t, v| {
                t.mean_axis(v[0], axis, keep)
            });
        }
    }
}

fn row_mask() -> Tensor {
    // Row 1 fully masked; others partly.
    Tensor::from_vec([3, 4], vec![1.0, 0.0, 1.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 1.0, 0.0, 1.0])
}

#[test]
fn softmax_family() {
    let x = sym(&[3, 4], 81);
    check("softmax", &[x.clone()], |t, v| t.softmax(v[0], None));
    check("softmax masked", &[x.clone()], |t, v| {
        let m = t.constant(&row_mask());
        t.softmax(v[0], Some(m))
    });
    check("log_softmax", &[x.clone()], |t, v| t.log_softmax(v[0], None));
    check("log_softmax masked", &[x.clone()], |t, v| {
        let m = t.constant(&row_mask());
        let lp = t.log_softmax(v[0], Some(m));
        // Masked entries hold a constant; multiply them out of the probe's reach.
        let keep = t.constant(&row_mask());
        t.mul(lp, keep)
    });
    check("entropy", &[x.clone()], |t, v| {
        let lp = t.log_softmax(v[0], None);
        t.categorical_entropy(lp)
    });
    check("masked_categorical", &[x.clone()], |t, v| {
        let m = t.constant(&row_mask());
        let d = t.masked_categorical(v[0], Some(m), &[0, 1, 3]);
        let s = t.scale(d.entropy, 0.5);
        t.add(d.logp, s)
    });
    let noise = sym(&[3, 4], 82);
    check("gumbel soft", &[x], move |t, v| {
        let n = t.constant(&noise);
        t.gumbel_softmax(v[0], n, 0.7, false, None)
    });
}

#[test]
fn gumbel_softmax_masked() {
    // Masked classes (and the fully masked row 1) get probability 0 and no gradient.
    let (x, noise) = (sym(&[3, 4], 87), sym(&[3, 4], 86));
    check("gumbel soft masked", &[x], move |t, v| {
        let (n, m) = (t.constant(&noise), t.constant(&row_mask()));
        t.gumbel_softmax(v[0], n, 0.7, false, Some(m))
    });
}

#[test]
fn straight_through_gradient_is_that_of_soft() {
    let store = ParamStore::new();
    let x = sym(&[3, 4], 83);
    let noise = sym(&[3, 4], 84);
    let probe = sym(&[3, 4], 85);
    let grad_of = |hard: bool| {
        let mut tape = Tape::new(&store);
        let xv = tape.input_with_grad(&x);
        let n = tape.constant(&noise);
        let y = tape.gumbel_softmax(xv, n, 0.5, hard, None);
        if hard {
            let d = tape.data(y);
            for r in 0..3 {
                let row = &d[r * 4..r * 4 + 4];
                assert_eq!(row.iter().filter(|&&v| v == 1.0).count(), 1, "one-hot row");
                assert_eq!(row.iter().sum::<f32>(), 1.0);
            }
        }
        let p = tape.constant(&probe);
        let yp = tape.mul(y, p);
        let l = tape.sum(yp);
        tape.backward(l, 1.0, &mut Grads::new());
        tape.grad(xv).expect("grad")
    };
    assert_eq!(grad_of(true), grad_of(false));
}

#[test]
fn layer_norm() {
    let x = sym(&[3, 6], 91);
    check("layer_norm affine", &[x.clone(), pos(&[6], 92), sym(&[6], 93)], |t, v| {
        t.layer_norm(v[0], Some(v[1]), Some(v[2]), 1e-5)
    });
    check("layer_norm plain", &[x], |t, v| t.layer_norm(v[0], None, None, 1e-5));
}

#[test]
fn agent_state_linear() {
    // 2 envs × 3 agents, state width 4, agent ids (D = 7), H = 5; agent 1 of env 0 is dead.
    let state = sym(&[2, 4], 94);
    let alive = Tensor::from_vec([2, 3], vec![1.0, 0.0, 1.0, 1.0, 1.0, 1.0]);
    let opts = grdc_nn::AgentRows { agents: 3, agent_id: true, death_mask: true, eps: 1e-5 };
    let inputs = [sym(&[5, 7], 95), sym(&[5], 96), pos(&[7], 97), sym(&[7], 98)];
    check("agent_state_linear", &inputs, |t, v| {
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
    // Each option alone: ids without the norm, the norm without ids, no death mask, ReLU.
    let ids_only = [sym(&[5, 7], 91), sym(&[5], 92)];
    check("agent_state_linear ids, no norm", &ids_only, |t, v| {
        let (s, a) = (t.constant(&state), t.constant(&alive));
        t.agent_state_linear(s, Some(a), opts, None, v[0], Some(v[1]), Activation::Relu)
    });
    let norm_only = grdc_nn::AgentRows { agent_id: false, death_mask: false, ..opts };
    let inputs = [sym(&[5, 4], 93), pos(&[4], 97), sym(&[4], 98)];
    check("agent_state_linear norm, no ids, no death mask", &inputs, |t, v| {
        let s = t.constant(&state);
        t.agent_state_linear(s, None, norm_only, Some((v[1], v[2])), v[0], None, Activation::Tanh)
    });
    let plain = grdc_nn::AgentRows { agent_id: false, ..opts };
    check("agent_state_linear plain", &[sym(&[5, 4], 99), sym(&[5], 96)], |t, v| {
        let (s, a) = (t.constant(&state), t.constant(&alive));
        t.agent_state_linear(s, Some(a), plain, None, v[0], Some(v[1]), Activation::Identity)
    });
}

#[test]
fn gru_sequence() {
    let (t_len, b, h) = (3, 2, 4);
    let gi = sym(&[t_len, b, 3 * h], 101);
    let h0 = sym(&[b, h], 102);
    let w = sym(&[3 * h, h], 103);
    let bias = sym(&[3 * h], 104);
    let masks = Tensor::from_vec([t_len, b], vec![1.0, 1.0, 0.0, 1.0, 1.0, 0.0]);
    check("gru_sequence", &[gi.clone(), h0.clone(), w.clone(), bias], move |t, v| {
        let m = t.constant(&masks);
        t.gru_sequence(v[0], v[1], Some(m), v[2], Some(v[3]))
    });
    check("gru_sequence no mask/bias", &[gi, h0, w], |t, v| {
        t.gru_sequence(v[0], v[1], None, v[2], None)
    });
}

#[test]
fn pair_tanh() {
    // Two groups of three agents, features of size 4.
    let q = sym(&[6, 4], 121);
    let k = sym(&[6, 4], 122);
    check("pair_tanh", &[q, k], |t, v| t.pair_tanh(v[0], v[1], 3));
}

#[test]
fn attention() {
    let q = sym(&[2, 3, 4], 111);
    let k = sym(&[2, 3, 4], 112);
    let vv = sym(&[2, 3, 5], 113);
    // Group 0 row 2 sees nobody.
    let mask = Tensor::from_vec(
        [2, 3, 3],
        vec![0., 1., 1., 1., 0., 0., 0., 0., 0., 0., 1., 1., 1., 0., 1., 1., 1., 0.],
    );
    let m2 = mask.clone();
    check("attention_weights", &[q.clone(), k.clone()], move |t, v| {
        let m = t.constant(&mask);
        t.attention_weights(v[0], v[1], Some(m), 0.5)
    });
    let m3 = m2.clone();
    check("masked_attention", &[q.clone(), k, vv], move |t, v| {
        let m = t.constant(&m2);
        t.masked_attention(v[0], v[1], v[2], Some(m), 0.5).0
    });
    // No mask, and more keys than queries (M = 4, N = 3).
    let (k4, v4) = (sym(&[2, 4, 4], 115), sym(&[2, 4, 5], 116));
    check("attention_weights unmasked, M != N", &[q.clone(), k4.clone()], |t, v| {
        t.attention_weights(v[0], v[1], None, 0.5)
    });
    let mask4 = Tensor::from_vec([2, 3, 4], (0..24).map(|i| f32::from(i % 5 != 1)).collect());
    check("masked_attention, M != N", &[q.clone(), k4, v4], move |t, v| {
        let m = t.constant(&mask4);
        t.masked_attention(v[0], v[1], v[2], Some(m), 0.5).0
    });
    let qkv = sym(&[2, 3, 12], 114);
    let m4 = m3.clone();
    check("attention_qkv", std::slice::from_ref(&qkv), move |t, v| {
        let m = t.constant(&m3);
        t.attention_qkv(v[0], Some(m), 0.5).0
    });
    // The fused op equals split + masked_attention, values and gradients.
    let store = ParamStore::new();
    let run = |fused: bool| {
        let mut t = Tape::new(&store);
        let x = t.input_with_grad(&qkv);
        let m = t.constant(&m4);
        let (out, w) = if fused {
            t.attention_qkv(x, Some(m), 0.5)
        } else {
            let p = t.split(x, &[4, 4, 4], 2);
            t.masked_attention(p[0], p[1], p[2], Some(m), 0.5)
        };
        let sq = t.square(out);
        let l = t.sum(sq);
        t.backward(l, 1.0, &mut Grads::new());
        (t.to_tensor(out), t.to_tensor(w), t.grad(x).expect("grad"))
    };
    let (a, b) = (run(true), run(false));
    assert!(
        a.0.max_abs_diff(&b.0) < 1e-6
            && a.1.max_abs_diff(&b.1) < 1e-6
            && a.2.max_abs_diff(&b.2) < 1e-5
    );
}

#[test]
fn losses() {
    let lp = rand_tensor(&[8], 121, -2.0, -0.5);
    let old = rand_tensor(&[8], 122, -2.0, -0.5);
    let adv = sym(&[8], 123);
    let mask = Tensor::from_vec([8], vec![1., 1., 0., 1., 1., 1., 0., 1.]);
    check("ppo_clip_loss", &[lp], move |t, v| {
        let (o, a, m) = (t.constant(&old), t.constant(&adv), t.constant(&mask));
        t.ppo_clip_loss(v[0], o, a, 0.2, Some(m)).0
    });
    // Values far from the clip boundary and the Huber threshold.
    let values = Tensor::from_vec([6], vec![0.0, 1.0, -0.5, 3.0, 20.0, -0.05]);
    let old_v = Tensor::from_vec([6], vec![0.5, 0.95, -0.2, 2.0, 1.0, 0.0]);
    let returns = Tensor::from_vec([6], vec![2.0, -1.0, 0.3, 40.0, -2.0, 0.5]);
    for cfg in [
        ValueLossConfig { clip: Some(0.2), huber_delta: Some(10.0) },
        ValueLossConfig { clip: None, huber_delta: Some(1.0) },
        ValueLossConfig { clip: Some(0.2), huber_delta: None },
    ] {
        let (o, r) = (old_v.clone(), returns.clone());
        check(&format!("value_loss {cfg:?}"), &[values.clone()], move |t, v| {
            let (o, r) = (t.constant(&o), t.constant(&r));
            t.value_loss(v[0], Some(o), r, cfg, None)
        });
    }
    check("mse", &[sym(&[5], 124), sym(&[5], 125)], |t, v| t.mse(v[0], v[1]));
}

#[test]
fn losses_without_a_mask_or_old_values() {
    let lp = rand_tensor(&[8], 131, -2.0, -0.5);
    let old = rand_tensor(&[8], 132, -2.0, -0.5);
    let adv = sym(&[8], 133);
    check("ppo_clip_loss unmasked", &[lp], move |t, v| {
        let (o, a) = (t.constant(&old), t.constant(&adv));
        t.ppo_clip_loss(v[0], o, a, 0.2, None).0
    });
    // Without old values (so without clipping): the plain Huber or squared loss.
    let values = Tensor::from_vec([6], vec![0.0, 1.0, -0.5, 3.0, 20.0, -0.05]);
    let returns = Tensor::from_vec([6], vec![2.0, -1.0, 0.3, 40.0, -2.0, 0.5]);
    for huber_delta in [Some(1.0), None] {
        let cfg = ValueLossConfig { clip: None, huber_delta };
        let r = returns.clone();
        check(&format!("value_loss without old values {cfg:?}"), &[values.clone()], move |t, v| {
            let r = t.constant(&r);
            t.value_loss(v[0], None, r, cfg, None)
        });
    }
}

/// Four rows over four targets; row 2 has no edge.
fn edge_list() -> std::sync::Arc<grdc_nn::ops::grdc_ops::EdgeList> {
    let mut el = grdc_nn::ops::grdc_ops::EdgeList::new();
    for row in [&[1u32, 2, 3][..], &[0], &[], &[0, 1, 2]] {
        row.iter().for_each(|&t| el.push(t));
        el.end_row();
    }
    std::sync::Arc::new(el)
}

#[test]
fn edge_ops() {
    let el = edge_list();
    let (q, k, v) = (sym(&[4, 3], 201), sym(&[4, 3], 202), sym(&[4, 2], 203));
    // The plain masked softmax over the listed edges (MASIA, the communication baselines).
    let e = el.clone();
    check("edge_attention", &[q.clone(), k.clone(), v.clone()], move |t, x| {
        t.edge_attention(x[0], x[1], x[2], &e, None, 0.7).0
    });
    // Coefficients from two different inputs: swapping ∂a and ∂b would fail here.
    let e = el.clone();
    let (a, b) = (pos(&[4, 3], 204), pos(&[4, 3], 205));
    check("edge_dot a ≠ b", &[a, b], move |t, x| t.edge_dot(x[0], x[1], &e));
    // Hard 0/1 coefficients as GRDC's one-hot roles give them, with an excluded edge whose
    // score is above every included one in its row, so that the cap (E5) is active.
    let e = el.clone();
    let k_hi = {
        let mut k = k.clone();
        k.data_mut()[3..6].copy_from_slice(&[3.0, 3.0, 3.0]);
        k
    };
    let q_pos = pos(&[4, 3], 206);
    let c = Tensor::from_vec([7], vec![0.0, 1.0, 1.0, 1.0, 1.0, 0.0, 1.0]);
    check("edge_attention 0/1 coefficients", &[q_pos, k_hi, v.clone()], move |t, x| {
        let c = t.constant(&c);
        t.edge_attention(x[0], x[1], x[2], &e, Some(c), 1.0).0
    });
    let e = el.clone();
    check("edge_mean", &[v], move |t, x| t.edge_mean(x[0], &e));
}

/// A linear layer large enough for the packed GEMM (forward, input gradient) and for
/// matrixmultiply (weight gradient): its gradients equal the naive sums.
#[test]
fn linear_on_the_large_gemm_paths() {
    let (m, k, n) = (40, 33, 30);
    let (x, w, b) = (sym(&[m, k], 211), sym(&[n, k], 212), sym(&[n], 213));
    let g = sym(&[m, n], 214);
    let store = ParamStore::new();
    let mut tape = Tape::new(&store);
    let (xv, wv, bv) =
        (tape.input_with_grad(&x), tape.input_with_grad(&w), tape.input_with_grad(&b));
    let y = tape.linear_act(xv, wv, Some(bv), Activation::Tanh);
    let mut grads = Grads::new();
    tape.backward_with(y, &g, &mut grads);
    let (xd, wd, bd, gd) = (x.data(), w.data(), b.data(), g.data());
    // Pre-activation gradient through tanh: g ⊙ (1 − y²).
    let yd = tape.data(y).to_vec();
    let gz: Vec<f32> = (0..m * n).map(|i| gd[i] * (1.0 - yd[i] * yd[i])).collect();
    for i in 0..m {
        for j in 0..n {
            let z: f32 = bd[j] + (0..k).map(|p| xd[i * k + p] * wd[j * k + p]).sum::<f32>();
            assert!((yd[i * n + j] - z.tanh()).abs() < 1e-4, "y ({i},{j})");
        }
    }
    let (dx, dw, db) = (tape.grad(xv).unwrap(), tape.grad(wv).unwrap(), tape.grad(bv).unwrap());
    for i in 0..m {
        for p in 0..k {
            let want: f32 = (0..n).map(|j| gz[i * n + j] * wd[j * k + p]).sum();
            assert!((dx.data()[i * k + p] - want).abs() < 1e-4, "dx ({i},{p})");
        }
    }
    for j in 0..n {
        for p in 0..k {
            let want: f32 = (0..m).map(|i| gz[i * n + j] * xd[i * k + p]).sum();
            assert!((dw.data()[j * k + p] - want).abs() < 1e-4, "dw ({j},{p})");
        }
        let want: f32 = (0..m).map(|i| gz[i * n + j]).sum();
        assert!((db.data()[j] - want).abs() < 1e-4, "db {j}");
    }
}

#[test]
fn layer_norm_branches() {
    // 20 features: past one 16-lane block of the row reductions.
    let x = sym(&[3, 20], 221);
    check("layer_norm wide", &[x.clone(), pos(&[20], 222), sym(&[20], 223)], |t, v| {
        t.layer_norm(v[0], Some(v[1]), Some(v[2]), 1e-5)
    });
    check("layer_norm gain only", &[x.clone(), pos(&[20], 224)], |t, v| {
        t.layer_norm(v[0], Some(v[1]), None, 1e-5)
    });
    check("layer_norm bias only", &[x, sym(&[20], 225)], |t, v| {
        t.layer_norm(v[0], None, Some(v[1]), 1e-5)
    });
}

#[test]
fn masked_value_losses() {
    // The trainer always passes the active mask.
    let values = Tensor::from_vec([6], vec![0.0, 1.0, -0.5, 3.0, 20.0, -0.05]);
    let old_v = Tensor::from_vec([6], vec![0.5, 0.95, -0.2, 2.0, 1.0, 0.0]);
    let returns = Tensor::from_vec([6], vec![2.0, -1.0, 0.3, 40.0, -2.0, 0.5]);
    let mask = Tensor::from_vec([6], vec![1.0, 0.0, 1.0, 1.0, 0.0, 1.0]);
    for cfg in [
        ValueLossConfig { clip: Some(0.2), huber_delta: Some(10.0) },
        ValueLossConfig { clip: None, huber_delta: None },
    ] {
        let (o, r, m) = (old_v.clone(), returns.clone(), mask.clone());
        check(&format!("masked value_loss {cfg:?}"), &[values.clone()], move |t, v| {
            let (o, r, m) = (t.constant(&o), t.constant(&r), t.constant(&m));
            t.value_loss(v[0], Some(o), r, cfg, Some(m))
        });
    }
}
