//! MPE: cooperative navigation (STUB — being implemented).

use crate::chance::StepChance;
use crate::env::{Dims, Env, StepStatus};
use crate::error::Result;
use crate::render::Frame;
use crate::rng::Rng;
use serde::{Deserialize, Serialize};

/// Parameters of one MPE cooperative-navigation variant.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MpeConfig {
    /// Number of agents (and landmarks).
    #[serde(default = "default_agents")]
    pub n_agents: usize,
    /// Collision penalty per colliding agent (self included, as in the reference).
    pub collision_pen: f64,
    /// Weight of the local (collision) term; the global term gets 1 - local_ratio.
    #[serde(default = "default_local_ratio")]
    pub local_ratio: f64,
    /// Landmarks are drawn from U[-r, r]².
    #[serde(default = "default_landmark_range")]
    pub landmark_range: f64,
    /// Episode length (the MATE TimeLimit).
    #[serde(default = "default_max_steps")]
    pub max_steps: u32,
}
fn default_agents() -> usize { 3 }
fn default_local_ratio() -> f64 { 0.5 }
fn default_landmark_range() -> f64 { 2.0 }
fn default_max_steps() -> u32 { 25 }

/// An instance.
#[derive(Debug, Clone)]
pub struct Mpe {
    cfg: MpeConfig,
}

impl Mpe {
    /// Build from a configuration.
    pub fn new(cfg: &MpeConfig) -> Result<Self> {
        Ok(Mpe { cfg: cfg.clone() })
    }
}

impl Env for Mpe {
    fn dims(&self) -> Dims {
        let n = self.cfg.n_agents; Dims { n_agents: n, obs_dim: 4 + 2 * n + 2 * (n - 1), n_actions: 5, episode_limit: self.cfg.max_steps }
    }
    fn reset(&mut self, _rng: &mut Rng) {
        unimplemented!()
    }
    fn step(&mut self, _a: &[u32], _c: &mut dyn StepChance, _r: &mut [f64]) -> StepStatus {
        unimplemented!()
    }
    fn write_obs(&self, _out: &mut [f32]) {
        unimplemented!()
    }
    fn step_count(&self) -> u32 {
        unimplemented!()
    }
    fn state(&self) -> serde_json::Value {
        unimplemented!()
    }
    fn set_state(&mut self, _s: &serde_json::Value) -> Result<()> {
        unimplemented!()
    }
    fn render_rgb(&self) -> Frame {
        unimplemented!()
    }
    fn render_text(&self) -> String {
        unimplemented!()
    }
}
