//! Typed errors for everything a user can get wrong: tasks, task files, layouts, actions, states.
//!
//! Library code never panics on user input; it returns one of these. The PyO3 layer maps each
//! variant to a Python exception class (see `rust/mate-py/src/errors.rs`).

use thiserror::Error;

/// Every error the environments crate can return.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum EnvError {
    /// A task id that is neither built in nor registered from a task file.
    #[error("unknown task id {id:?}; valid task ids are: {}", valid.join(", "))]
    UnknownTask {
        /// The id that was asked for.
        id: String,
        /// Every registered id, sorted.
        valid: Vec<String>,
    },
    /// An action index outside `0..n_actions`.
    #[error("invalid action {action} for agent {agent}{in_env}: valid actions are 0..={max}", max = n_actions.saturating_sub(1), in_env = env.map(|e| format!(" of env {e}")).unwrap_or_default())]
    InvalidAction {
        /// Env index within a vector env (None for a single env).
        env: Option<usize>,
        /// Agent index (and env index for vector envs, folded in by the caller).
        agent: usize,
        /// The offending value.
        action: i64,
        /// Number of actions of this agent.
        n_actions: usize,
    },
    /// The actions array has the wrong number of entries.
    #[error("wrong number of actions: expected {expected} (one per agent{per_env}), got {got}", per_env = if *envs > 1 { format!(" for each of {envs} envs") } else { String::new() })]
    ActionShape {
        /// Expected count.
        expected: usize,
        /// Received count.
        got: usize,
        /// Number of envs (1 for a single env).
        envs: usize,
    },
    /// A buffer handed to a vector-env call has the wrong size.
    #[error("buffer {name:?} has {got} elements, expected {expected}")]
    BufferShape {
        /// Which buffer.
        name: &'static str,
        /// Expected element count.
        expected: usize,
        /// Received element count.
        got: usize,
    },
    /// A malformed RWARE layout string; `line` and `column` are 1-based.
    #[error("layout error at line {line}, column {column}: {message}")]
    Layout {
        /// 1-based line.
        line: usize,
        /// 1-based column.
        column: usize,
        /// What is wrong and what is allowed.
        message: String,
    },
    /// A malformed task file or task definition.
    #[error("task definition error{}: {message}", location.as_ref().map(|l| format!(" in {l}")).unwrap_or_default())]
    TaskFile {
        /// File, task id or field the problem is in.
        location: Option<String>,
        /// What is wrong and what is allowed.
        message: String,
    },
    /// An invalid parameter in an environment configuration.
    #[error("invalid {env} configuration: {message}")]
    Config {
        /// Environment family.
        env: &'static str,
        /// What is wrong and what is allowed.
        message: String,
    },
    /// A state (JSON) that cannot be loaded into the environment.
    #[error("invalid {env} state: {message}")]
    State {
        /// Environment family.
        env: &'static str,
        /// What is wrong.
        message: String,
    },
    /// `step` called before the first `reset`, after the episode ended, or after `close`.
    #[error("{0}")]
    Lifecycle(String),
    /// Writing an output file (for example a GIF) failed.
    #[error("i/o error on {path}: {message}")]
    Io {
        /// The file.
        path: String,
        /// The OS message.
        message: String,
    },
}

impl EnvError {
    /// Shorthand for a configuration error.
    pub fn config(env: &'static str, message: impl Into<String>) -> Self {
        EnvError::Config { env, message: message.into() }
    }
    /// Shorthand for a state error.
    pub fn state(env: &'static str, message: impl Into<String>) -> Self {
        EnvError::State { env, message: message.into() }
    }
}

/// Result alias used throughout the crate.
pub type Result<T, E = EnvError> = std::result::Result<T, E>;
