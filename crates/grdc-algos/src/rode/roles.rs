//! RODE's role discovery (plain code outside the tape, run once): the k-means over the
//! action representations, the rules that turn clusters into role action spaces, and the
//! role representations (the original's `update_role_action_spaces` in
//! `src/controllers/rode_controller.py`).
//!
//! ```text
//! (R1) {C_1 … C_k} = k-means({z_a}, k = min(n_role_clusters, A))      k-means++, 10 starts
//! (R2) spaces S_ρ from the clusters by the rules ([`ActionRules`])
//! (R3) z_ρ = (1 / |S_ρ|) Σ_{a ∈ S_ρ} z_a                               the role representation
//! ```

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::config::{ActionRules, Clustering};
use super::sird::sird;

/// Independent k-means++ starts; the one of lowest inertia is kept (scikit-learn's default).
const N_INIT: usize = 10;
/// Lloyd iterations per start at most (scikit-learn's default).
const MAX_ITER: usize = 300;
/// Roles before the spaces are formed (the original's `n_roles = 3`).
pub const INITIAL_ROLES: usize = 3;

/// The roles in force: their action spaces and the representations the policy dots with.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RoleSet {
    /// Whether (R1)–(R3) have run.
    pub formed: bool,
    /// `[R][A]`: whether action `a` belongs to role `ρ`'s space.
    pub spaces: Vec<Vec<bool>>,
    /// `z_a [A, D]`: the frozen action representations (all ones before formation).
    pub action_latent: Vec<f32>,
    /// `z_ρ [R, D]`, (R3) (all ones before formation).
    pub role_latent: Vec<f32>,
}

impl RoleSet {
    /// The roles before formation: three roles over every action, every representation
    /// all ones (so every action and every role has the same logit).
    pub fn initial(n_actions: usize, dim: usize) -> Self {
        Self {
            formed: false,
            spaces: vec![vec![true; n_actions]; INITIAL_ROLES],
            action_latent: vec![1.0; n_actions * dim],
            role_latent: vec![1.0; INITIAL_ROLES * dim],
        }
    }

    /// (R1)–(R3) from the action representations `z [A, D]`: k-means clusters drawn with
    /// `rng` (or SIRD's communities and representations), spaces by `rules`.
    pub fn form(
        z: &[f32],
        n_actions: usize,
        n_clusters: usize,
        (clustering, rules): (Clustering, ActionRules),
        rng: &mut ChaCha8Rng,
    ) -> Self {
        let dim = z.len() / n_actions;
        let (spaces, role_latent) = match clustering {
            Clustering::Kmeans => {
                let k = n_clusters.min(n_actions);
                let labels = kmeans(z, n_actions, k, rng);
                let (spaces, _) = role_spaces(&labels, k, rules);
                let latent = role_latents(&spaces, z, dim);
                (spaces, latent)
            }
            Clustering::Sird => {
                let c = sird(z, n_actions);
                let (spaces, sources) = role_spaces(&c.labels, c.len(), rules);
                let mean = role_latents(&[vec![true; n_actions]], z, dim);
                let latent = sources
                    .iter()
                    .flat_map(|s| match s {
                        Some(k) => c.reprs[k * dim..(k + 1) * dim].to_vec(),
                        None => mean.clone(),
                    })
                    .collect();
                (spaces, latent)
            }
        };
        Self { formed: true, spaces, action_latent: z.to_vec(), role_latent }
    }

    /// Number of roles `R`.
    pub fn n_roles(&self) -> usize {
        self.spaces.len()
    }

    /// Check the sizes against `A`, `D` and the actor's role heads (after a checkpoint load).
    pub fn check(&self, n_actions: usize, dim: usize, max_roles: usize) -> Result<(), String> {
        let r = self.n_roles();
        if r == 0 || r > max_roles {
            return Err(format!("rode state: {r} roles, the actor has 1 to {max_roles}"));
        }
        if let Some(s) = self.spaces.iter().find(|s| s.len() != n_actions) {
            return Err(format!("rode state: a space of {} actions for {n_actions}", s.len()));
        }
        if self.action_latent.len() != n_actions * dim || self.role_latent.len() != r * dim {
            return Err(format!(
                "rode state: representations of {} and {} values for [{n_actions}, {dim}] and \
                 [{r}, {dim}]",
                self.action_latent.len(),
                self.role_latent.len()
            ));
        }
        Ok(())
    }
}

