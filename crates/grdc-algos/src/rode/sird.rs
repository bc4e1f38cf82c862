//! SR-MARL's role discovery SIRD (Zeng, Peng and Li, AAAI 2023; spec `baselines.md` §3.6;
//! the original's `src/clusters/structural_entropy.py`, `graph/build_graph.py` and
//! `algorithm/high_dimensional_structural_entropy_algorithm.py`): communities of actions
//! by structural-entropy minimisation instead of k-means.
//!
//! ```text
//! (S1) s_ab = corr(z_a, z_b) (a ≠ b), s_aa = 0;   s ← s + mean(s) / (2A)          similarity
//! (S2) G_k: each action keeps its k + 1 largest entries (its own included), symmetrised;
//!      H¹(G) = −Σ_v (d_v / vol) log₂(d_v / vol);   G = G_k at the first local minimum of H¹
//!      over k (the densest graph if there is none)                          structuralisation
//! (S3) from singletons, merge the two connected communities whose merge lowers
//!      H²(G) = Σ_α [−(g_α / vol) log₂(V_α / vol) + Σ_{v ∈ α} −(d_v / vol) log₂(d_v / V_α)]
//!      most, while some merge lowers it                                      sparsification
//! (S4) z_α = Σ_{v ∈ α} w_v z_v,  w_v ∝ −d_v log₂(d_v / V_α) (z_v for a singleton)   optimisation
//! ```
//! `d_v` is a vertex's weighted degree, `vol = Σ_v d_v`, `V_α` a community's volume and
//! `g_α` the weight of its edges to the rest. Ties go to the first pair in index order, as in
//! the original. Edges of weight `≤ 0` (negative correlations) are left out: the original
//! would take the logarithm of a non-positive degree.

/// The communities of (S3) and their representations (S4).
#[derive(Debug, Clone, PartialEq)]
pub struct Communities {
    /// Community of every action, numbered in the order of their smallest member.
    pub labels: Vec<u32>,
    /// `[C, D]`: (S4).
    pub reprs: Vec<f32>,
    /// The `k` of the chosen graph (each action kept `k + 1` entries).
    pub k: usize,
}

impl Communities {
    /// Number of communities `C`.
    pub fn len(&self) -> usize {
        self.labels.iter().map(|&l| l as usize + 1).max().unwrap_or(0)
    }

    /// No community (no action).
    pub fn is_empty(&self) -> bool {
        self.labels.is_empty()
    }
}

/// (S1)–(S4) on the action representations `z [A, D]`.
pub fn sird(z: &[f32], a: usize) -> Communities {
    assert!(a >= 1 && z.len().is_multiple_of(a), "sird: {} values for {a} actions", z.len());
    let d = z.len() / a;
    let sim = similarity(z, a, d);
    let (k, graph) = choose_graph(&sim, a);
    let members = merge_communities(&graph, a);
    let mut labels = vec![0u32; a];
    for (c, m) in members.iter().enumerate() {
        for &v in m {
            labels[v] = c as u32;
        }
    }
    let deg = degrees(&graph, a);
    let mut reprs = Vec::with_capacity(members.len() * d);
    for m in &members {
        reprs.extend(aggregate(m, &deg, z, d));
    }
    Communities { labels, reprs, k }
}

/// (S1): Pearson correlations of the rows of `z [A, D]` (0 for a constant row), zero
/// diagonal, plus `mean / (2A)` everywhere.
pub fn similarity(z: &[f32], a: usize, d: usize) -> Vec<f64> {
    let rows: Vec<Vec<f64>> = (0..a)
        .map(|i| {
            let r = &z[i * d..(i + 1) * d];
            let mean = r.iter().map(|&x| f64::from(x)).sum::<f64>() / d as f64;
            r.iter().map(|&x| f64::from(x) - mean).collect()
        })
        .collect();
    let norm: Vec<f64> = rows.iter().map(|r| r.iter().map(|x| x * x).sum::<f64>().sqrt()).collect();
    let mut s = vec![0.0; a * a];
    for i in 0..a {
        for j in (0..a).filter(|&j| j != i) {
            let den = norm[i] * norm[j];
            if den > 0.0 {
                let dot: f64 = rows[i].iter().zip(&rows[j]).map(|(x, y)| x * y).sum();
                s[i * a + j] = dot / den;
            }
        }
    }
    let shift = s.iter().sum::<f64>() / (a * a) as f64 / (2 * a) as f64;
    s.iter_mut().for_each(|x| *x += shift);
    s
}

