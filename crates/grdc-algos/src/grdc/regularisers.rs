//! GRDC's structural regularisers over the active prototypes, spec §2.
//!
//! ```text
//! (R1) q̄_k = Σ_r w_r q_{r,k} / Σ_r w_r                     (eq. 4, weighted by loss weights)
//! (R2) H(q̄) = −Σ_{k active} q̄_k ln q̄_k                     (maximised: −λ_re·H in the loss)
//! (R3) P̃_k = P_k / ‖P_k‖,  C = P̃ P̃ᵀ                         (eq. 5)
//! (R4) L_pd = Σ_{k,l active} (C_kl − δ_kl)²                  (= ‖C − I‖_F² on the active rows)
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
}