/// (R1): the cluster of each of the `n` points `z [n, D]` among `k` clusters — the best
/// of 10 k-means++ starts followed by Lloyd's iterations (a cluster that empties keeps
/// its centre).
pub fn kmeans(z: &[f32], n: usize, k: usize, rng: &mut ChaCha8Rng) -> Vec<u32> {
    assert!(k >= 1 && k <= n, "kmeans: {k} clusters for {n} points");
    let d = z.len() / n;
    let pts: Vec<f64> = z.iter().map(|&v| f64::from(v)).collect();
    let mut best: Option<(f64, Vec<u32>)> = None;
    for _ in 0..N_INIT {
        let mut centres = plus_plus(&pts, n, d, k, rng);
        let mut labels = vec![u32::MAX; n];
        for _ in 0..MAX_ITER {
            if !assign(&pts, &centres, d, &mut labels) {
                break;
            }
            update_centres(&pts, &labels, d, &mut centres);
        }
        let inertia = (0..n).map(|i| dist2(&pts, i, &centres, labels[i] as usize, d)).sum();
        if best.as_ref().is_none_or(|(b, _)| inertia < *b) {
            best = Some((inertia, labels));
        }
    }
    best.expect("at least one start").1
}

/// `‖p_i − c_j‖²`.
fn dist2(pts: &[f64], i: usize, centres: &[f64], j: usize, d: usize) -> f64 {
    let p = &pts[i * d..(i + 1) * d];
    let c = &centres[j * d..(j + 1) * d];
    p.iter().zip(c).map(|(a, b)| (a - b) * (a - b)).sum()
}

/// k-means++ seeding: the first centre uniformly, each next one with probability
/// proportional to the squared distance to the nearest centre so far.
fn plus_plus(pts: &[f64], n: usize, d: usize, k: usize, rng: &mut ChaCha8Rng) -> Vec<f64> {
    let mut centres = Vec::with_capacity(k * d);
    let first = rng.random_range(0..n);
    centres.extend_from_slice(&pts[first * d..(first + 1) * d]);
    let mut near: Vec<f64> = (0..n).map(|i| dist2(pts, i, &centres, 0, d)).collect();
    for j in 1..k {
        let total: f64 = near.iter().sum();
        let pick = if total > 0.0 {
            let mut u = rng.random::<f64>() * total;
            let mut pick = n - 1;
            for (i, &w) in near.iter().enumerate() {
                if u < w {
                    pick = i;
                    break;
                }
                u -= w;
            }
            pick
        } else {
            rng.random_range(0..n)
        };
        centres.extend_from_slice(&pts[pick * d..(pick + 1) * d]);
        for (i, m) in near.iter_mut().enumerate() {
            *m = m.min(dist2(pts, i, &centres, j, d));
        }
    }
    centres
}

/// Each point to its nearest centre (the first on ties); whether any label changed.
fn assign(pts: &[f64], centres: &[f64], d: usize, labels: &mut [u32]) -> bool {
    let k = centres.len() / d;
    let mut changed = false;
    for (i, l) in labels.iter_mut().enumerate() {
        let mut best = 0;
        let mut best_d = f64::INFINITY;
        for j in 0..k {
            let dj = dist2(pts, i, centres, j, d);
            if dj < best_d {
                best = j;
                best_d = dj;
            }
        }
        if *l != best as u32 {
            *l = best as u32;
            changed = true;
        }
    }
    changed
}

/// Each centre to the mean of its points (unchanged when it has none).
fn update_centres(pts: &[f64], labels: &[u32], d: usize, centres: &mut [f64]) {
    let k = centres.len() / d;
    let mut sum = vec![0.0; k * d];
    let mut count = vec![0usize; k];
    for (i, &l) in labels.iter().enumerate() {
        let l = l as usize;
        count[l] += 1;
        for c in 0..d {
            sum[l * d + c] += pts[i * d + c];
        }
    }
    for j in (0..k).filter(|&j| count[j] > 0) {
        for c in 0..d {
            centres[j * d + c] = sum[j * d + c] / count[j] as f64;
        }
    }
}

