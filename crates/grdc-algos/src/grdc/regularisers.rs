//! GRDC's structural regularisers over the active prototypes, spec §2.
//!
//! ```text
//! (R1) q̄_k = Σ_r w_r q_{r,k} / Σ_r w_r                     (eq. 4, weighted by loss weights)
//! (R2) H(q̄) = −Σ_{k active} q̄_k ln q̄_k                     (maximised: −λ_re·H in the loss)
//! (R3) P̃_k = P_k / ‖P_k‖,  C = P̃ P̃ᵀ                         (eq. 5)
//! (R4) L_pd = Σ_{k,l active} (C_kl − δ_kl)²                  (= ‖C − I‖_F² on the active rows)
//! ```
//!
//! With the minibatch split into shards, `q̄` of (R1) is the mean over **all** shards. Each
//! shard then back-propagates the linear term whose gradient is that of `σ·λ·H(q̄)` with
//! respect to its own rows (σ = −1 to maximise), with `q̄` and `W = Σ_r w_r` pooled:
//!
//! ```text
//! (R5) ∂H/∂q_{r,k} = −(ln(q̄_k + ε) + q̄_k/(q̄_k + ε)) · w_r / W      (k active, ε = 10⁻¹²)
//! (R6) L_shard = Σ_{r ∈ shard, k} q_{r,k} · w_r · c_k,   c_k = σ·λ·∂H/∂q_{r,k} · W / w_r
//! ```

use grdc_nn::{Tape, Tensor, Var};

/// Role entropy `H(q̄)`, eqs. (R1)–(R2).
///
/// # Shapes
/// `q [R, K]` (rows of role probabilities), `weights [R]`, `active [K]` (1 = active) → `[]`.
pub fn role_entropy(tape: &mut Tape<'_>, q: Var, weights: &[f32], active: &[f32]) -> Var {
    let s = tape.shape(q);
    let (r, k) = (s.rows(), s.last());
    assert_eq!(weights.len(), r, "role_entropy: {} weights for {r} rows", weights.len());
    assert_eq!(active.len(), k, "role_entropy: {} active flags for {k} prototypes", active.len());
    let total: f32 = weights.iter().sum();
    let inv = if total > 0.0 { 1.0 / total } else { 0.0 };
    let w = tape.constant_slice([1, r], weights);
    let q2 = tape.reshape(q, [r, k]);
    let qbar = tape.matmul(w, q2);
    let qbar = tape.scale(qbar, inv);
    let lq = tape.add_scalar(qbar, 1e-12);
    let lq = tape.log(lq);
    let t = tape.mul(qbar, lq);
    let a = tape.constant_slice([1, k], active);
    let t = tape.mul(t, a);
    let s = tape.sum(t);
    tape.neg(s)
}

/// The shard's partial statistics of (R1): `[Σ_r w_r q_{r,1}, …, Σ_r w_r q_{r,K}, Σ_r w_r]`.
///
/// # Shapes
/// `q [R·K]` (row-major role probabilities), `weights [R]` → `[K + 1]`.
pub fn role_usage_partial(q: &[f32], weights: &[f32], k: usize) -> Vec<f64> {
    assert_eq!(q.len(), weights.len() * k, "role_usage_partial: {} values", q.len());
    let mut out = vec![0.0f64; k + 1];
    for (row, &w) in q.chunks_exact(k).zip(weights) {
        if w > 0.0 {
            out[k] += f64::from(w);
            for (o, &v) in out.iter_mut().zip(row) {
                *o += f64::from(w * v);
            }
        }
    }
    out
}

/// `H(q̄)` (R2) of pooled partials of [`role_usage_partial`] (0 without weight).
pub fn pooled_entropy(pooled: &[f64], active: &[f32]) -> f64 {
    let k = active.len();
    let total = pooled[k];
    if total <= 0.0 {
        return 0.0;
    }
    let mut h = 0.0;
    for (&u, &a) in pooled[..k].iter().zip(active) {
        if a > 0.0 {
            let q = u / total;
            h -= q * (q + 1e-12).ln();
        }
    }
    h
}

