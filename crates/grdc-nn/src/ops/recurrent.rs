//! The fused GRU: PyTorch's gate equations over a whole sequence with episode-start masks.
//!
//! Equations (PyTorch `nn.GRUCell`, rows of the weights ordered `[r; z; n]`):
//!
//! ```text
//! (G1) h̃_{t−1} = h_{t−1} ⊙ m_t                       (episode-start mask)
//! (G2) gi_t = x_t W_ihᵀ + b_ih,  gh_t = h̃_{t−1} W_hhᵀ + b_hh
//! (G3) r = σ(gi_r + gh_r),  z = σ(gi_z + gh_z)
//! (G4) n = tanh(gi_n + r ⊙ gh_n)
//! (G5) h_t = (1 − z) ⊙ n + z ⊙ h̃_{t−1}
//! ```
//!
//! `gi` for all steps is one GEMM done by the caller ([`Tape::linear`]); the op does one
//! `[B, H] × [H, 3H]` product per step against `W_hh` packed once per sequence
//! ([`PackedB`]) and a fused gate kernel. Its backward does the per-step `[B, 3H] × [3H, H]`
//! product (again with `W_hh` packed once) and accumulates `dW_hh` with a single GEMM over
//! all steps.

use crate::kernels::{self, PackedB, gemm, gemm_packed, sigmoid_approx, simd_fn, tanh_approx};
use crate::ops::linalg::beta;
use crate::tape::{Backward, GradSink, Tape, Values, Var};
use crate::tensor::Shape;

simd_fn! {
    /// (G3)–(G5) for `rows` rows; `cache` gets `[r, z, n, gh_n]` per row (`4H`).
    fn gates_forward(gi: &[f32], gh: &[f32], hm: &[f32], h: usize, out: &mut [f32], cache: &mut [f32]) {
        let rows = out.len() / h;
        for b in 0..rows {
            let gi = &gi[b * 3 * h..(b + 1) * 3 * h];
            let gh = &gh[b * 3 * h..(b + 1) * 3 * h];
            let hm = &hm[b * h..(b + 1) * h];
            let out = &mut out[b * h..(b + 1) * h];
            let cache = &mut cache[b * 4 * h..(b + 1) * 4 * h];
            let (gir, rest) = gi.split_at(h);
            let (giz, gin) = rest.split_at(h);
            let (ghr, rest) = gh.split_at(h);
            let (ghz, ghn) = rest.split_at(h);
            let (cr, rest) = cache.split_at_mut(h);
            let (cz, rest) = rest.split_at_mut(h);
            let (cn, cg) = rest.split_at_mut(h);
            for j in 0..h {
                let r = sigmoid_approx(gir[j] + ghr[j]);
                let z = sigmoid_approx(giz[j] + ghz[j]);
                let n = tanh_approx(r.mul_add(ghn[j], gin[j]));
                out[j] = z.mul_add(hm[j] - n, n);
                cr[j] = r;
                cz[j] = z;
                cn[j] = n;
                cg[j] = ghn[j];
            }
        }
    }
}

simd_fn! {
    /// Backward of (G3)–(G5) for one step: from `dh` (grad of h_t) writes `dgi`, `dgh`
    /// (`3H` per row) and `dhm_direct = dh ⊙ z`.
    fn gates_backward(dh: &[f32], hm: &[f32], cache: &[f32], h: usize, dgi: &mut [f32], dgh: &mut [f32], dhm: &mut [f32]) {
        let rows = dh.len() / h;
        for b in 0..rows {
            let dh = &dh[b * h..(b + 1) * h];
            let hm = &hm[b * h..(b + 1) * h];
            let cache = &cache[b * 4 * h..(b + 1) * 4 * h];
            let dgi = &mut dgi[b * 3 * h..(b + 1) * 3 * h];
            let dgh = &mut dgh[b * 3 * h..(b + 1) * 3 * h];
            let dhm = &mut dhm[b * h..(b + 1) * h];
            let (cr, rest) = cache.split_at(h);
            let (cz, rest) = rest.split_at(h);
            let (cn, cg) = rest.split_at(h);
            let (dir, rest) = dgi.split_at_mut(h);
            let (diz, din) = rest.split_at_mut(h);
            let (dhr, rest) = dgh.split_at_mut(h);
            let (dhz, dhn) = rest.split_at_mut(h);
            for j in 0..h {
                let (r, z, n, ghn) = (cr[j], cz[j], cn[j], cg[j]);
                let d = dh[j];
                let dn = d * (1.0 - z);
                let dz = d * (hm[j] - n);
                let dpn = dn * (1.0 - n * n);
                let dr = dpn * ghn;
                let dpr = dr * r * (1.0 - r);
                let dpz = dz * z * (1.0 - z);
                dir[j] = dpr;
                diz[j] = dpz;
                din[j] = dpn;
                dhr[j] = dpr;
                dhz[j] = dpz;
                dhn[j] = dpn * r;
                dhm[j] = d * z;
            }
        }
    }
}