/// (S2): the kNN graph `[A, A]` (zero diagonal) at the first local minimum of its
/// one-dimensional structural entropy, and its `k`.
pub fn choose_graph(sim: &[f64], a: usize) -> (usize, Vec<f64>) {
    let graphs: Vec<Vec<f64>> = (0..a).map(|k| knn_graph(sim, a, k)).collect();
    let h: Vec<f64> = graphs.iter().map(|g| one_dimensional_entropy(g, a)).collect();
    let k = (1..a.saturating_sub(1)).find(|&i| h[i] < h[i - 1] && h[i] < h[i + 1]).unwrap_or(a - 1);
    (k, graphs[k].clone())
}

/// Each row keeps its entries at or above its `(k + 1)`-th largest; an edge exists where
/// either end kept it; non-positive weights and the diagonal are dropped.
pub fn knn_graph(sim: &[f64], a: usize, k: usize) -> Vec<f64> {
    let mut kept = vec![false; a * a];
    for i in 0..a {
        let row = &sim[i * a..(i + 1) * a];
        let mut sorted = row.to_vec();
        sorted.sort_by(|x, y| y.total_cmp(x));
        let threshold = sorted[k.min(a - 1)];
        for j in 0..a {
            kept[i * a + j] = row[j] >= threshold;
        }
    }
    let mut g = vec![0.0; a * a];
    for i in 0..a {
        for j in (0..a).filter(|&j| j != i) {
            let w = sim[i * a + j];
            if (kept[i * a + j] || kept[j * a + i]) && w > 0.0 {
                g[i * a + j] = w;
            }
        }
    }
    g
}

/// Weighted degrees of `graph [A, A]`.
pub fn degrees(graph: &[f64], a: usize) -> Vec<f64> {
    (0..a).map(|i| graph[i * a..(i + 1) * a].iter().sum()).collect()
}

/// `−p log₂ q` with the convention `0 · log 0 = 0`.
fn term(p: f64, q: f64) -> f64 {
    if p <= 0.0 || q <= 0.0 { 0.0 } else { -p * q.log2() }
}

/// `H¹` of (S2).
pub fn one_dimensional_entropy(graph: &[f64], a: usize) -> f64 {
    let d = degrees(graph, a);
    let vol: f64 = d.iter().sum();
    if vol <= 0.0 {
        return 0.0;
    }
    d.iter().map(|&dv| term(dv / vol, dv / vol)).sum()
}

/// A community's share of `H²`: its own term and its members'.
fn community_entropy(members: &[usize], cut: f64, deg: &[f64], vol: f64) -> f64 {
    let v: f64 = members.iter().map(|&m| deg[m]).sum();
    let own = term(cut / vol, v / vol);
    if members.len() == 1 {
        return own;
    }
    own + members.iter().map(|&m| term(deg[m] / vol, deg[m] / v)).sum::<f64>()
}

/// `H²` of a partition of `graph`.
pub fn two_dimensional_entropy(graph: &[f64], a: usize, parts: &[Vec<usize>]) -> f64 {
    let deg = degrees(graph, a);
    let vol: f64 = deg.iter().sum();
    if vol <= 0.0 {
        return 0.0;
    }
    parts.iter().map(|p| community_entropy(p, cut_of(graph, a, p), &deg, vol)).sum()
}

/// Weight of the edges from `members` to the other vertices.
fn cut_of(graph: &[f64], a: usize, members: &[usize]) -> f64 {
    let mut inside = vec![false; a];
    members.iter().for_each(|&m| inside[m] = true);
    members
        .iter()
        .map(|&m| (0..a).filter(|&j| !inside[j]).map(|j| graph[m * a + j]).sum::<f64>())
        .sum()
}