/// One shard's term (R6) for `coef · H(q̄)` with `q̄` from the pooled partials: its gradient
/// with respect to the shard's `q` is that of `coef · H(q̄)` (R5), and the sum over shards of
/// these gradients is the gradient of the minibatch term.
///
/// # Shapes
/// `q [R, K]`, `weights [R]`, `pooled [K + 1]`, `active [K]` → `[]`.
pub fn pooled_entropy_term(
    tape: &mut Tape<'_>,
    q: Var,
    weights: &[f32],
    pooled: &[f64],
    active: &[f32],
    coef: f32,
) -> Var {
    let s = tape.shape(q);
    let (r, k) = (s.rows(), s.last());
    assert_eq!(weights.len(), r, "pooled_entropy_term: {} weights for {r} rows", weights.len());
    assert_eq!(pooled.len(), k + 1, "pooled_entropy_term: {} pooled values", pooled.len());
    let total = pooled[k];
    let c: Vec<f32> = (0..k)
        .map(|j| {
            if total <= 0.0 || active[j] <= 0.0 {
                return 0.0;
            }
            let qb = pooled[j] / total;
            let dh = -((qb + 1e-12).ln() + qb / (qb + 1e-12)) / total;
            (f64::from(coef) * dh) as f32
        })
        .collect();
    let w = tape.constant_slice([1, r], weights);
    let q2 = tape.reshape(q, [r, k]);
    let wq = tape.matmul(w, q2);
    let c = tape.constant_slice([1, k], &c);
    let t = tape.mul(wq, c);
    tape.sum(t)
}

/// Prototype decorrelation `L_pd`, eqs. (R3)–(R4).
///
/// # Shapes
/// `p [K, D]`, `active [K]` → `[]`.
pub fn prototype_decorrelation(tape: &mut Tape<'_>, p: Var, active: &[f32]) -> Var {
    let s = tape.shape(p);
    let k = s.dims()[0];
    assert_eq!(
        active.len(),
        k,
        "prototype_decorrelation: {} active flags for {k} prototypes",
        active.len()
    );
    let sq = tape.square(p);
    let n2 = tape.sum_axis(sq, 1, true);
    let n2 = tape.add_scalar(n2, 1e-12);
    let norm = tape.sqrt(n2);
    let pn = tape.div(p, norm);
    let c = tape.matmul_t(pn, pn, false, true);
    let mut eye = Tensor::zeros([k, k]);
    let mut mask = Tensor::zeros([k, k]);
    for a in 0..k {
        eye.data_mut()[a * k + a] = 1.0;
        for b in 0..k {
            mask.data_mut()[a * k + b] = active[a] * active[b];
        }
    }
    let eye = tape.constant_owned(eye);
    let mask = tape.constant_owned(mask);
    let d = tape.sub(c, eye);
    let d = tape.mul(d, mask);
    let d2 = tape.square(d);
    tape.sum(d2)
}

#[cfg(test)]
mod tests {
    use super::*;
    use grdc_nn::{Grads, ParamStore};

    fn reference_dir() -> std::path::PathBuf {
        std::env::var("GRDC_REFERENCE_DIR").map(Into::into).unwrap_or_else(|_| {
            concat!(env!("CARGO_MANIFEST_DIR"), "/../../../shared/reference").into()
        })
    }

    fn tensor(v: &serde_json::Value) -> Tensor {
        let shape: Vec<usize> =
            v["shape"].as_array().unwrap().iter().map(|x| x.as_u64().unwrap() as usize).collect();
        let data: Vec<f32> =
            v["data"].as_array().unwrap().iter().map(|x| x.as_f64().unwrap() as f32).collect();
        Tensor::from_vec(grdc_nn::Shape::new(&shape), data)
    }

