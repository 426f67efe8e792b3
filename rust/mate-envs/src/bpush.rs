//! BPUSH: boulder push (STUB — being implemented).

use crate::chance::StepChance;
use crate::env::{Dims, Env, StepStatus};
use crate::error::Result;
use crate::render::Frame;
use crate::rng::Rng;
use serde::{Deserialize, Serialize};

/// Parameters of one BPUSH variant.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BpushConfig {
    /// Grid side S (square grid).
    pub size: usize,
    /// Number of agents (also the boulder length).
    #[serde(default = "default_agents")]
    pub n_agents: usize,
    /// View radius (4: 9×9 windows).
    #[serde(default = "default_sensor")]
    pub sensor_range: usize,
    /// Penalty for walking into the boulder.
    #[serde(default)]
    pub penalty: f32,
    /// Reward to every agent per push.
    #[serde(default = "default_incentive")]
    pub incentive: f32,
    /// Fixed push direction (0 N, 1 S, 2 W, 3 E); random per episode if absent.
    #[serde(default)]
    pub push_direction: Option<u8>,
    /// Episode length (the MATE TimeLimit).
    #[serde(default = "default_max_steps")]
    pub max_steps: u32,
}
fn default_agents() -> usize { 2 }
fn default_sensor() -> usize { 4 }
fn default_incentive() -> f32 { 0.1 }
fn default_max_steps() -> u32 { 50 }

/// An instance.
#[derive(Debug, Clone)]
pub struct Bpush {
    cfg: BpushConfig,
}

impl Bpush {
    /// Build from a configuration.
    pub fn new(cfg: &BpushConfig) -> Result<Self> {
        Ok(Bpush { cfg: cfg.clone() })
    }
}

impl Env for Bpush {
    fn dims(&self) -> Dims {
        let side = 2 * self.cfg.sensor_range + 1; Dims { n_agents: self.cfg.n_agents, obs_dim: 4 + 2 * side * side, n_actions: 4, episode_limit: self.cfg.max_steps }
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
