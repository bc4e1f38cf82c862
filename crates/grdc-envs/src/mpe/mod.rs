//! The particle world (MPE2-exact physics, or the older semi-implicit order) and its two tasks.
//!
//! - [`spread`]: Cooperative Navigation, registered as `cn` (5 agents), `cn3`,
//!   `simple_spread` (MPE2 rules, `N = 3`) and `onpolicy_spread` (on-policy's variant of it).
//! - [`tag`]: Predator-Prey, registered as `pp` (6 predators, 2 heuristic prey), `pp3` and
//!   `simple_tag` (MPE2 rules, all 4 agents externally controlled).
//!
//! Every preset is a typed parameter struct; `rules = "mpe2"` or `"grdc"` selects the
//! observation, state and reward definitions (see `docs/envs/particle.md`).

// Index loops mirror the equations over entities and agents.
#![allow(clippy::needless_range_loop)]

pub mod assign;
pub mod spread;
pub mod tag;
pub mod world;

use serde::{Deserialize, Serialize};

use crate::error::EnvError;
use crate::registry::{EnvEntry, resolve_params};
use crate::vec_env::{VecEnv, VecEnvApi};

pub use spread::{Spread, SpreadParams, SpreadReward, SpreadState};
pub use tag::{PreyControl, Tag, TagParams, TagState};

/// Version of the particle tasks' dynamics ([`crate::registry::EnvEntry::version`]).
pub const VERSION: u32 = 1;

/// Which observation, state and reward definitions a particle task uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Rules {
    /// MPE2 (PettingZoo) definitions: full observability, MPE2 layouts and rewards.
    Mpe2,
    /// The GRDC variants: vision radius, zero-filled unseen slots with a visibility bit, team
    /// rewards of `../shared/DESIGN.md` §5, unmasked world as the critic's state.
    Grdc,
}

/// `Err(InvalidParams)` naming `key` unless `ok`.
pub(crate) fn check(env: &str, ok: bool, key: &str, what: &str) -> Result<(), EnvError> {
    if ok {
        Ok(())
    } else {
        Err(EnvError::InvalidParams { env: env.to_string(), message: format!("`{key}` {what}") })
    }
}

/// A parameter that only some rules or controls read (`applies`: the chosen ones do) must
/// keep its `default` under the others, where a value of its own would be ignored without a
/// word (`vision_radius` under `rules = "mpe2"`, whose agents see everything).
pub(crate) fn check_inert<T: PartialEq + std::fmt::Display>(
    env: &str,
    key: &str,
    (value, default): (T, T),
    applies: bool,
    when: &str,
) -> Result<(), EnvError> {
    let what =
        format!("= {value} has no effect here: it applies to {when} only (leave it at {default})");
    check(env, applies || value == default, key, &what)
}

/// The most agents, landmarks, prey or obstacles of one kind.
pub(crate) const MAX_ENTITIES: usize = 1 << 16;

/// The most `f32` values of one env's observations (`n_agents × obs_dim`) or of its state:
/// 2²⁶ (256 MiB), far above any sensible world. Observations grow with the square of the
/// entity counts, so counts inside [`MAX_ENTITIES`] can still ask for more than a machine
/// holds (65 536 agents: 51 GB per env), an abort on the allocation.
pub(crate) const MAX_OBSERVATION: usize = 1 << 26;

/// The observation and state sizes of one env are at most [`MAX_OBSERVATION`] values; the
/// error names `key` (the entity count that sets them) with its value and the sizes.
pub(crate) fn check_observation(
    env: &str,
    sizes: &[(&str, usize)],
    n_agents: usize,
    obs_dim: usize,
    state_dim: usize,
) -> Result<(), EnvError> {
    let obs = n_agents * obs_dim;
    if obs <= MAX_OBSERVATION && state_dim <= MAX_OBSERVATION {
        return Ok(());
    }
    let named: Vec<String> =
        sizes.iter().map(|(key, count)| format!("`{key}` = {count}")).collect();
    let message = format!(
        "{} give {n_agents} agents × {obs_dim} observation features = {obs} and a state of \
         {state_dim} values per env; at most {MAX_OBSERVATION} each",
        named.join(", ")
    );
    Err(EnvError::InvalidParams { env: env.to_string(), message })
}

/// The longest episode (steps are counted in `u32`; the limit keeps every episode ending).
pub(crate) const MAX_EPISODE_LIMIT: usize = 1 << 20;