    #[test]
    fn regularisers_match_torch_reference() {
        let path = reference_dir().join("nn/torch_cases.json");
        let text =
            std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        let json: serde_json::Value = serde_json::from_str(&text).unwrap();
        let case = json["cases"]
            .as_array()
            .unwrap()
            .iter()
            .find(|c| c["name"] == "role_regularisers")
            .expect("case");
        let logits = tensor(&case["inputs"]["q_logits"]);
        let p = tensor(&case["params"]["P"]);
        let (b, n, k) = (logits.dims()[0], logits.dims()[1], logits.dims()[2]);
        let mut store = ParamStore::new();
        let pid = store.add("P", p);
        let mut tape = Tape::new(&store);
        let lv = tape.input_with_grad(&logits.clone().reshape([b * n, k]));
        let q = tape.softmax(lv, None);
        let active = vec![1.0; k];
        let h = role_entropy(&mut tape, q, &vec![1.0; b * n], &active);
        let pv = tape.param(pid);
        let pd = prototype_decorrelation(&mut tape, pv, &active);
        let h_s = tape.scale(h, -0.1);
        let pd_s = tape.scale(pd, 0.05);
        let loss = tape.add(h_s, pd_s);
        let near = |a: f32, b: f64, what: &str| {
            assert!((f64::from(a) - b).abs() < 1e-4 * (1.0 + b.abs()), "{what}: {a} vs {b}")
        };
        near(tape.item(h), case["outputs"]["entropy"]["data"][0].as_f64().unwrap(), "entropy");
        near(
            tape.item(pd),
            case["outputs"]["decorrelation"]["data"][0].as_f64().unwrap(),
            "decorrelation",
        );
        near(tape.item(loss), case["loss"].as_f64().unwrap(), "loss");
        let mut grads = Grads::new();
        tape.backward(loss, 1.0, &mut grads);
        let gl = tape.grad(lv).unwrap();
        let expect_l = tensor(&case["grads"]["q_logits"]);
        let expect_p = tensor(&case["grads"]["P"]);
        for (a, e) in gl.data().iter().zip(expect_l.data()) {
            assert!((a - e).abs() < 1e-5 + 1e-3 * e.abs(), "dq_logits {a} vs {e}");
        }
        for (a, e) in grads.get(pid).unwrap().data().iter().zip(expect_p.data()) {
            assert!((a - e).abs() < 1e-5 + 1e-3 * e.abs(), "dP {a} vs {e}");
        }
    }

    #[test]
    fn inactive_prototypes_are_excluded() {
        // Two identical active rows correlate (C_01 = 1); an inactive duplicate adds nothing.
        let mut store = ParamStore::new();
        let pid = store.add("P", Tensor::from_vec([3, 2], vec![1.0, 0.0, 1.0, 0.0, 0.0, 1.0]));
        let mut tape = Tape::new(&store);
        let pv = tape.param(pid);
        let all = prototype_decorrelation(&mut tape, pv, &[1.0, 1.0, 1.0]);
        let some = prototype_decorrelation(&mut tape, pv, &[1.0, 0.0, 1.0]);
        assert!((tape.item(all) - 2.0).abs() < 1e-5);
        assert!(tape.item(some).abs() < 1e-6);
        // Uniform over 2 active of 3 roles: H = ln 2.
        let q = tape.constant_slice([2, 3], &[0.5, 0.0, 0.5, 0.5, 0.0, 0.5]);
        let h = role_entropy(&mut tape, q, &[1.0, 1.0], &[1.0, 0.0, 1.0]);
        assert!((tape.item(h) - 2f32.ln()).abs() < 1e-5);
        // Zero-weight rows do not count.
        let q = tape.constant_slice([2, 2], &[1.0, 0.0, 0.0, 1.0]);
        let h = role_entropy(&mut tape, q, &[1.0, 0.0], &[1.0, 1.0]);
        assert!(tape.item(h).abs() < 1e-5);
    }

