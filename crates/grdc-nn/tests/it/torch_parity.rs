//! Parity with PyTorch on `reference/nn/torch_cases.json` (generated in float64 by PyTorch
//! 2.15; see the file's `source` field): inputs, parameters, outputs and gradients of every
//! case, compared at 1e-4 relative.

use std::collections::HashMap;

use grdc_nn::{Adam, AdamConfig, Grads, ParamId, ParamStore, Tape, Tensor, Var};
use serde_json::Value;

fn reference_dir() -> std::path::PathBuf {
    std::env::var("GRDC_REFERENCE_DIR").map(Into::into).unwrap_or_else(|_| {
        concat!(env!("CARGO_MANIFEST_DIR"), "/../../../shared/reference").into()
    })
}

struct Case {
    v: Value,
}

fn to_tensor(v: &Value) -> Tensor {
    let shape: Vec<usize> = v["shape"]
        .as_array()
        .expect("shape")
        .iter()
        .map(|d| d.as_u64().expect("dim") as usize)
        .collect();
    let data: Vec<f32> = v["data"]
        .as_array()
        .expect("data")
        .iter()
        .map(|x| x.as_f64().expect("number") as f32)
        .collect();
    Tensor::from_vec(shape.as_slice(), data)
}

impl Case {
    fn input(&self, n: &str) -> Tensor {
        to_tensor(&self.v["inputs"][n])
    }
    fn output(&self, n: &str) -> Tensor {
        to_tensor(&self.v["outputs"][n])
    }
    fn grad(&self, n: &str) -> Tensor {
        to_tensor(&self.v["grads"][n])
    }
    fn loss(&self) -> f32 {
        self.v["loss"].as_f64().expect("loss") as f32
    }
    /// All parameters of the case in a store, by their case names.
    fn store(&self) -> (ParamStore, HashMap<String, ParamId>) {
        let mut s = ParamStore::new();
        let mut ids = HashMap::new();
        for (k, v) in self.v["params"].as_object().expect("params") {
            ids.insert(k.clone(), s.add(k.clone(), to_tensor(v)));
        }
        (s, ids)
    }
    fn name(&self) -> &str {
        self.v["name"].as_str().expect("name")
    }
}

fn cases() -> Vec<Case> {
    let path = reference_dir().join("nn/torch_cases.json");
    let text = std::fs::read_to_string(&path)
        .unwrap_or_else(|e| panic!("reading {}: {e}", path.display()));
    let v: Value = serde_json::from_str(&text).expect("valid JSON");
    v["cases"].as_array().expect("cases").iter().map(|c| Case { v: c.clone() }).collect()
}

fn case(name: &str) -> Case {
    cases().into_iter().find(|c| c.name() == name).unwrap_or_else(|| panic!("no case {name}"))
}

/// `|a − b| ≤ 1e-4 · max(|b|, floor)` element-wise, with `floor` a small fraction of the
/// reference's scale so that entries near zero are compared absolutely.
#[track_caller]
fn assert_close(what: &str, got: &[f32], want: &Tensor) {
    assert_eq!(got.len(), want.numel(), "{what}: {} elements vs {}", got.len(), want.numel());
    let scale = want.data().iter().fold(0.0f32, |m, v| m.max(v.abs()));
    let floor = (scale * 1e-2).max(1e-6);
    for (i, (&a, &b)) in got.iter().zip(want.data()).enumerate() {
        let tol = 1e-4 * b.abs().max(floor);
        assert!((a - b).abs() <= tol, "{what}[{i}]: got {a}, want {b} (tol {tol})");
    }
}

#[track_caller]
fn assert_scalar(what: &str, got: f32, want: f32) {
    assert!((got - want).abs() <= 1e-4 * want.abs().max(1e-3), "{what}: got {got}, want {want}");
}

/// `loss = Σ y ⊙ probe`.
fn probe_loss(tape: &mut Tape<'_>, y: Var, probe: &Tensor) -> Var {
    let p = tape.constant(probe);
    let yp = tape.mul(y, p);
    tape.sum(yp)
}

fn check_param_grads(c: &Case, store: &ParamStore, ids: &HashMap<String, ParamId>, grads: &Grads) {
    for (name, id) in ids {
        let g = grads.get(*id).unwrap_or_else(|| panic!("{}: no gradient for {name}", c.name()));
        assert_close(&format!("{} d{name}", c.name()), g.data(), &c.grad(name));
        let _ = store;
    }
}