/// Weight of the edges between two communities.
fn between(graph: &[f64], a: usize, x: &[usize], y: &[usize]) -> f64 {
    x.iter().map(|&i| y.iter().map(|&j| graph[i * a + j]).sum::<f64>()).sum()
}

/// (S3): greedy merging from singletons; the communities in the order of their first
/// member, each ascending.
pub fn merge_communities(graph: &[f64], a: usize) -> Vec<Vec<usize>> {
    let deg = degrees(graph, a);
    let vol: f64 = deg.iter().sum();
    let mut slots: Vec<Option<(Vec<usize>, f64)>> =
        (0..a).map(|v| Some((vec![v], deg[v]))).collect();
    if vol > 0.0 {
        loop {
            let mut best: Option<(usize, usize, f64, f64)> = None;
            for (i, si) in slots.iter().enumerate() {
                let Some((mi, gi)) = si else { continue };
                for (j, sj) in slots.iter().enumerate().skip(i + 1) {
                    let Some((mj, gj)) = sj else { continue };
                    let w = between(graph, a, mi, mj);
                    if w == 0.0 {
                        continue;
                    }
                    let merged: Vec<usize> = mi.iter().chain(mj).copied().collect();
                    let g = gi + gj - 2.0 * w;
                    let before = community_entropy(mi, *gi, &deg, vol)
                        + community_entropy(mj, *gj, &deg, vol);
                    let delta = before - community_entropy(&merged, g, &deg, vol);
                    if delta > best.map_or(0.0, |b| b.2) {
                        best = Some((i, j, delta, g));
                    }
                }
            }
            let Some((i, j, _, g)) = best else { break };
            let (mj, _) = slots[j].take().expect("a live community");
            let (mi, gi) = slots[i].as_mut().expect("a live community");
            mi.extend(mj);
            mi.sort_unstable();
            *gi = g;
        }
    }
    slots.into_iter().flatten().map(|(m, _)| m).collect()
}

