//! Edge lists of GRDC's two graphs over the rows `r = g·N + i` of `G` teams of `N` agents
//! (a team is one env at one time step), and the keyed Gumbel noise.
//!
//! - Interaction graph (spec §1.2): `j ∈ G_i` iff `i ≠ j`, both alive, and `i` sees `j` or
//!   `j` sees `i`.
//! - Communication edges (spec §1.5): every living pair `i ≠ j` (dense path) or only the
//!   living pairs with the same hard role (sparse path, built by bucketing agents by role in
//!   `O(N + Σ_ρ b_ρ²)` per team).

use grdc_nn::ops::grdc_ops::EdgeList;

/// Build the interaction graph `G_i` from `visible [G, N, N]` and `alive [G, N]`.
pub fn neighbour_edges(
    groups: usize,
    n: usize,
    visible: &[f32],
    alive: &[f32],
    out: &mut EdgeList,
) {
    assert_eq!(
        visible.len(),
        groups * n * n,
        "neighbour_edges: visible has {} values for [{groups}, {n}, {n}]",
        visible.len()
    );
    assert_eq!(
        alive.len(),
        groups * n,
        "neighbour_edges: alive has {} values for [{groups}, {n}]",
        alive.len()
    );
    out.clear();
    reserve_dense(out, groups, n, n.saturating_sub(1));
    for g in 0..groups {
        let vis = &visible[g * n * n..(g + 1) * n * n];
        let al = &alive[g * n..(g + 1) * n];
        for i in 0..n {
            if al[i] > 0.5 {
                for j in 0..n {
                    if j != i && al[j] > 0.5 && (vis[i * n + j] > 0.5 || vis[j * n + i] > 0.5) {
                        out.push((g * n + j) as u32);
                    }
                }
            }
            out.end_row();
        }
    }
}

/// Every living pair `i ≠ j` of each team (the dense communication path).
pub fn living_pair_edges(groups: usize, n: usize, alive: &[f32], out: &mut EdgeList) {
    assert_eq!(
        alive.len(),
        groups * n,
        "living_pair_edges: alive has {} values for [{groups}, {n}]",
        alive.len()
    );
    out.clear();
    reserve_dense(out, groups, n, n.saturating_sub(1));
    for g in 0..groups {
        let al = &alive[g * n..(g + 1) * n];
        for i in 0..n {
            if al[i] > 0.5 {
                for (j, &aj) in al.iter().enumerate() {
                    if j != i && aj > 0.5 {
                        out.push((g * n + j) as u32);
                    }
                }
            }
            out.end_row();
        }
    }
}

/// Up to this many agents, edge producers reserve the all-pairs edge count at once, so the
/// per-edge buffers of the attention ops keep one size class however the graph changes.
const DENSE_RESERVE_AGENTS: usize = 64;

/// Reserve `per_agent` edges for each of the `n` agents of `groups` teams (the all-pairs
/// count) up to [`DENSE_RESERVE_AGENTS`] agents.
pub(crate) fn reserve_dense(out: &mut EdgeList, groups: usize, n: usize, per_agent: usize) {
    if n <= DENSE_RESERVE_AGENTS {
        out.reserve_total(groups * n * per_agent);
    }
}

/// Reused buckets of [`same_role_edges`].
#[derive(Debug, Default, Clone)]
pub struct RoleBuckets {
    start: Vec<u32>,
    fill: Vec<u32>,
    members: Vec<u32>,
}

