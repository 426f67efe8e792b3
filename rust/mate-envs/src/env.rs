//! The environment contract shared by the four domains, and enum dispatch over them.
//!
//! A domain env (RWARE, LBF, BPUSH, MPE) owns its rules, its state and its own step counter and
//! episode limit. It never owns randomness: `reset` receives the instance's [`Rng`] and `step`
//! receives a [`StepChance`], so that episodes are reproducible and in-step decisions scriptable.
//! Actions reach `step` already validated (`< n_actions`); validation lives in
//! [`crate::task_env::TaskEnv`].

use crate::bpush::{Bpush, BpushConfig};
use crate::chance::StepChance;
use crate::error::Result;
use crate::lbf::{Lbf, LbfConfig};
use crate::mpe::{Mpe, MpeConfig};
use crate::render::Frame;
use crate::rng::Rng;
use crate::rware::{Rware, RwareConfig};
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

/// The configuration of one environment variant: which domain, with which parameters.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "env", rename_all = "lowercase")]
pub enum EnvConfig {
    /// Multi-robot warehouse.
    Rware(RwareConfig),
    /// Level-based foraging.
    Lbf(LbfConfig),
    /// Boulder push.
    Bpush(BpushConfig),
    /// MPE cooperative navigation.
    Mpe(MpeConfig),
}

impl EnvConfig {
    /// Build the environment this configuration describes.
    pub fn build(&self) -> Result<DomainEnv> {
        Ok(match self {
            EnvConfig::Rware(c) => DomainEnv::Rware(Box::new(Rware::new(c)?)),
            EnvConfig::Lbf(c) => DomainEnv::Lbf(Lbf::new(c)?),
            EnvConfig::Bpush(c) => DomainEnv::Bpush(Bpush::new(c)?),
            EnvConfig::Mpe(c) => DomainEnv::Mpe(Mpe::new(c)?),
        })
    }
    /// The domain's short name.
    pub fn family(&self) -> &'static str {
        match self {
            EnvConfig::Rware(_) => "rware",
            EnvConfig::Lbf(_) => "lbf",
            EnvConfig::Bpush(_) => "bpush",
            EnvConfig::Mpe(_) => "mpe",
        }
    }
}

/// One environment of any domain (enum dispatch keeps the hot loop free of virtual calls).
#[derive(Debug, Clone)]
pub enum DomainEnv {
    /// Multi-robot warehouse.
    Rware(Box<Rware>),
    /// Level-based foraging.
    Lbf(Lbf),
    /// Boulder push.
    Bpush(Bpush),
    /// MPE cooperative navigation.
    Mpe(Mpe),
}

macro_rules! dispatch {
    ($self:ident, $e:ident => $body:expr) => {
        match $self {
            DomainEnv::Rware($e) => $body,
            DomainEnv::Lbf($e) => $body,
            DomainEnv::Bpush($e) => $body,
            DomainEnv::Mpe($e) => $body,
        }
    };
}

impl Env for DomainEnv {
    fn dims(&self) -> Dims {
        dispatch!(self, e => e.dims())
    }
    fn reset(&mut self, rng: &mut Rng) {
        dispatch!(self, e => e.reset(rng))
    }
    #[inline]
    fn step(&mut self, actions: &[u32], chance: &mut dyn StepChance, rewards: &mut [f64]) -> StepStatus {
        dispatch!(self, e => e.step(actions, chance, rewards))
    }
    #[inline]
    fn write_obs(&self, out: &mut [f32]) {
        dispatch!(self, e => e.write_obs(out))
    }
    fn step_count(&self) -> u32 {
        dispatch!(self, e => e.step_count())
    }
    fn state(&self) -> serde_json::Value {
        dispatch!(self, e => e.state())
    }
    fn set_state(&mut self, state: &serde_json::Value) -> Result<()> {
        dispatch!(self, e => e.set_state(state))
    }
    fn render_rgb(&self) -> Frame {
        dispatch!(self, e => e.render_rgb())
    }
    fn render_text(&self) -> String {
        dispatch!(self, e => e.render_text())
    }
}