/// (R2): the role action spaces of the cluster `labels` (one per action) of `k` clusters,
/// and the cluster each space comes from (`None`: every action, when no cluster qualifies).
pub fn role_spaces(
    labels: &[u32],
    k: usize,
    rules: ActionRules,
) -> (Vec<Vec<bool>>, Vec<Option<usize>>) {
    let a = labels.len();
    let clusters: Vec<Vec<bool>> =
        (0..k).map(|c| labels.iter().map(|&l| l as usize == c).collect()).collect();
    let (mut spaces, mut sources): (Vec<Vec<bool>>, Vec<Option<usize>>) = clusters
        .iter()
        .enumerate()
        .filter_map(|(c, s)| match rules {
            ActionRules::Smac | ActionRules::Auto => smac_space(s).map(|s| (s, Some(c))),
            ActionRules::None => s.iter().any(|&x| x).then(|| (s.clone(), Some(c))),
        })
        .unzip();
    if spaces.is_empty() {
        // No cluster qualified: the roles before formation (every action).
        spaces.push(vec![true; a]);
        sources.push(None);
    }
    if spaces.len() < INITIAL_ROLES {
        // The original appends spaces 0 and 1 (here cyclically, so that one space works).
        for i in [0, 1 % spaces.len()] {
            spaces.push(spaces[i].clone());
            sources.push(sources[i]);
        }
    }
    (spaces, sources)
}

/// The SMAC rule for one cluster: with exactly two members besides no-op (0) and stop (1)
/// the cluster as it is, with three or more those members plus no-op, stop and the moves
/// (0–5), otherwise none; the no-op is added to every space.
fn smac_space(cluster: &[bool]) -> Option<Vec<bool>> {
    let others = cluster.iter().skip(2).filter(|&&x| x).count();
    let mut space = match others {
        2 => cluster.to_vec(),
        n if n >= 3 => {
            let mut s = cluster.to_vec();
            s[..6].fill(true);
            s
        }
        _ => return None,
    };
    space[0] = true;
    Some(space)
}

/// (R3): the mean representation of each space's actions, `[R, D]`.
pub fn role_latents(spaces: &[Vec<bool>], z: &[f32], d: usize) -> Vec<f32> {
    let mut out = vec![0.0f32; spaces.len() * d];
    for (r, space) in spaces.iter().enumerate() {
        let members: Vec<usize> = (0..space.len()).filter(|&a| space[a]).collect();
        let inv = 1.0 / members.len().max(1) as f32;
        for &a in &members {
            for c in 0..d {
                out[r * d + c] += z[a * d + c] * inv;
            }
        }
    }
    out
}