#[test]
fn every_case_is_covered() {
    let covered = [
        "linear",
        "layer_norm",
        "gru_cell",
        "gru_sequence_masked",
        "masked_attention",
        "masked_attention_scaled",
        "gumbel_softmax_straight_through",
        "masked_categorical",
        "ppo_clip",
        "value_loss_clipped_huber",
        "role_regularisers",
        "mappo_recurrent_actor",
        "adam",
    ];
    for c in cases() {
        assert!(covered.contains(&c.name()), "case {} has no parity test", c.name());
    }
}

#[test]
fn linear() {
    let c = case("linear");
    let (store, ids) = c.store();
    let mut grads = Grads::new();
    let mut tape = Tape::new(&store);
    let x = tape.input_with_grad(&c.input("x"));
    let w = tape.param(ids["W"]);
    let b = tape.param(ids["b"]);
    let y = tape.linear(x, w, Some(b));
    assert_close("y", tape.data(y), &c.output("y"));
    let loss = probe_loss(&mut tape, y, &c.input("probe"));
    assert_scalar("loss", tape.item(loss), c.loss());
    tape.backward(loss, 1.0, &mut grads);
    assert_close("dx", tape.grad(x).expect("dx").data(), &c.grad("x"));
    check_param_grads(&c, &store, &ids, &grads);
}

#[test]
fn layer_norm() {
    let c = case("layer_norm");
    let (store, ids) = c.store();
    let mut grads = Grads::new();
    let mut tape = Tape::new(&store);
    let x = tape.input_with_grad(&c.input("x"));
    let (g, b) = (tape.param(ids["gamma"]), tape.param(ids["beta"]));
    let y = tape.layer_norm(x, Some(g), Some(b), 1e-5);
    assert_close("y", tape.data(y), &c.output("y"));
    let loss = probe_loss(&mut tape, y, &c.input("probe"));
    assert_scalar("loss", tape.item(loss), c.loss());
    tape.backward(loss, 1.0, &mut grads);
    assert_close("dx", tape.grad(x).expect("dx").data(), &c.grad("x"));
    check_param_grads(&c, &store, &ids, &grads);
}

fn gru_layer(ids: &HashMap<String, ParamId>, input: usize, hidden: usize) -> grdc_nn::Gru {
    grdc_nn::Gru {
        weight_ih: ids["w_ih"],
        weight_hh: ids["w_hh"],
        bias_ih: ids["b_ih"],
        bias_hh: ids["b_hh"],
        input,
        hidden,
    }
}

#[test]
fn gru_cell() {
    let c = case("gru_cell");
    let (store, ids) = c.store();
    let gru = gru_layer(&ids, 5, 3);
    let mut grads = Grads::new();
    let mut tape = Tape::new(&store);
    let x = tape.input_with_grad(&c.input("x"));
    let h = tape.input_with_grad(&c.input("h"));
    let y = gru.step(&mut tape, x, h);
    assert_close("h_next", tape.data(y), &c.output("h_next"));
    let loss = probe_loss(&mut tape, y, &c.input("probe"));
    assert_scalar("loss", tape.item(loss), c.loss());
    tape.backward(loss, 1.0, &mut grads);
    assert_close("dx", tape.grad(x).expect("dx").data(), &c.grad("x"));
    assert_close("dh", tape.grad(h).expect("dh").data(), &c.grad("h"));
    check_param_grads(&c, &store, &ids, &grads);
}

#[test]
fn gru_sequence_masked() {
    let c = case("gru_sequence_masked");
    let (store, ids) = c.store();
    let gru = gru_layer(&ids, 5, 3);
    let mut grads = Grads::new();
    let mut tape = Tape::new(&store);
    let x = tape.input_with_grad(&c.input("x"));
    let h0 = tape.input_with_grad(&c.input("h0"));
    let m = tape.constant(&c.input("masks"));
    let (out, _) = gru.forward_seq(&mut tape, x, h0, Some(m));
    assert_close("out", tape.data(out), &c.output("out"));
    let loss = probe_loss(&mut tape, out, &c.input("probe"));
    assert_scalar("loss", tape.item(loss), c.loss());
    tape.backward(loss, 1.0, &mut grads);
    assert_close("dx", tape.grad(x).expect("dx").data(), &c.grad("x"));
    assert_close("dh0", tape.grad(h0).expect("dh0").data(), &c.grad("h0"));
    check_param_grads(&c, &store, &ids, &grads);
}