/// Same-role living pairs `i ≠ j` of each team (the sparse communication path), from hard
/// `roles [G, N]` in `0..k`.
pub fn same_role_edges(
    groups: usize,
    n: usize,
    k: usize,
    roles: &[u32],
    alive: &[f32],
    buckets: &mut RoleBuckets,
    out: &mut EdgeList,
) {
    assert_eq!(
        roles.len(),
        groups * n,
        "same_role_edges: roles has {} values for [{groups}, {n}]",
        roles.len()
    );
    out.clear();
    reserve_dense(out, groups, n, n.saturating_sub(1));
    buckets.start.resize(k + 1, 0);
    buckets.fill.resize(k + 1, 0);
    buckets.members.resize(n, 0);
    for g in 0..groups {
        let (ro, al) = (&roles[g * n..(g + 1) * n], &alive[g * n..(g + 1) * n]);
        // Counting sort of the living agents by role.
        buckets.start.fill(0);
        for i in 0..n {
            if al[i] > 0.5 {
                buckets.start[ro[i] as usize + 1] += 1;
            }
        }
        for r in 0..k {
            buckets.start[r + 1] += buckets.start[r];
        }
        buckets.fill.copy_from_slice(&buckets.start);
        for i in 0..n {
            if al[i] > 0.5 {
                let r = ro[i] as usize;
                buckets.members[buckets.fill[r] as usize] = i as u32;
                buckets.fill[r] += 1;
            }
        }
        for i in 0..n {
            if al[i] > 0.5 {
                let r = ro[i] as usize;
                for &j in &buckets.members[buckets.start[r] as usize..buckets.start[r + 1] as usize]
                {
                    if j as usize != i {
                        out.push((g * n) as u32 + j);
                    }
                }
            }
            out.end_row();
        }
    }
}

/// SplitMix64 finaliser.
#[inline]
fn mix(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9e37_79b9_7f4a_7c15);
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

/// The salt of the keyed noise of update `update` under `seed`.
pub fn noise_salt(seed: u64, update: u64) -> u64 {
    mix(mix(seed ^ 0x4752_4443) ^ update.wrapping_mul(0x9e37_79b9_7f4a_7c15))
}

/// A standard Gumbel draw `−ln(−ln u)` from 24 random bits, `u = (bits + ½) / 2^24`
/// computed in `f64` so that `u < 1` strictly (in `f32` the top value rounds to 1 and the
/// draw to `+∞`).
pub fn gumbel_from_bits(bits: u64) -> f32 {
    let u = ((bits & 0xff_ffff) as f64 + 0.5) / (1u64 << 24) as f64;
    (-(-u.ln()).ln()) as f32
}

/// Keyed standard Gumbel noise `[rows, k]`: row `r` (agent `r mod n`) gets
/// `−ln(−ln u)` with `u` a counter-based hash of `(salt, agent, bits of obs row r, j)`.
/// The same stored observation always yields the same noise, so a re-evaluation reproduces
/// the rollout's role samples.
///
/// A row's hash is one serial chain of SplitMix64 steps (one per observation value), bound
/// by the multiplier's latency; four rows run their chains interleaved, which gives the same
/// values as one row after the other.
pub fn keyed_gumbel(
    salt: u64,
    obs: &[f32],
    obs_dim: usize,
    n: usize,
    k: usize,
    out: &mut Vec<f32>,
) {
    keyed_draws(salt, obs, obs_dim, n, k, |bits| gumbel_from_bits(bits >> 40), out);
}

