//! The evidential part of T2MAC, outside the tape: subjective-logic opinions of the
//! agents' evidence, the targeted sends, the fold of received opinions by the reduced
//! Dempster–Shafer rule, and the selector's targets (eqs. (E5)–(E9) of [`super::model`]).
//!
//! ```text
//! (E5) S = Σ_k e_k + A,   b_k = e_k / S,   u = A / S                 opinion of evidence e
//! (E7) C = Σ_{k≠l} b_k b'_l,   b ← (b b' + b u' + b' u) / (1 − C),   u ← u u' / (1 − C)
//! (E8) ê_k = b_k A / u                                                  evidence of an opinion
//! (E9) Δu_ij = u_j − u(ω_j ⊕ ω_i);  labels y_ij = [Δu_ij > m]  ("pairwise"),
//!      or one target τ_i = argmax_j Δu_ij if it exceeds m, else i  ("softmax")
//! ```
//! The fold runs in `f64` and starts from the vacuous opinion `(b = 0, u = 1)`; folding a
//! single opinion gives that opinion back, so a receiver with one sender gets the sender's
//! evidence. `1 − C ≥ u + u' − u u' > 0`, so the rule never divides by zero.

/// Scratch of the fold, kept between steps so that a step allocates nothing.
#[derive(Debug, Default)]
pub struct FusionScratch {
    belief: Vec<f64>,
    other: Vec<f64>,
}

/// (E5): writes the belief masses of evidence `e [A]` into `b` and returns the uncertainty.
pub fn opinion(e: &[f32], b: &mut [f64]) -> f64 {
    let a = e.len() as f64;
    let s = e.iter().map(|&v| f64::from(v)).sum::<f64>() + a;
    for (b, &e) in b.iter_mut().zip(e) {
        *b = f64::from(e) / s;
    }
    a / s
}

/// (E7): folds the opinion `(b1, u1)` into `(b0, u0)`.
pub fn combine(b0: &mut [f64], u0: &mut f64, b1: &[f64], u1: f64) {
    let (s0, s1) = (b0.iter().sum::<f64>(), b1.iter().sum::<f64>());
    let same: f64 = b0.iter().zip(b1).map(|(x, y)| x * y).sum();
    let norm = 1.0 - (s0 * s1 - same);
    for (b, &c) in b0.iter_mut().zip(b1) {
        *b = (*b * c + *b * u1 + c * *u0) / norm;
    }
    *u0 = *u0 * u1 / norm;
}

/// (E8): the evidence of the opinion `(b, u)` over `b.len()` classes.
pub fn evidence(b: &[f64], u: f64, out: &mut [f32]) {
    let a = b.len() as f64;
    for (o, &b) in out.iter_mut().zip(b) {
        *o = (b * a / u) as f32;
    }
}

/// The uncertainty of total evidence `total` over `a` classes, `A / (E + A)`.
pub fn uncertainty(total: f64, a: usize) -> f64 {
    a as f64 / (total + a as f64)
}

/// (E6)'s sends from the selector's probabilities: `send[t, i, j] = 1` when sender `i`'s
/// probability of target `j` exceeds `threshold`, both are alive and `i ≠ j`.
///
/// # Shapes
/// `select [T, N, N]` (row `i` the sender), `alive [T, N]` → `send [T, N, N]`.
pub fn send_mask(select: &[f32], alive: &[f32], n: usize, threshold: f32, send: &mut Vec<f32>) {
    send.clear();
    send.resize(select.len(), 0.0);
    for (r, row) in select.chunks_exact(n).enumerate() {
        let (team, i) = (r / n, r % n);
        if alive[r] <= 0.5 {
            continue;
        }
        for (j, &p) in row.iter().enumerate() {
            if j != i && alive[team * n + j] > 0.5 && p > threshold {
                send[r * n + j] = 1.0;
            }
        }
    }
}

/// (E7)–(E8) for every receiver: `fused[t, j]` is the evidence of the fold, from the vacuous
/// opinion, of the opinions of the senders `i` with `send[t, i, j] = 1` in ascending `i`;
/// zero for a receiver nobody sends to.
///
/// # Shapes
/// `evidence [T·N, A]`, `send [T, N, N]` → `fused [T·N, A]`.
pub fn fuse_received(
    evidence_rows: &[f32],
    send: &[f32],
    n: usize,
    a: usize,
    scratch: &mut FusionScratch,
    fused: &mut Vec<f32>,
) {
    fused.clear();
    fused.resize(evidence_rows.len(), 0.0);
    scratch.belief.resize(a, 0.0);
    scratch.other.resize(a, 0.0);
    let rows = evidence_rows.len() / a;
    for r in 0..rows {
        let (team, j) = (r / n, r % n);
        let (b, other) = (&mut scratch.belief, &mut scratch.other);
        b.iter_mut().for_each(|v| *v = 0.0);
        let mut u = 1.0;
        let mut any = false;
        for i in 0..n {
            if send[(team * n + i) * n + j] > 0.5 {
                let s = team * n + i;
                let ui = opinion(&evidence_rows[s * a..(s + 1) * a], other);
                combine(b, &mut u, other, ui);
                any = true;
            }
        }
        if any {
            evidence(b, u, &mut fused[r * a..(r + 1) * a]);
        }
    }
}