fn attention_case(name: &str, scaled: bool) {
    let c = case(name);
    let (store, ids) = c.store();
    let mut grads = Grads::new();
    let mut tape = Tape::new(&store);
    let h = tape.input_with_grad(&c.input("h"));
    let mask = tape.constant(&c.input("mask"));
    let (wq, wk, wv) = (tape.param(ids["Wq"]), tape.param(ids["Wk"]), tape.param(ids["Wv"]));
    let q = tape.linear(h, wq, None);
    let k = tape.linear(h, wk, None);
    let v = tape.linear(h, wv, None);
    let d = tape.shape(h).last() as f32;
    let scale = if scaled { 1.0 / d.sqrt() } else { 1.0 };
    let (out, w) = tape.masked_attention(q, k, v, Some(mask), scale);
    assert_close("weights", tape.data(w), &c.output("weights"));
    assert_close("out", tape.data(out), &c.output("out"));
    let loss = probe_loss(&mut tape, out, &c.input("probe"));
    assert_scalar("loss", tape.item(loss), c.loss());
    tape.backward(loss, 1.0, &mut grads);
    assert_close("dh", tape.grad(h).expect("dh").data(), &c.grad("h"));
    check_param_grads(&c, &store, &ids, &grads);
}

#[test]
fn masked_attention() {
    attention_case("masked_attention", false);
}

#[test]
fn masked_attention_scaled() {
    attention_case("masked_attention_scaled", true);
}

#[test]
fn gumbel_softmax_straight_through() {
    let c = case("gumbel_softmax_straight_through");
    let tau = c.v["tau"].as_f64().expect("tau") as f32;
    let store = ParamStore::new();
    let mut grads = Grads::new();
    let mut tape = Tape::new(&store);
    let logits = tape.input_with_grad(&c.input("logits"));
    let noise = tape.constant(&c.input("gumbel"));
    let y = tape.gumbel_softmax(logits, noise, tau, true, None);
    assert_close("y", tape.data(y), &c.output("y"));
    let soft = tape.gumbel_softmax(logits, noise, tau, false, None);
    assert_close("soft", tape.data(soft), &c.output("soft"));
    let loss = probe_loss(&mut tape, y, &c.input("probe"));
    assert_scalar("loss", tape.item(loss), c.loss());
    tape.backward(loss, 1.0, &mut grads);
    assert_close("dlogits", tape.grad(logits).expect("dlogits").data(), &c.grad("logits"));
}

fn actions(t: &Tensor) -> Vec<u32> {
    t.data().iter().map(|&a| a as u32).collect()
}

#[test]
fn masked_categorical() {
    let c = case("masked_categorical");
    let store = ParamStore::new();
    let mut grads = Grads::new();
    let mut tape = Tape::new(&store);
    let logits = tape.input_with_grad(&c.input("logits"));
    let avail = tape.constant(&c.input("avail"));
    let dist = tape.masked_categorical(logits, Some(avail), &actions(&c.input("actions")));
    assert_close("logp", tape.data(dist.logp), &c.output("logp"));
    assert_close("entropy", tape.data(dist.entropy), &c.output("entropy"));
    let a = tape.sum_scaled(dist.logp, 0.3);
    let b = tape.sum_scaled(dist.entropy, 0.7);
    let loss = tape.add(a, b);
    assert_scalar("loss", tape.item(loss), c.loss());
    tape.backward(loss, 1.0, &mut grads);
    assert_close("dlogits", tape.grad(logits).expect("dlogits").data(), &c.grad("logits"));
}