    /// Gradients of `coef·H(q̄)` with `q̄` over rows `0..r` of `logits`, as (a) one tape over
    /// all rows with [`role_entropy`] and (b) shards `0..cut` and `cut..r` each with
    /// [`pooled_entropy_term`] seeded with its share of the rows, then concatenated.
    fn entropy_grads(
        logits: &Tensor,
        weights: &[f32],
        active: &[f32],
        coef: f32,
        cut: usize,
    ) -> (Vec<f32>, Vec<f32>, f32, f64) {
        let (r, k) = (logits.dims()[0], logits.dims()[1]);
        let store = ParamStore::new();
        let mut tape = Tape::new(&store);
        let lv = tape.input_with_grad(logits);
        let q = tape.softmax(lv, None);
        let h = role_entropy(&mut tape, q, weights, active);
        let loss = tape.scale(h, coef);
        tape.backward(loss, 1.0, &mut Grads::new());
        let whole = tape.grad(lv).unwrap().data().to_vec();
        let h_whole = tape.item(h);
        let rows = [0..cut, cut..r];
        let parts: Vec<Vec<f64>> = rows
            .iter()
            .map(|rr| {
                let qs: Vec<f32> = {
                    let mut t = Tape::new(&store);
                    let l =
                        t.constant_slice([rr.len(), k], &logits.data()[rr.start * k..rr.end * k]);
                    let q = t.softmax(l, None);
                    t.data(q).to_vec()
                };
                role_usage_partial(&qs, &weights[rr.clone()], k)
            })
            .collect();
        let pooled: Vec<f64> = (0..=k).map(|j| parts[0][j] + parts[1][j]).collect();
        let mut sharded = Vec::new();
        for rr in rows {
            let mut t = Tape::new(&store);
            let part =
                Tensor::from_vec([rr.len(), k], logits.data()[rr.start * k..rr.end * k].to_vec());
            let lv = t.input_with_grad(&part);
            let q = t.softmax(lv, None);
            let term = pooled_entropy_term(&mut t, q, &weights[rr.clone()], &pooled, active, coef);
            // The trainer seeds a shard with its weight and divides the term by it: net 1.
            t.backward(term, 1.0, &mut Grads::new());
            sharded.extend_from_slice(t.grad(lv).unwrap().data());
        }
        (whole, sharded, h_whole, pooled_entropy(&pooled, active))
    }

    #[test]
    fn pooled_entropy_over_shards_has_the_gradient_of_the_whole_minibatch() {
        let (r, k) = (12, 5);
        let logits: Vec<f32> = (0..r * k).map(|i| ((i * 37 % 23) as f32 - 11.0) * 0.21).collect();
        let logits = Tensor::from_vec([r, k], logits);
        let weights: Vec<f32> = (0..r).map(|i| if i % 5 == 3 { 0.0 } else { 1.0 }).collect();
        let active = [1.0, 1.0, 0.0, 1.0, 1.0];
        for (coef, cut) in [(-0.1, 4), (0.1, 9), (-1.0, 1)] {
            let (whole, sharded, h, hp) = entropy_grads(&logits, &weights, &active, coef, cut);
            assert!((f64::from(h) - hp).abs() < 1e-5, "pooled H {hp} vs {h}");
            let scale = whole.iter().fold(0.0f32, |m, v| m.max(v.abs()));
            assert!(scale > 1e-4, "the term must move the logits");
            for (i, (a, b)) in whole.iter().zip(&sharded).enumerate() {
                assert!(
                    (a - b).abs() < 1e-6 + 1e-4 * scale,
                    "coef {coef} cut {cut} [{i}]: {a} vs {b}"
                );
            }
        }
        // Per-shard entropies (the naive split) give a different gradient: the test can fail.
        let store = ParamStore::new();
        let mut t = Tape::new(&store);
        let part = Tensor::from_vec([4, k], logits.data()[..4 * k].to_vec());
        let lv = t.input_with_grad(&part);
        let q = t.softmax(lv, None);
        let h = role_entropy(&mut t, q, &weights[..4], &active);
        let loss = t.scale(h, -0.1 * 4.0 / 10.0);
        t.backward(loss, 1.0, &mut Grads::new());
        let naive = t.grad(lv).unwrap().data().to_vec();
        let (whole, _, _, _) = entropy_grads(&logits, &weights, &active, -0.1, 4);
        let diff = naive.iter().zip(&whole).fold(0.0f32, |m, (a, b)| m.max((a - b).abs()));
        assert!(diff > 1e-4, "per-shard entropy should differ: {diff}");
    }
}