/// The largest magnitude of a size, range, speed, weight or count the particle tasks take:
/// their `f32` observations and rewards stay finite far beyond any sensible world.
pub(crate) const MAX_MAGNITUDE: f64 = 1e6;

/// `key = v` lies in `(0, MAX_MAGNITUDE]` (`positive`) or `[0, MAX_MAGNITUDE]`; the error
/// names the value.
pub(crate) fn check_extent(env: &str, key: &str, v: f64, positive: bool) -> Result<(), EnvError> {
    let ok = if positive { v > 0.0 } else { v >= 0.0 } && v <= MAX_MAGNITUDE;
    let what = if positive { "positive" } else { "non-negative" };
    check(env, ok, key, &format!("= {} must be {what} and at most {MAX_MAGNITUDE:e}", show(v)))
}

/// `key = v` is finite with `|v| ≤ MAX_MAGNITUDE`; the error names the value.
pub(crate) fn check_weight(env: &str, key: &str, v: f64) -> Result<(), EnvError> {
    let ok = v.abs() <= MAX_MAGNITUDE;
    let what = format!("= {} must be finite and at most {MAX_MAGNITUDE:e} in magnitude", show(v));
    check(env, ok, key, &what)
}

/// `key = v` is a distance `≥ 0` (a vision radius: `inf` sees everything); the error names
/// the value.
pub(crate) fn check_radius(env: &str, key: &str, v: f64) -> Result<(), EnvError> {
    check(env, v >= 0.0, key, &format!("= {} must be non-negative", show(v)))
}

/// `key = v` is a fraction in `[0, 1]`; the error names the value.
pub(crate) fn check_fraction(env: &str, key: &str, v: f64) -> Result<(), EnvError> {
    check(env, (0.0..=1.0).contains(&v), key, &format!("= {} must lie in [0, 1]", show(v)))
}

/// `v` as a user would write it: `0.3`, `1e308`, `inf`.
fn show(v: f64) -> String {
    if v.is_finite() && v != 0.0 && !(1e-4..1e6).contains(&v.abs()) {
        format!("{v:e}")
    } else {
        v.to_string()
    }
}

/// `key = v` is a count in `1..=max`; the error names the value.
pub(crate) fn check_count(env: &str, key: &str, v: usize, max: usize) -> Result<(), EnvError> {
    check(env, (1..=max).contains(&v), key, &format!("= {v} must be in 1..={max}"))
}

/// Sequential writer of one observation row (`f64` values cast to `f32`).
pub(crate) struct Cursor<'a> {
    buf: &'a mut [f32],
    k: usize,
}

impl<'a> Cursor<'a> {
    #[inline]
    pub(crate) fn new(buf: &'a mut [f32]) -> Self {
        Self { buf, k: 0 }
    }

    #[inline]
    fn push(&mut self, x: f64) {
        self.buf[self.k] = x as f32;
        self.k += 1;
    }

    /// `(v₀, v₁)`.
    #[inline]
    pub(crate) fn pair(&mut self, v: [f64; 2]) {
        self.push(v[0]);
        self.push(v[1]);
    }

    /// `q − p`.
    #[inline]
    pub(crate) fn rel(&mut self, q: [f64; 2], p: [f64; 2]) {
        self.push(q[0] - p[0]);
        self.push(q[1] - p[1]);
    }

    /// `n` zeros.
    #[inline]
    pub(crate) fn zeros(&mut self, n: usize) {
        self.buf[self.k..self.k + n].fill(0.0);
        self.k += n;
    }

    /// Zeros up to the end of the row.
    #[inline]
    pub(crate) fn fill_rest(&mut self) {
        self.buf[self.k..].fill(0.0);
        self.k = self.buf.len();
    }

    /// `(q − p, 1)` when `‖q − p‖² ≤ r²`, else `(0, 0, 0)`; returns visibility.
    #[inline]
    pub(crate) fn seen_rel(&mut self, q: [f64; 2], p: [f64; 2], r2: f64) -> bool {
        let (dx, dy) = (q[0] - p[0], q[1] - p[1]);
        let seen = dx * dx + dy * dy <= r2;
        if seen {
            self.push(dx);
            self.push(dy);
            self.push(1.0);
        } else {
            self.zeros(3);
        }
        seen
    }