/// (E9)'s uncertainty drops `Δu_ij = u_j − u(ω_j ⊕ ω_i)` of every living ordered pair
/// `i ≠ j`: how much receiver `j`'s own opinion, fused with sender `i`'s by (E7), loses
/// uncertainty; `NaN` where `i` or `j` is dead and on the diagonal.
///
/// # Shapes
/// `evidence [T·N, A]`, `alive [T, N]` → `drops [T, N, N]` (row `i` the sender).
pub fn uncertainty_drops(
    evidence_rows: &[f32],
    alive: &[f32],
    n: usize,
    a: usize,
    scratch: &mut FusionScratch,
    drops: &mut Vec<f64>,
) {
    let rows = evidence_rows.len() / a;
    drops.clear();
    drops.resize(rows * n, f64::NAN);
    scratch.belief.resize(a, 0.0);
    scratch.other.resize(a, 0.0);
    let row = |r: usize| &evidence_rows[r * a..(r + 1) * a];
    for r in (0..rows).filter(|&r| alive[r] > 0.5) {
        let team = r / n;
        for j in (0..n).filter(|&j| j != r % n && alive[team * n + j] > 0.5) {
            let (b, other) = (&mut scratch.belief, &mut scratch.other);
            let mut u = opinion(row(team * n + j), b);
            let before = u;
            let ui = opinion(row(r), other);
            combine(b, &mut u, other, ui);
            drops[r * n + j] = before - u;
        }
    }
}

/// (E9), `selector = "softmax"`: the target of every sender, the living teammate with the
/// largest drop when that exceeds `min_uncer`, otherwise the sender itself (silence); ties
/// go to the lower index.
///
/// # Shapes
/// `drops [T, N, N]` (of [`uncertainty_drops`]) → `targets [T·N]` (indices within the team).
pub fn selector_targets(drops: &[f64], n: usize, min_uncer: f32, targets: &mut Vec<u32>) {
    targets.clear();
    for (r, row) in drops.chunks_exact(n).enumerate() {
        let mut best = (f64::from(min_uncer), (r % n) as u32);
        for (j, &d) in row.iter().enumerate() {
            if d > best.0 {
                best = (d, j as u32);
            }
        }
        targets.push(best.1);
    }
}