#[test]
fn ppo_clip() {
    let c = case("ppo_clip");
    let store = ParamStore::new();
    let mut grads = Grads::new();
    let mut tape = Tape::new(&store);
    let lp = tape.input_with_grad(&c.input("logp_new"));
    let old = tape.constant(&c.input("logp_old"));
    let adv = tape.constant(&c.input("adv"));
    let d = tape.sub(lp, old);
    let ratio = tape.exp(d);
    assert_close("ratio", tape.data(ratio), &c.output("ratio"));
    let (loss, stats) = tape.ppo_clip_loss(lp, old, adv, 0.2, None);
    assert_scalar("loss", tape.item(loss), c.loss());
    // The reference has no diagnostics; by hand from its ratios 0.899, 0.677, 1.123, 1.039,
    // 0.938, 0.772, 1.236, 1.061: three leave [0.8, 1.2] (0.677 and 0.772 below, 1.236
    // above), clipfrac = 3/8.
    assert!((stats.clipfrac - 0.375).abs() < 1e-6, "clipfrac {}", stats.clipfrac);
    // approx_kl = mean(logp_old − logp_new) of the case's inputs = 0.0491860.
    assert!((stats.approx_kl - 0.049_186).abs() < 1e-5, "approx_kl {}", stats.approx_kl);
    let want_ratio_mean = c.output("ratio").data().iter().sum::<f32>() / 8.0;
    assert!((stats.ratio_mean - want_ratio_mean).abs() < 1e-5, "ratio_mean {}", stats.ratio_mean);
    tape.backward(loss, 1.0, &mut grads);
    assert_close("dlogp", tape.grad(lp).expect("dlogp").data(), &c.grad("logp_new"));
}

#[test]
fn value_loss_clipped_huber() {
    let c = case("value_loss_clipped_huber");
    let store = ParamStore::new();
    let mut grads = Grads::new();
    let mut tape = Tape::new(&store);
    let v = tape.input_with_grad(&c.input("values"));
    let old = tape.constant(&c.input("old_values"));
    let ret = tape.constant(&c.input("returns"));
    let cfg = grdc_nn::ValueLossConfig { clip: Some(0.2), huber_delta: Some(10.0) };
    let loss = tape.value_loss(v, Some(old), ret, cfg, None);
    assert_scalar("loss", tape.item(loss), c.loss());
    tape.backward(loss, 1.0, &mut grads);
    assert_close("dvalues", tape.grad(v).expect("dv").data(), &c.grad("values"));
}

#[test]
fn role_regularisers() {
    let c = case("role_regularisers");
    let (store, ids) = c.store();
    let mut grads = Grads::new();
    let mut tape = Tape::new(&store);
    let ql = tape.input_with_grad(&c.input("q_logits"));
    let s = tape.shape(ql);
    let k = s.last();
    let q = tape.softmax(ql, None);
    let q2 = tape.reshape(q, [s.rows(), k]);
    let qbar = tape.mean_axis(q2, 0, false);
    assert_close("qbar", tape.data(qbar), &c.output("qbar"));
    let lq = tape.log(qbar);
    let plq = tape.mul(qbar, lq);
    let sum = tape.sum(plq);
    let h = tape.neg(sum);
    assert_close("entropy", tape.data(h), &c.output("entropy"));
    let p = tape.param(ids["P"]);
    let p2 = tape.square(p);
    let n2 = tape.sum_axis(p2, 1, true);
    let n = tape.sqrt(n2);
    let pn = tape.div(p, n);
    let cm = tape.matmul_t(pn, pn, false, true);
    assert_close("C", tape.data(cm), &c.output("C"));
    let kk = tape.shape(cm).dim(0);
    let mut eye = Tensor::zeros([kk, kk]);
    for i in 0..kk {
        eye.data_mut()[i * kk + i] = 1.0;
    }
    let eye = tape.constant(&eye);
    let diff = tape.sub(cm, eye);
    let d2 = tape.square(diff);
    let lpd = tape.sum(d2);
    assert_close("decorrelation", tape.data(lpd), &c.output("decorrelation"));
    let a = tape.scale(h, -0.1);
    let b = tape.scale(lpd, 0.05);
    let loss = tape.add(a, b);
    assert_scalar("loss", tape.item(loss), c.loss());
    tape.backward(loss, 1.0, &mut grads);
    assert_close("dq_logits", tape.grad(ql).expect("dq").data(), &c.grad("q_logits"));
    check_param_grads(&c, &store, &ids, &grads);
}

