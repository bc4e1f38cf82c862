//! Property tests of op invariants over random inputs.

use grdc_nn::{Grads, ParamStore, Tape, Tensor};
use proptest::prelude::*;

fn rows_and_mask() -> impl Strategy<Value = (usize, usize, Vec<f32>, Vec<bool>)> {
    (1usize..6, 1usize..7).prop_flat_map(|(r, c)| {
        (
            Just(r),
            Just(c),
            prop::collection::vec(-20.0f32..20.0, r * c),
            prop::collection::vec(any::<bool>(), r * c),
        )
    })
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 64, ..ProptestConfig::default() })]

    /// Masked softmax rows sum to 1 (or are all zero when fully masked), masked entries are 0,
    /// and log-softmax is finite everywhere with the same probabilities.
    #[test]
    fn masked_softmax_is_a_distribution((r, c, x, m) in rows_and_mask()) {
        let store = ParamStore::new();
        let mut tape = Tape::new(&store);
        let xv = tape.input_with_grad(&Tensor::from_vec([r, c], x));
        let mask = Tensor::from_vec([r, c], m.iter().map(|&b| f32::from(b)).collect());
        let mv = tape.constant(&mask);
        let p = tape.softmax(xv, Some(mv));
        let lp = tape.log_softmax(xv, Some(mv));
        let ent = tape.categorical_entropy(lp);
        let (pd, lpd) = (tape.data(p).to_vec(), tape.data(lp).to_vec());
        for i in 0..r {
            let any = m[i * c..(i + 1) * c].iter().any(|&b| b);
            let s: f32 = pd[i * c..(i + 1) * c].iter().sum();
            prop_assert!(if any { (s - 1.0).abs() < 1e-5 } else { s == 0.0 }, "row {i} sums to {s}");
            for j in 0..c {
                let k = i * c + j;
                prop_assert!(lpd[k].is_finite());
                if !m[k] { prop_assert_eq!(pd[k], 0.0); }
                else { prop_assert!((lpd[k].exp() - pd[k]).abs() < 1e-5); }
            }
            prop_assert!(tape.data(ent)[i] >= -1e-6);
        }
        let l = tape.sum(ent);
        tape.backward(l, 1.0, &mut Grads::new());
        prop_assert!(tape.grad(xv).expect("grad").data().iter().all(|g| g.is_finite()));
    }

    /// Straight-through Gumbel-softmax gives one-hot rows on available entries.
    #[test]
    fn gumbel_hard_is_one_hot((r, c, x, m) in rows_and_mask(), seed in 0u64..1000) {
        use rand::SeedableRng;
        let store = ParamStore::new();
        let mut tape = Tape::inference(&store);
        let xv = tape.constant(&Tensor::from_vec([r, c], x));
        let mask = Tensor::from_vec([r, c], m.iter().map(|&b| f32::from(b)).collect());
        let mv = tape.constant(&mask);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let y = tape.gumbel_softmax_rng(xv, 0.5, true, Some(mv), &mut rng);
        for i in 0..r {
            let row = &tape.data(y)[i * c..(i + 1) * c];
            let any = m[i * c..(i + 1) * c].iter().any(|&b| b);
            prop_assert_eq!(row.iter().filter(|&&v| v == 1.0).count(), usize::from(any));
            prop_assert!(row.iter().all(|&v| v == 0.0 || v == 1.0));
            for j in 0..c { if row[j] == 1.0 { prop_assert!(m[i * c + j]); } }
        }
    }

    /// Reshape and transpose twice are identities; concat then split round-trips.
    #[test]
    fn shape_round_trips(a in 1usize..5, b in 1usize..5, c in 1usize..5, seed in 0u64..100) {
        let data: Vec<f32> = (0..a * b * c).map(|i| ((i as u64 * 31 + seed) % 17) as f32).collect();
        let t = Tensor::from_vec([a, b, c], data);
        let store = ParamStore::new();
        let mut tape = Tape::inference(&store);
        let x = tape.constant(&t);
        let tt = tape.transpose(x, 0, 2);
        let back = tape.transpose(tt, 0, 2);
        prop_assert_eq!(tape.to_tensor(back), t.clone());
        let cat = tape.concat(&[x, x], 1);
        let parts = tape.split(cat, &[b, b], 1);
        prop_assert_eq!(tape.to_tensor(parts[1]), t.clone());
        let r = tape.reshape(x, [a * b * c]);
        prop_assert_eq!(tape.data(r), t.data());
    }
}

/// A logit of `−∞` (an action masked by the caller's own fill, not by `avail`) has
/// probability 0 and adds nothing to the entropy: entropy and gradients stay finite, as
/// `torch.distributions.Categorical.entropy` keeps them.
#[test]
fn entropy_of_minus_infinity_logits_is_finite() {
    let store = ParamStore::new();
    let mut tape = Tape::new(&store);
    let x = Tensor::from_vec([2, 3], vec![0.5, f32::NEG_INFINITY, -0.5, 1.0, 2.0, 3.0]);
    let xv = tape.input_with_grad(&x);
    let lp = tape.log_softmax(xv, None);
    let ent = tape.categorical_entropy(lp);
    let h = tape.data(ent).to_vec();
    // Row 0 is the two-way softmax of (0.5, −0.5).
    let p = 1.0 / (1.0 + (-1.0f32).exp());
    let want = -(p * p.ln() + (1.0 - p) * (1.0 - p).ln());
    assert!((h[0] - want).abs() < 1e-5, "{h:?} against {want}");
    assert!(h[1].is_finite());
    let l = tape.sum(ent);
    tape.backward(l, 1.0, &mut Grads::new());
    let g = tape.grad(xv).expect("grad");
    assert!(g.data().iter().all(|v| v.is_finite()), "{:?}", g.data());
    assert_eq!(g.data()[1], 0.0, "no gradient through a zero-probability entry");
}

/// A row whose allowed logits are all −∞ is fully masked: its log-probabilities are all 0,
/// as the forward writes them, and so is its gradient (the backward tests the row as the
/// forward does, not by the mask alone).
#[test]
fn a_row_of_minus_infinity_logits_is_fully_masked_forward_and_backward() {
    let store = ParamStore::new();
    let mut tape = Tape::new(&store);
    let inf = f32::NEG_INFINITY;
    let x = Tensor::from_vec([2, 3], vec![inf, inf, 0.3, 1.0, 2.0, 3.0]);
    let mask = Tensor::from_vec([2, 3], vec![1.0, 1.0, 0.0, 1.0, 1.0, 1.0]);
    let xv = tape.input_with_grad(&x);
    let mv = tape.constant(&mask);
    let lp = tape.log_softmax(xv, Some(mv));
    assert_eq!(&tape.data(lp)[..3], &[0.0, 0.0, 0.0], "row 0 is fully masked");
    let w = tape.constant(&Tensor::from_vec([2, 3], vec![1.0, 2.0, 3.0, 0.5, -1.0, 0.25]));
    let weighted = tape.mul(lp, w);
    let l = tape.sum(weighted);
    tape.backward(l, 1.0, &mut Grads::new());
    let g = tape.grad(xv).expect("grad").data().to_vec();
    assert_eq!(&g[..3], &[0.0, 0.0, 0.0], "{g:?}");
    assert!(g[3..].iter().all(|v| v.is_finite() && *v != 0.0), "{g:?}");
}