struct GruSeqBackward {
    gi: Var,
    h0: Var,
    masks: Option<Var>,
    w_hh: Var,
    b_hh: Option<Var>,
    hm: Var,
    cache: Var,
    t: usize,
    b: usize,
    h: usize,
}

impl Backward for GruSeqBackward {
    fn backward(&self, g: &[f32], vals: &Values<'_>, sink: &mut GradSink<'_>) {
        let (t_len, bsz, h) = (self.t, self.b, self.h);
        let (bh, b3h) = (bsz * h, bsz * 3 * h);
        let hm = vals.data(self.hm);
        let cache = vals.data(self.cache);
        let w = vals.data(self.w_hh);
        let masks = self.masks.map(|m| vals.data(m));
        let mut dgh = sink.scratch(t_len * b3h);
        // dgi goes straight into the slot of gi when that slot is fresh.
        let fresh = sink.take_fresh(self.gi);
        let direct = fresh.is_some();
        let mut dgi = fresh.unwrap_or_else(|| sink.scratch(t_len * b3h));
        let mut pw = PackedB::from_buffer(sink.scratch(PackedB::packed_len(3 * h, h)));
        pw.pack(3 * h, h, w, false);
        let mut carry = sink.scratch(bh);
        let mut dh = sink.scratch(bh);
        let mut dhm = sink.scratch(bh);
        carry.fill(0.0);
        for t in (0..t_len).rev() {
            // dh_t = dout_t + carry
            for j in 0..bh {
                dh[j] = g[t * bh + j] + carry[j];
            }
            gates_backward(
                &dh,
                &hm[t * bh..(t + 1) * bh],
                &cache[t * 4 * bh..(t + 1) * 4 * bh],
                h,
                &mut dgi[t * b3h..(t + 1) * b3h],
                &mut dgh[t * b3h..(t + 1) * b3h],
                &mut dhm,
            );
            // dh̃ = dh ⊙ z + dgh W_hh       [B, 3H] x [3H, H]
            gemm_packed(bsz, &dgh[t * b3h..(t + 1) * b3h], &pw, 1.0, &mut dhm);
            // (G1): d h_{t−1} = dh̃ ⊙ m_t
            match masks {
                Some(m) => {
                    let m = &m[t * bsz..(t + 1) * bsz];
                    for (row, (c, d)) in
                        carry.chunks_exact_mut(h).zip(dhm.chunks_exact(h)).enumerate()
                    {
                        let mv = m[row];
                        for j in 0..h {
                            c[j] = d[j] * mv;
                        }
                    }
                }
                None => carry.copy_from_slice(&dhm),
            }
        }
        if direct {
            sink.put_fresh(self.gi, dgi);
        } else {
            sink.accumulate(self.gi, &dgi);
            sink.give(dgi);
        }
        sink.accumulate(self.h0, &carry);
        // dW_hh += Σ_t dgh_tᵀ h̃_{t−1}     [3H, T·B] x [T·B, H]
        if let Some((dw, first)) = sink.slot(self.w_hh) {
            gemm(3 * h, t_len * bsz, h, 1.0, &dgh, true, hm, false, beta(first), dw);
        }
        if let Some(b) = self.b_hh
            && let Some((db, first)) = sink.slot(b)
        {
            kernels::col_sum(&dgh, 3 * h, db, !first);
        }
        for v in [dgh, carry, dh, dhm, pw.into_buffer()] {
            sink.give(v);
        }
    }
}

