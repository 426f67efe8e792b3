//! The environment contract shared by the four domains: the [`Env`] trait and the types it
//! speaks in ([`Dims`], [`StepStatus`]). This module names no domain; the domains implement the
//! trait, and [`crate::domains`] dispatches over them, so the layers never circle.
//!
//! A domain env (RWARE, LBF, BPUSH, MPE) owns its rules, its state and its own step counter and
//! episode limit. It never owns randomness: `reset` receives the instance's [`Rng`] and `step`
//! receives a [`StepChance`], so that episodes are reproducible and in-step decisions scriptable.
//! Actions reach `step` already validated (`< n_actions`); validation lives in
//! [`crate::task_env::TaskEnv`].

use crate::chance::StepChance;
use crate::error::Result;
use crate::render::Frame;
use crate::rng::Rng;
use serde::{Deserialize, Serialize};

/// Sizes of an environment as the learner sees them.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Dims {
    /// Number of agents N.
    pub n_agents: usize,
    /// Observation length D per agent.
    pub obs_dim: usize,
    /// Number of discrete actions per agent.
    pub n_actions: usize,
    /// Maximum number of steps in an episode.
    pub episode_limit: u32,
}

/// How a step ended the episode, if it did.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct StepStatus {
    /// The episode reached a terminal state (LBF: all food gone; BPUSH: boulder at the goal).
    pub terminated: bool,
    /// The episode hit its time limit without terminating (all four envs).
    pub truncated: bool,
}

impl StepStatus {
    /// True if the episode is over for either reason.
    pub fn done(&self) -> bool {
        self.terminated || self.truncated
    }
}

/// The contract every domain implements.
pub trait Env {
    /// Sizes of observations and actions.
    fn dims(&self) -> Dims;
    /// Start a new episode, drawing the initial state from `rng`.
    fn reset(&mut self, rng: &mut Rng);
    /// Apply one joint action (each `< n_actions`), write per-agent rewards (float64, as the
    /// reference computes them) into `rewards` (len N) and report whether the episode ended.
    fn step(&mut self, actions: &[u32], chance: &mut dyn StepChance, rewards: &mut [f64]) -> StepStatus;
    /// Write the N observations, agent-major, into `out` (len N·D).
    fn write_obs(&self, out: &mut [f32]);
    /// Steps taken in the current episode.
    fn step_count(&self) -> u32;
    /// The full state as JSON, in the schema of `tests/golden/README.md` ("Schema").
    fn state(&self) -> serde_json::Value;
    /// Put the env into an explicit state (same schema; static fields may be omitted, and are
    /// checked against the configuration if present). On error the env is unchanged.
    fn set_state(&mut self, state: &serde_json::Value) -> Result<()>;
    /// An RGB picture of the current state.
    fn render_rgb(&self) -> Frame;
    /// A text picture of the current state.
    fn render_text(&self) -> String;
}