#[test]
fn mappo_recurrent_actor() {
    let c = case("mappo_recurrent_actor");
    let (store, ids) = c.store();
    let obs = c.input("obs");
    let (t, b, _) = (obs.dims()[0], obs.dims()[1], obs.dims()[2]);
    let hidden = c.input("h0").dims()[1];
    let mut grads = Grads::new();
    let mut tape = Tape::new(&store);
    let p = |tape: &mut Tape<'_>, n: &str| tape.param(ids[n]);
    let x = tape.constant(&obs);
    let ln = |tape: &mut Tape<'_>, x: Var, g: &str, bb: &str| {
        let (g, bb) = (p(tape, g), p(tape, bb));
        tape.layer_norm(x, Some(g), Some(bb), 1e-5)
    };
    let x = ln(&mut tape, x, "ln0_g", "ln0_b");
    let (w1, b1) = (p(&mut tape, "fc1_W"), p(&mut tape, "fc1_b"));
    let x = tape.linear_act(x, w1, Some(b1), grdc_nn::Activation::Relu);
    let x = ln(&mut tape, x, "ln1_g", "ln1_b");
    let (w2, b2) = (p(&mut tape, "fc2_W"), p(&mut tape, "fc2_b"));
    let x = tape.linear_act(x, w2, Some(b2), grdc_nn::Activation::Relu);
    let x = ln(&mut tape, x, "ln2_g", "ln2_b");
    let gru = grdc_nn::Gru {
        weight_ih: ids["gru_w_ih"],
        weight_hh: ids["gru_w_hh"],
        bias_ih: ids["gru_b_ih"],
        bias_hh: ids["gru_b_hh"],
        input: hidden,
        hidden,
    };
    let h0 = tape.constant(&c.input("h0"));
    let masks = tape.constant(&c.input("masks"));
    let (hs, _) = gru.forward_seq(&mut tape, x, h0, Some(masks));
    let hs = ln(&mut tape, hs, "ln3_g", "ln3_b");
    let (wh, bh) = (p(&mut tape, "head_W"), p(&mut tape, "head_b"));
    let logits = tape.linear(hs, wh, Some(bh));
    assert_close("logits", tape.data(logits), &c.output("logits"));
    let avail = tape.constant(&c.input("avail"));
    let dist = tape.masked_categorical(logits, Some(avail), &actions(&c.input("actions")));
    assert_close("logp", tape.data(dist.logp), &c.output("logp"));
    let old = tape.constant(&c.input("logp_old"));
    let adv = tape.constant(&c.input("adv"));
    let (pg, _) = tape.ppo_clip_loss(dist.logp, old, adv, 0.2, None);
    let ent = tape.mean(dist.entropy);
    let ent = tape.scale(ent, -0.01);
    let loss = tape.add(pg, ent);
    assert_eq!(tape.shape(dist.logp).dims(), &[t, b]);
    assert_scalar("loss", tape.item(loss), c.loss());
    tape.backward(loss, 1.0, &mut grads);
    check_param_grads(&c, &store, &ids, &grads);
}

#[test]
fn adam() {
    let c = case("adam");
    let mut store = ParamStore::new();
    let id = store.add("p", c.input("p0"));
    let mut adam = Adam::new(
        AdamConfig { lr: 7e-4, beta1: 0.9, beta2: 0.999, eps: 1e-5, weight_decay: 0.0 },
        &store,
    );
    let p0 = c.input("p0");
    for (g, out) in [("g1", "after_step1"), ("g2", "after_step2")] {
        let mut grads = Grads::new();
        let mut tape = Tape::new(&store);
        let pv = tape.param(id);
        let gt = tape.constant(&c.input(g));
        let prod = tape.mul(pv, gt);
        let l = tape.sum(prod);
        tape.backward(l, 1.0, &mut grads);
        drop(tape);
        adam.step(&mut store, &grads);
        assert_close(out, store.get(id).data(), &c.output(out));
        // The update itself (≈ 7e-4 per step, a few per cent of |p|), to 1e-3 of its size:
        // the tolerance on the parameters alone would pass a wrong step.
        let moved: Vec<f32> =
            store.get(id).data().iter().zip(p0.data()).map(|(p, q)| p - q).collect();
        let want: Vec<f32> =
            c.output(out).data().iter().zip(p0.data()).map(|(p, q)| p - q).collect();
        for (i, (a, b)) in moved.iter().zip(&want).enumerate() {
            assert!((a - b).abs() <= 1e-3 * b.abs() + 1e-8, "{out} update[{i}]: {a} vs {b}");
        }
    }
    assert_eq!(adam.state(id).expect("state").step, 2);
}