impl Tape<'_> {
    /// A GRU over `T` steps from precomputed input gates, eqs. (G1)–(G5).
    ///
    /// # Shapes
    /// `gi [T, B, 3H]` (= `x W_ihᵀ + b_ih`), `h0 [B, H]`, `masks [T, B]` (0 at an episode
    /// start), `w_hh [3H, H]`, `b_hh [3H]` → `[T, B, H]` (the hidden state after every step).
    pub fn gru_sequence(
        &mut self,
        gi: Var,
        h0: Var,
        masks: Option<Var>,
        w_hh: Var,
        b_hh: Option<Var>,
    ) -> Var {
        let gs = self.shape(gi);
        let hs = self.shape(h0);
        let ws = self.shape(w_hh);
        assert_eq!(hs.rank(), 2, "gru_sequence: h0 must be [B, H], got {hs:?}");
        let (bsz, h) = (hs.dims()[0], hs.dims()[1]);
        assert!(
            gs.rank() == 3 && gs.dims()[1] == bsz && gs.dims()[2] == 3 * h,
            "gru_sequence: gi must be [T, {bsz}, {}], got {gs:?}",
            3 * h
        );
        assert_eq!(
            ws.dims(),
            &[3 * h, h],
            "gru_sequence: w_hh must be [{}, {h}], got {ws:?}",
            3 * h
        );
        let t_len = gs.dims()[0];
        if let Some(m) = masks {
            assert_eq!(
                self.shape(m).numel(),
                t_len * bsz,
                "gru_sequence: masks {:?} vs [T={t_len}, B={bsz}]",
                self.shape(m)
            );
        }
        if let Some(b) = b_hh {
            assert_eq!(
                self.shape(b).numel(),
                3 * h,
                "gru_sequence: b_hh {:?} vs [{}]",
                self.shape(b),
                3 * h
            );
        }
        let (bh, b3h) = (bsz * h, bsz * 3 * h);
        let mut out = self.alloc(Shape::new(&[t_len, bsz, h]));
        let mut hm = self.alloc(Shape::new(&[t_len * bsz, h]));
        let mut cache = self.alloc(Shape::new(&[t_len * bsz, 4 * h]));
        let mut gh = self.arena.take(b3h);
        let mut pw = PackedB::from_buffer(self.arena.take(PackedB::packed_len(h, 3 * h)));
        {
            let (gid, h0d, wd) = (self.data(gi), self.data(h0), self.data(w_hh));
            let bd = b_hh.map(|b| self.data(b));
            let md = masks.map(|m| self.data(m));
            let (od, hmd, cd) = (out.data_mut(), hm.data_mut(), cache.data_mut());
            pw.pack(h, 3 * h, wd, true);
            for t in 0..t_len {
                // (G1)
                {
                    let prev: &[f32] = if t == 0 { h0d } else { &od[(t - 1) * bh..t * bh] };
                    let dst = &mut hmd[t * bh..(t + 1) * bh];
                    match md {
                        Some(m) => {
                            let m = &m[t * bsz..(t + 1) * bsz];
                            for (row, (d, p)) in
                                dst.chunks_exact_mut(h).zip(prev.chunks_exact(h)).enumerate()
                            {
                                let mv = m[row];
                                for j in 0..h {
                                    d[j] = p[j] * mv;
                                }
                            }
                        }
                        None => dst.copy_from_slice(prev),
                    }
                }
                // (G2) gh = h̃ W_hhᵀ + b_hh
                let hm_t = &hmd[t * bh..(t + 1) * bh];
                match bd {
                    Some(b) => {
                        for row in gh.chunks_exact_mut(3 * h) {
                            row.copy_from_slice(b);
                        }
                        gemm_packed(bsz, hm_t, &pw, 1.0, &mut gh);
                    }
                    None => gemm_packed(bsz, hm_t, &pw, 0.0, &mut gh),
                }
                gates_forward(
                    &gid[t * b3h..(t + 1) * b3h],
                    &gh,
                    hm_t,
                    h,
                    &mut od[t * bh..(t + 1) * bh],
                    &mut cd[t * 4 * bh..(t + 1) * 4 * bh],
                );
            }
        }
        self.arena.give(gh);
        self.arena.give(pw.into_buffer());
        let inputs = [gi, h0, w_hh, b_hh.unwrap_or(w_hh)];
        if !self.any_needs_grad(&inputs) {
            self.arena.give(hm.into_vec());
            self.arena.give(cache.into_vec());
            return self.save(out);
        }
        let hm = self.save(hm);
        let cache = self.save(cache);
        self.record(out, &inputs, |_| GruSeqBackward {
            gi,
            h0,
            masks,
            w_hh,
            b_hh,
            hm,
            cache,
            t: t_len,
            b: bsz,
            h,
        })
    }
}