    /// `(q − p, v, 1)` when `‖q − p‖² ≤ r²`, else five zeros.
    #[inline]
    pub(crate) fn seen_rel_vel(&mut self, q: [f64; 2], v: [f64; 2], p: [f64; 2], r2: f64) {
        let (dx, dy) = (q[0] - p[0], q[1] - p[1]);
        if dx * dx + dy * dy <= r2 {
            self.push(dx);
            self.push(dy);
            self.push(v[0]);
            self.push(v[1]);
            self.push(1.0);
        } else {
            self.zeros(5);
        }
    }
}

/// Grain for [`crate::Env::parallel_grain`] from a rough per-step work estimate `w`
/// (output floats + contact pairs + heuristic samples): tasks of about 4096 units, at most 64
/// envs.
pub(crate) fn grain_for_work(w: usize) -> usize {
    (4096 / w.max(1)).clamp(1, 64)
}

fn build_spread(
    name: &str,
    preset: SpreadParams,
    over: &toml::Table,
    num_envs: usize,
    seed: u64,
    domain: u64,
) -> Result<Box<dyn VecEnvApi>, EnvError> {
    let params = resolve_params(name, &preset, over)?;
    check_num_envs(name, num_envs)?;
    Ok(Box::new(VecEnv::new(Spread::new(name, params)?, num_envs, seed, domain)))
}

fn build_tag(
    name: &str,
    preset: TagParams,
    over: &toml::Table,
    num_envs: usize,
    seed: u64,
    domain: u64,
) -> Result<Box<dyn VecEnvApi>, EnvError> {
    let params = resolve_params(name, &preset, over)?;
    check_num_envs(name, num_envs)?;
    Ok(Box::new(VecEnv::new(Tag::new(name, params)?, num_envs, seed, domain)))
}

fn check_num_envs(name: &str, num_envs: usize) -> Result<(), EnvError> {
    check(name, num_envs >= 1, "num_envs", "must be at least 1")
}

fn params_of<P: Serialize + serde::de::DeserializeOwned>(
    name: &str,
    preset: P,
    over: &toml::Table,
    validate: impl Fn(&P) -> Result<(), EnvError>,
) -> Result<toml::Table, EnvError> {
    let p = resolve_params(name, &preset, over)?;
    validate(&p)?;
    toml::Table::try_from(&p)
        .map_err(|e| EnvError::InvalidParams { env: name.to_string(), message: e.to_string() })
}

/// One registry entry: env `$name` built by `$build` from preset `$preset()` of task `$task`
/// (`EnvEntry` holds plain `fn` pointers, so each entry needs its own non-capturing closures).
macro_rules! mpe_entry {
    ($name:literal, $desc:literal, $build:ident, $preset:expr, $task:ident) => {
        EnvEntry {
            name: $name,
            family: "mpe",
            description: $desc,
            version: VERSION,
            build: |o, b, s, d| $build($name, $preset, o, b, s, d),
            params: |o| params_of($name, $preset, o, |p| $task::new($name, p.clone()).map(|_| ())),
        }
    };
}

/// The registered presets of this family.
pub fn entries() -> Vec<EnvEntry> {
    vec![
        mpe_entry!(
            "cn",
            "Cooperative Navigation, 5 agents / 5 landmarks, vision 0.3 (GRDC rules)",
            build_spread,
            SpreadParams::cn(),
            Spread
        ),
        mpe_entry!(
            "cn3",
            "Cooperative Navigation, 3 agents / 3 landmarks, vision 0.3 (GRDC rules)",
            build_spread,
            SpreadParams::cn3(),
            Spread
        ),
        mpe_entry!(
            "simple_spread",
            "MPE2 simple_spread_v3 (N = 3, local_ratio 0.5, full observability)",
            build_spread,
            SpreadParams::mpe2(),
            Spread
        ),
        mpe_entry!(
            "onpolicy_spread",
            "on-policy's simple_spread (N = 3, semi-implicit, shared sum with self-collisions)",
            build_spread,
            SpreadParams::onpolicy(),
            Spread
        ),
        mpe_entry!(
            "pp",
            "Predator-Prey, 6 predators vs 2 heuristic prey, 2 obstacles, vision 0.3 (GRDC rules)",
            build_tag,
            TagParams::pp(),
            Tag
        ),
        mpe_entry!(
            "pp3",
            "Predator-Prey, 3 predators vs 1 heuristic prey, 2 obstacles, vision 0.3 (GRDC rules)",
            build_tag,
            TagParams::pp3(),
            Tag
        ),
        mpe_entry!(
            "simple_tag",
            "MPE2 simple_tag_v3 (3 adversaries + 1 good agent, all externally controlled)",
            build_tag,
            TagParams::mpe2(),
            Tag
        ),
    ]
}