/// The stream of the k-means starts of a run with `seed` (fixed per run, so that a
/// resumed run forms the same roles).
pub fn kmeans_rng(seed: u64) -> ChaCha8Rng {
    ChaCha8Rng::seed_from_u64(seed ^ 0x524f_4445_6b6d)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn spaces_of(s: &[Vec<bool>]) -> Vec<Vec<usize>> {
        s.iter().map(|v| (0..v.len()).filter(|&a| v[a]).collect()).collect()
    }

    #[test]
    fn kmeans_separates_well_apart_groups_and_is_deterministic() {
        // Three groups on a line in 2-D: {0, 1}, {2, 3, 4}, {5}.
        let z = [0.0, 0.0, 0.1, 0.0, 5.0, 5.0, 5.1, 5.0, 5.0, 5.1, -9.0, 3.0];
        let l = kmeans(&z, 6, 3, &mut kmeans_rng(1));
        assert_eq!(l[0], l[1]);
        assert!(l[2] == l[3] && l[3] == l[4]);
        assert!(l[0] != l[2] && l[2] != l[5] && l[0] != l[5], "{l:?}");
        assert_eq!(l, kmeans(&z, 6, 3, &mut kmeans_rng(1)));
        // As many clusters as points: every point alone.
        let mut all = kmeans(&z, 6, 6, &mut kmeans_rng(2));
        all.sort_unstable();
        assert_eq!(all, vec![0, 1, 2, 3, 4, 5]);
        // Identical points: one cluster takes them all.
        let same = kmeans(&[1.0; 8], 4, 2, &mut kmeans_rng(3));
        assert!(same.iter().all(|&x| x == same[0]));
    }

    #[test]
    fn smac_rules_keep_pairs_widen_larger_clusters_and_drop_singletons() {
        // 11 actions: 0 no-op, 1 stop, 2–5 moves, 6–10 attacks.
        // Clusters: {0, 1, 2} (one move: dropped), {3, 4} (a pair: kept, plus the no-op),
        // {5, 6, 7} (three: plus 0–5), {8} (dropped), {9, 10} (a pair).
        let labels = [0, 0, 0, 1, 1, 2, 2, 2, 3, 4, 4];
        let (s, src) = role_spaces(&labels, 5, ActionRules::Smac);
        assert_eq!(
            spaces_of(&s),
            vec![vec![0, 3, 4], vec![0, 1, 2, 3, 4, 5, 6, 7], vec![0, 9, 10]]
        );
        assert_eq!(src, vec![Some(1), Some(2), Some(4)]);
        // Two qualifying spaces become four (the first two repeated).
        let labels = [0, 0, 0, 0, 0, 0, 0, 0, 0, 1, 1];
        let (s, src) = role_spaces(&labels, 2, ActionRules::Smac);
        assert_eq!(
            spaces_of(&s),
            vec![
                vec![0, 1, 2, 3, 4, 5, 6, 7, 8],
                vec![0, 9, 10],
                vec![0, 1, 2, 3, 4, 5, 6, 7, 8],
                vec![0, 9, 10]
            ]
        );
        assert_eq!(src, vec![Some(0), Some(1), Some(0), Some(1)]);
        // None qualifying: three roles over every action.
        let (s, src) = role_spaces(&[0, 0, 0, 1, 2, 3, 4], 5, ActionRules::Smac);
        assert_eq!(s, vec![vec![true; 7]; 3]);
        assert_eq!(src, vec![None; 3]);
    }

    #[test]
    fn plain_rules_keep_every_non_empty_cluster() {
        let (s, _) = role_spaces(&[0, 1, 2, 3, 4], 5, ActionRules::None);
        assert_eq!(spaces_of(&s), vec![vec![0], vec![1], vec![2], vec![3], vec![4]]);
        let (s, _) = role_spaces(&[0, 0, 0, 0, 0], 2, ActionRules::None);
        assert_eq!(spaces_of(&s).len(), 3, "one cluster padded to three roles");
        assert!(s.iter().all(|v| v.iter().all(|&x| x)));
    }

    #[test]
    fn role_latents_are_the_means_of_their_actions() {
        let z = [1.0, 0.0, 3.0, 2.0, -1.0, 4.0];
        let spaces = vec![vec![true, true, false], vec![false, false, true]];
        assert_eq!(role_latents(&spaces, &z, 2), vec![2.0, 1.0, -1.0, 4.0]);
    }

    #[test]
    fn formation_and_its_checks() {
        let z: Vec<f32> = (0..11 * 3).map(|i| ((i * 7) % 11) as f32).collect();
        let rules = (Clustering::Kmeans, ActionRules::Smac);
        let set = RoleSet::form(&z, 11, 5, rules, &mut kmeans_rng(0));
        assert!(set.formed && set.n_roles() >= 3 && set.n_roles() <= 5);
        assert!(set.spaces.iter().all(|s| s[0]), "every space has the no-op");
        assert!(set.check(11, 3, 5).is_ok());
        assert!(set.check(11, 4, 5).is_err());
        assert!(set.check(12, 3, 5).is_err());
        let init = RoleSet::initial(11, 3);
        assert_eq!((init.formed, init.n_roles()), (false, 3));
        assert!(init.check(11, 3, 5).is_ok());
        assert!(init.check(11, 3, 2).is_err());
    }

    #[test]
    fn a_point_equally_near_two_centres_joins_the_first() {
        // 0 lies at distance 1 from the centres 1 and −1: it joins centre 0; 3 joins centre 2.
        let mut labels = vec![u32::MAX; 2];
        assert!(assign(&[0.0, 3.0], &[1.0, -1.0, 3.0], 1, &mut labels));
        assert_eq!(labels, [0, 2]);
        assert!(!assign(&[0.0, 3.0], &[1.0, -1.0, 3.0], 1, &mut labels), "nothing changes");
    }

    #[test]
    fn kmeans_keeps_the_start_of_least_inertia() {
        // The corners of a 10 × 9 rectangle, k = 2. A start whose second seed lies above the
        // first (probability 81 / 362 per start) ends in the stable top/bottom split, inertia
        // 4 · 5² = 100; the others end in the left/right split, 4 · 4.5² = 81, the one kept.
        let z = [0.0, 0.0, 0.0, 9.0, 10.0, 0.0, 10.0, 9.0];
        for seed in 0..4 {
            let l = kmeans(&z, 4, 2, &mut kmeans_rng(seed));
            assert!(l[0] == l[1] && l[2] == l[3] && l[0] != l[2], "seed {seed}: {l:?}");
        }
    }
}