/// (E9), `selector = "pairwise"`: `labels[t, i, j] = [Δu_ij > min_uncer]` for every living
/// pair, 0 elsewhere.
///
/// # Shapes
/// `drops [T, N, N]` → `labels [T, N, N]`.
pub fn pair_labels(drops: &[f64], min_uncer: f32, labels: &mut Vec<f32>) {
    labels.clear();
    labels.extend(drops.iter().map(|&d| f32::from(u8::from(d > f64::from(min_uncer)))));
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: f64, b: f64) -> bool {
        (a - b).abs() < 1e-12
    }

    #[test]
    fn an_opinion_splits_evidence_into_belief_and_uncertainty() {
        // e = (2, 0): S = 4, b = (0.5, 0), u = 0.5.
        let mut b = [0.0; 2];
        let u = opinion(&[2.0, 0.0], &mut b);
        assert_eq!((b, u), ([0.5, 0.0], 0.5));
        let mut back = [0.0f32; 2];
        evidence(&b, u, &mut back);
        assert_eq!(back, [2.0, 0.0], "(E8) inverts (E5)");
        assert_eq!(uncertainty(2.0, 2), 0.5);
    }

    #[test]
    fn dempster_fusion_of_hand_computed_opinions() {
        // Vacuous ⊕ ω = ω.
        let (mut b, mut u) = ([0.0, 0.0], 1.0);
        combine(&mut b, &mut u, &[0.5, 0.0], 0.5);
        assert!(close(b[0], 0.5) && close(b[1], 0.0) && close(u, 0.5));
        // Two agreeing opinions of evidence (2, 0): C = 0, b = (0.75, 0), u = 0.25, so the
        // evidence grows to (6, 0) = e + e' + e e'/A.
        combine(&mut b, &mut u, &[0.5, 0.0], 0.5);
        assert!(close(b[0], 0.75) && close(b[1], 0.0) && close(u, 0.25));
        let mut e = [0.0f32; 2];
        evidence(&b, u, &mut e);
        assert_eq!(e, [6.0, 0.0]);
        // Conflicting (2, 0) and (0, 2): C = 0.25, b = (1/3, 1/3), u = 1/3, evidence (2, 2).
        let (mut b, mut u) = ([0.5, 0.0], 0.5);
        combine(&mut b, &mut u, &[0.0, 0.5], 0.5);
        assert!(close(b[0], 1.0 / 3.0) && close(b[1], 1.0 / 3.0) && close(u, 1.0 / 3.0));
        evidence(&b, u, &mut e);
        assert!((e[0] - 2.0).abs() < 1e-6 && (e[1] - 2.0).abs() < 1e-6, "{e:?}");
    }

    #[test]
    fn sends_need_a_confident_selector_and_two_living_agents() {
        // One team of 3, agent 2 dead. Sender 0 picks 1 (0.8), sender 1 picks 0 at 0.7 (below
        // the threshold), the dead sender 2 picks 0 with 0.9, and row 0 also "picks" itself
        // (ignored) where it would pass.
        let select = [0.1, 0.8, 0.1, 0.7, 0.2, 0.1, 0.9, 0.05, 0.05];
        let alive = [1.0, 1.0, 0.0];
        let mut send = Vec::new();
        send_mask(&select, &alive, 3, 0.75, &mut send);
        assert_eq!(send, [0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]);
        send_mask(&[0.9, 0.05, 0.05, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0], &alive, 3, 0.75, &mut send);
        assert!(send.iter().all(|&s| s == 0.0), "nobody sends to itself");
        send_mask(&select, &alive, 3, 0.0, &mut send);
        assert_eq!(send, [0.0, 1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0], "θ = 0: every living pair");
    }

    #[test]
    fn receivers_fold_what_they_are_sent() {
        // Team of 3, A = 2: agents 0 and 1 send (2, 0) to 2; nobody sends to 0 or 1.
        let ev = [2.0, 0.0, 2.0, 0.0, 0.0, 5.0];
        let mut send = vec![0.0; 9];
        send[2] = 1.0; // 0 → 2
        send[3 + 2] = 1.0; // 1 → 2
        let (mut scratch, mut fused) = (FusionScratch::default(), Vec::new());
        fuse_received(&ev, &send, 3, 2, &mut scratch, &mut fused);
        assert_eq!(fused, [0.0, 0.0, 0.0, 0.0, 6.0, 0.0]);
        // One sender: the receiver gets that sender's evidence.
        send[3 + 2] = 0.0;
        fuse_received(&ev, &send, 3, 2, &mut scratch, &mut fused);
        assert_eq!(fused, [0.0, 0.0, 0.0, 0.0, 2.0, 0.0]);
    }

    #[test]
    fn targets_and_labels_follow_the_uncertainty_drops() {
        // A = 2: agent 0 knows nothing (u = 1), agents 1 and 2 hold the conflicting opinions
        // (2, 0) and (0, 2) (u = 1/2; fused, u = 1/3). Δu: 0 → any = 0; 1 → 0 = 1/2,
        // 1 → 2 = 1/6; 2 → 0 = 1/2, 2 → 1 = 1/6.
        let ev = [0.0, 0.0, 2.0, 0.0, 0.0, 2.0];
        let (mut scratch, mut drops) = (FusionScratch::default(), Vec::new());
        uncertainty_drops(&ev, &[1.0; 3], 3, 2, &mut scratch, &mut drops);
        let want = [f64::NAN, 0.0, 0.0, 0.5, f64::NAN, 1.0 / 6.0, 0.5, 1.0 / 6.0, f64::NAN];
        for (d, w) in drops.iter().zip(want) {
            assert!(if w.is_nan() { d.is_nan() } else { close(*d, w) }, "{drops:?}");
        }
        let mut targets = Vec::new();
        selector_targets(&drops, 3, 0.1, &mut targets);
        assert_eq!(targets, [0, 0, 0], "0 stays silent, 1 and 2 inform 0");
        selector_targets(&drops, 3, 0.6, &mut targets);
        assert_eq!(targets, [0, 1, 2], "no drop above 0.6: everyone silent");
        let mut labels = Vec::new();
        pair_labels(&drops, 0.1, &mut labels);
        assert_eq!(labels, [0.0, 0.0, 0.0, 1.0, 0.0, 1.0, 1.0, 1.0, 0.0]);
        pair_labels(&drops, 0.2, &mut labels);
        assert_eq!(labels, [0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 1.0, 0.0, 0.0]);
        // Agent 0 dead: it has no pairs; 1 and 2 inform each other (1/6 > 0.1).
        uncertainty_drops(&ev, &[0.0, 1.0, 1.0], 3, 2, &mut scratch, &mut drops);
        selector_targets(&drops, 3, 0.1, &mut targets);
        assert_eq!(targets, [0, 2, 1]);
        pair_labels(&drops, 0.1, &mut labels);
        assert_eq!(labels, [0.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 1.0, 0.0]);
    }
}