/// A standard normal draw by Box–Muller from two 24-bit uniforms of one hash,
/// `√(−2 ln u₁) cos(2π u₂)` with `u = (bits + ½) / 2^24` (in `f64`, so `u₁ > 0`).
pub fn normal_from_bits(bits: u64) -> f32 {
    let unit = |b: u64| ((b & 0xff_ffff) as f64 + 0.5) / (1u64 << 24) as f64;
    let (u1, u2) = (unit(bits >> 40), unit(bits >> 16));
    ((-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()) as f32
}

/// Keyed standard normal noise `[rows, k]`, as [`keyed_gumbel`] with [`normal_from_bits`].
pub fn keyed_normal(
    salt: u64,
    obs: &[f32],
    obs_dim: usize,
    n: usize,
    k: usize,
    out: &mut Vec<f32>,
) {
    keyed_draws(salt, obs, obs_dim, n, k, normal_from_bits, out);
}

/// `[rows, k]` draws `draw(mix(h_r + j + 1))` from the row hashes `h_r`.
fn keyed_draws(
    salt: u64,
    obs: &[f32],
    obs_dim: usize,
    n: usize,
    k: usize,
    draw: impl Fn(u64) -> f32,
    out: &mut Vec<f32>,
) {
    let rows = obs.len() / obs_dim.max(1);
    out.clear();
    out.resize(rows * k, 0.0);
    let mut r = 0;
    while r < rows {
        let lanes = ROW_LANES.min(rows - r);
        let hashes = row_hashes(salt, obs, obs_dim, n, r, lanes);
        for (l, &h) in hashes[..lanes].iter().enumerate() {
            for (j, o) in out[(r + l) * k..(r + l + 1) * k].iter_mut().enumerate() {
                *o = draw(mix(h.wrapping_add(j as u64 + 1)));
            }
        }
        r += lanes;
    }
}

/// Rows whose hash chains [`keyed_gumbel`] runs side by side.
const ROW_LANES: usize = 4;

/// The hashes of rows `r0 .. r0 + lanes` (`lanes ≤ ROW_LANES`; the other entries are
/// unused): `h = mix(salt ^ agent · c)`, then `h = mix(h ^ bits(x))` for every value `x` of
/// the row in order.
#[inline]
fn row_hashes(
    salt: u64,
    obs: &[f32],
    obs_dim: usize,
    n: usize,
    r0: usize,
    lanes: usize,
) -> [u64; ROW_LANES] {
    let seed = |r: usize| mix(salt ^ ((r % n) as u64).wrapping_mul(0xd6e8_feb8_6659_fd93));
    let row = |r: usize| &obs[r * obs_dim..(r + 1) * obs_dim];
    let mut h = [0u64; ROW_LANES];
    if lanes == ROW_LANES {
        let [mut h0, mut h1, mut h2, mut h3] = std::array::from_fn(|l| seed(r0 + l));
        let (a, b, c, d) = (row(r0), row(r0 + 1), row(r0 + 2), row(r0 + 3));
        let bits = |x: &f32| u64::from(x.to_bits());
        for (((x0, x1), x2), x3) in a.iter().zip(b).zip(c).zip(d) {
            h0 = mix(h0 ^ bits(x0));
            h1 = mix(h1 ^ bits(x1));
            h2 = mix(h2 ^ bits(x2));
            h3 = mix(h3 ^ bits(x3));
        }
        h = [h0, h1, h2, h3];
    } else {
        for (l, hl) in h[..lanes].iter_mut().enumerate() {
            *hl = row(r0 + l).iter().fold(seed(r0 + l), |h, &x| mix(h ^ u64::from(x.to_bits())));
        }
    }
    h
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The definition, one row after the other.
    fn keyed_gumbel_row_by_row(salt: u64, obs: &[f32], o: usize, n: usize, k: usize) -> Vec<f32> {
        let mut out = Vec::new();
        for r in 0..obs.len() / o {
            let mut h = mix(salt ^ ((r % n) as u64).wrapping_mul(0xd6e8_feb8_6659_fd93));
            for &x in &obs[r * o..(r + 1) * o] {
                h = mix(h ^ u64::from(x.to_bits()));
            }
            out.extend((0..k).map(|j| gumbel_from_bits(mix(h.wrapping_add(j as u64 + 1)) >> 40)));
        }
        out
    }

    #[test]
    fn interleaved_rows_give_the_row_by_row_noise() {
        let mut out = Vec::new();
        for rows in [1, 3, 4, 5, 8, 11] {
            let o = 7;
            let obs: Vec<f32> = (0..rows * o).map(|i| (i as f32 * 0.37).sin()).collect();
            keyed_gumbel(99, &obs, o, 3, 5, &mut out);
            let want = keyed_gumbel_row_by_row(99, &obs, o, 3, 5);
            assert_eq!(out.len(), want.len());
            assert!(out.iter().zip(&want).all(|(a, b)| a.to_bits() == b.to_bits()), "rows {rows}");
        }
    }

    #[test]
    fn keyed_normal_noise_is_standard_normal_and_keyed() {
        let o = 3;
        let obs: Vec<f32> = (0..4000 * o).map(|i| (i as f32 * 0.113).sin()).collect();
        let mut z = Vec::new();
        keyed_normal(7, &obs, o, 5, 4, &mut z);
        assert_eq!(z.len(), 4000 * 4);
        let m = z.iter().map(|&v| f64::from(v)).sum::<f64>() / z.len() as f64;
        let v = z.iter().map(|&x| (f64::from(x) - m).powi(2)).sum::<f64>() / z.len() as f64;
        let tail = z.iter().filter(|x| x.abs() > 1.96).count() as f64 / z.len() as f64;
        // 16 000 draws: the mean within 4 standard errors, the variance and the 5 % tails close.
        assert!(m.abs() < 4.0 / (z.len() as f64).sqrt(), "mean {m}");
        assert!((v - 1.0).abs() < 0.05, "variance {v}");
        assert!((tail - 0.05).abs() < 0.01, "tails {tail}");
        assert!(z.iter().all(|x| x.is_finite()));
        let mut again = Vec::new();
        keyed_normal(7, &obs, o, 5, 4, &mut again);
        assert_eq!(z, again, "the same rows give the same noise");
        keyed_normal(8, &obs, o, 5, 4, &mut again);
        assert_ne!(z, again, "another salt gives other noise");
        // Extreme hashes stay finite.
        for bits in [0u64, u64::MAX] {
            assert!(normal_from_bits(bits).is_finite());
        }
    }

    #[test]
    fn neighbours_are_symmetric_exclude_self_and_the_dead() {
        // 3 agents: 0 sees 1 (one-sided), 2 is dead but "seen" by 0.
        let mut vis = vec![0.0; 9];
        vis[1] = 1.0; // 0 → 1
        vis[2] = 1.0; // 0 → 2
        vis[0] = 1.0; // self entry must be ignored
        let alive = [1.0, 1.0, 0.0];
        let mut el = EdgeList::new();
        neighbour_edges(1, 3, &vis, &alive, &mut el);
        assert_eq!(el.row(0), &[1]);
        assert_eq!(el.row(1), &[0], "j sees i makes i a neighbour of j too");
        assert!(el.row(2).is_empty());
    }

    #[test]
    fn same_role_edges_group_living_agents_of_equal_role() {
        let roles = [0, 1, 0, 0, 1, 2];
        let alive = [1.0, 1.0, 1.0, 0.0, 1.0, 1.0];
        let mut el = EdgeList::new();
        same_role_edges(1, 6, 3, &roles, &alive, &mut RoleBuckets::default(), &mut el);
        assert_eq!(el.row(0), &[2]);
        assert_eq!(el.row(1), &[4]);
        assert_eq!(el.row(2), &[0]);
        assert!(el.row(3).is_empty(), "dead agents receive nothing");
        assert!(el.row(5).is_empty(), "alone in its role");
        // A second team is offset by N.
        let mut el2 = EdgeList::new();
        same_role_edges(
            2,
            3,
            2,
            &[0, 0, 1, 1, 1, 0],
            &[1.0; 6],
            &mut RoleBuckets::default(),
            &mut el2,
        );
        assert_eq!(el2.row(3), &[4]);
        assert_eq!(el2.row(4), &[3]);
        assert!(el2.row(5).is_empty());
    }

    #[test]
    fn keyed_noise_is_reproducible_and_input_dependent() {
        let obs = [0.1f32, 0.2, 0.1, 0.2];
        let (mut a, mut b) = (Vec::new(), Vec::new());
        keyed_gumbel(7, &obs, 2, 2, 3, &mut a);
        keyed_gumbel(7, &obs, 2, 2, 3, &mut b);
        assert_eq!(a, b);
        assert_ne!(a[..3], a[3..], "equal observations of different agents get different noise");
        keyed_gumbel(noise_salt(7, 1), &obs, 2, 2, 3, &mut b);
        assert_ne!(a, b);
        assert!(a.iter().all(|x| x.is_finite()));
        // The extreme draws stay finite (the top one once rounded to u = 1 and gave +∞).
        let (lo, hi) = (gumbel_from_bits(0), gumbel_from_bits((1 << 24) - 1));
        assert!(lo.is_finite() && hi.is_finite() && lo < -2.0 && hi > 16.0, "{lo} {hi}");
    }
}
