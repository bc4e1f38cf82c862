//! The error type of the environment crate.

use thiserror::Error;

/// Everything that can go wrong when building or stepping an environment.
///
/// Every variant names the environment and the offending value so that a message alone is
/// enough to find the mistake.
#[derive(Debug, Error)]
pub enum EnvError {
    /// The registry has no environment of this name.
    #[error("unknown environment `{name}`{hint}; registered environments: {known}")]
    UnknownEnv {
        /// The name that was asked for.
        name: String,
        /// ` (did you mean `x`?)` for a near miss ([`crate::suggest::hint`]), else empty.
        hint: String,
        /// Comma-separated list of registered names.
        known: String,
    },
    /// A parameter override did not parse (misspelt key, wrong type, impossible value).
    #[error("invalid parameters for environment `{env}`: {message}")]
    InvalidParams {
        /// Environment name.
        env: String,
        /// What is wrong, naming the key.
        message: String,
    },
    /// The action buffer has the wrong length.
    #[error(
        "environment `{env}`: expected {expected} actions ([B={num_envs}, N={n_agents}]), got {got}"
    )]
    ActionShape {
        /// Environment name.
        env: String,
        /// Expected number of actions.
        expected: usize,
        /// Number of actions given.
        got: usize,
        /// Number of parallel envs.
        num_envs: usize,
        /// Agents per env.
        n_agents: usize,
    },
    /// An action index is outside `0..n_actions`.
    #[error(
        "environment `{env}`: action {action} of agent {agent} in env {env_index} is out of range 0..{n_actions}"
    )]
    ActionOutOfRange {
        /// Environment name.
        env: String,
        /// Index of the env inside the vector.
        env_index: usize,
        /// Agent index.
        agent: usize,
        /// The offending action.
        action: u32,
        /// Number of actions.
        n_actions: usize,
    },
    /// An action is in range but masked out by the availability mask.
    #[error(
        "environment `{env}`: action {action} of agent {agent} in env {env_index} is not available (avail mask is 0)"
    )]
    ActionUnavailable {
        /// Environment name.
        env: String,
        /// Index of the env inside the vector.
        env_index: usize,
        /// Agent index.
        agent: usize,
        /// The offending action.
        action: u32,
    },
    /// A snapshot could not be written or read back.
    #[error("environment `{env}`: snapshot error: {message}")]
    Snapshot {
        /// Environment name.
        env: String,
        /// What went wrong.
        message: String,
    },
}