/// (S4): the weighted mean of the members' representations (uniform weights when every
/// member's term is 0).
fn aggregate(members: &[usize], deg: &[f64], z: &[f32], d: usize) -> Vec<f32> {
    if members.len() == 1 {
        let v = members[0];
        return z[v * d..(v + 1) * d].to_vec();
    }
    let volume: f64 = members.iter().map(|&m| deg[m]).sum();
    let mut w: Vec<f64> = members.iter().map(|&m| term(deg[m], deg[m] / volume)).collect();
    let total: f64 = w.iter().sum();
    if total > 0.0 {
        w.iter_mut().for_each(|x| *x /= total);
    } else {
        w.iter_mut().for_each(|x| *x = 1.0 / members.len() as f64);
    }
    let mut out = vec![0.0f64; d];
    for (&m, &wm) in members.iter().zip(&w) {
        for c in 0..d {
            out[c] += wm * f64::from(z[m * d + c]);
        }
    }
    out.into_iter().map(|x| x as f32).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Two triangles {0, 1, 2} and {3, 4, 5} joined by one light edge 2–3.
    fn two_triangles() -> Vec<f64> {
        let a = 6;
        let mut g = vec![0.0; a * a];
        let mut edge = |i: usize, j: usize, w: f64| {
            g[i * a + j] = w;
            g[j * a + i] = w;
        };
        for (i, j) in [(0, 1), (0, 2), (1, 2), (3, 4), (3, 5), (4, 5)] {
            edge(i, j, 1.0);
        }
        edge(2, 3, 0.1);
        g
    }

    #[test]
    fn entropies_match_hand_values() {
        // A single edge of weight 1: d = (1, 1), vol 2, H¹ = 2 · (−½ log₂ ½) = 1.
        let g = vec![0.0, 1.0, 1.0, 0.0];
        assert!((one_dimensional_entropy(&g, 2) - 1.0).abs() < 1e-12);
        // Both in one community: g = 0, V = vol, so H² = Σ −(1/2) log₂(1/2) = 1 as well; as
        // singletons H² = H¹.
        assert!((two_dimensional_entropy(&g, 2, &[vec![0, 1]]) - 1.0).abs() < 1e-12);
        assert!((two_dimensional_entropy(&g, 2, &[vec![0], vec![1]]) - 1.0).abs() < 1e-12);
        // The two triangles: the split lowers H² below both the singletons and the whole.
        let t = two_triangles();
        let split = two_dimensional_entropy(&t, 6, &[vec![0, 1, 2], vec![3, 4, 5]]);
        let single: Vec<Vec<usize>> = (0..6).map(|v| vec![v]).collect();
        assert!(split < two_dimensional_entropy(&t, 6, &single));
        assert!(split < two_dimensional_entropy(&t, 6, &[(0..6).collect()]));
    }

    #[test]
    fn greedy_merging_finds_the_two_triangles() {
        let t = two_triangles();
        assert_eq!(merge_communities(&t, 6), vec![vec![0, 1, 2], vec![3, 4, 5]]);
        // No edge: every action alone.
        assert_eq!(merge_communities(&[0.0; 9], 3), vec![vec![0], vec![1], vec![2]]);
    }

    #[test]
    fn knn_graphs_keep_the_largest_entries_and_symmetrise() {
        // Row 0 prefers 1, rows 1 and 2 prefer each other; k = 0 keeps one entry per row, and
        // an edge kept by either end is an edge.
        let s = [0.05, 0.9, 0.1, 0.9, 0.05, 0.95, 0.1, 0.95, 0.05];
        let g = knn_graph(&s, 3, 0);
        assert_eq!(g, vec![0.0, 0.9, 0.0, 0.9, 0.0, 0.95, 0.0, 0.95, 0.0]);
        // A row whose own entry is its largest keeps no edge at k = 0.
        let own = knn_graph(&[0.5, 0.1, 0.1, 0.5], 2, 0);
        assert_eq!(own, vec![0.0; 4]);
        let full = knn_graph(&s, 3, 2);
        assert_eq!(full[2], 0.1, "k = A − 1 keeps every positive entry");
        let neg = knn_graph(&[0.0, -0.5, -0.5, 0.0], 2, 1);
        assert_eq!(neg, vec![0.0; 4], "negative similarities are no edges");
    }

    #[test]
    fn similarity_is_the_shifted_correlation() {
        // Rows (1, 2, 3), (2, 4, 6), (3, 2, 1): correlations 1, −1, −1; mean of the 9
        // entries (zero diagonal) (2 − 2 − 2)/9 = −2/9, shift −2/9 / 6 = −1/27.
        let s = similarity(&[1.0, 2.0, 3.0, 2.0, 4.0, 6.0, 3.0, 2.0, 1.0], 3, 3);
        let shift = -1.0 / 27.0;
        let want = [0.0, 1.0, -1.0, 1.0, 0.0, -1.0, -1.0, -1.0, 0.0].map(|x: f64| x + shift);
        for (x, y) in s.iter().zip(want) {
            assert!((x - y).abs() < 1e-9, "{s:?}");
        }
    }

    #[test]
    fn sird_groups_actions_with_correlated_representations() {
        // Three actions along (1, 2, 3, 4), three along (4, 1, 3, 2), with small changes.
        let base = [[1.0, 2.0, 3.0, 4.0], [4.0, 1.0, 3.0, 2.0]];
        let mut z = Vec::new();
        for a in 0..6 {
            let b = base[a / 3];
            z.extend(b.iter().enumerate().map(|(c, &x)| x + 0.1 * ((a * 4 + c) as f32).sin()));
        }
        let c = sird(&z, 6);
        assert_eq!(c.len(), 2, "{c:?}");
        assert_eq!(c.labels, vec![0, 0, 0, 1, 1, 1]);
        assert_eq!(c.reprs.len(), 2 * 4);
        // Each representation is a convex combination of its members'.
        for (dim, &r) in c.reprs[..4].iter().enumerate() {
            let vals: Vec<f32> = (0..3).map(|a| z[a * 4 + dim]).collect();
            let (lo, hi) =
                vals.iter().fold((f32::MAX, f32::MIN), |(l, h), &v| (l.min(v), h.max(v)));
            assert!(r >= lo - 1e-6 && r <= hi + 1e-6, "dim {dim}: {r} outside [{lo}, {hi}]");
        }
    }
}
