//! LBF: level-based foraging (STUB — being implemented).

use crate::chance::StepChance;
use crate::env::{Dims, Env, StepStatus};
use crate::error::Result;
use crate::render::Frame;
use crate::rng::Rng;
use serde::{Deserialize, Serialize};

/// Parameters of one LBF variant.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LbfConfig {
    /// Field side S (the field is S×S).
    pub size: usize,
    /// Number of players N.
    pub players: usize,
    /// Number of foods to place.
    pub max_food: usize,
    /// View radius (2: a 5×5 window).
    #[serde(default = "default_sight")]
    pub sight: usize,
    /// Food level equals the sum of the three lowest player levels (cooperative tasks).
    #[serde(default)]
    pub force_coop: bool,
    /// Penalty for each member of a failed group load.
    #[serde(default)]
    pub penalty: f64,
    /// Episode length.
    #[serde(default = "default_max_steps")]
    pub max_episode_steps: u32,
}
fn default_sight() -> usize { 2 }
fn default_max_steps() -> u32 { 50 }

/// An instance.
#[derive(Debug, Clone)]
pub struct Lbf {
    cfg: LbfConfig,
}

impl Lbf {
    /// Build from a configuration.
    pub fn new(cfg: &LbfConfig) -> Result<Self> {
        Ok(Lbf { cfg: cfg.clone() })
    }
}

impl Env for Lbf {
    fn dims(&self) -> Dims {
        let side = 2 * self.cfg.sight + 1; Dims { n_agents: self.cfg.players, obs_dim: 3 * side * side, n_actions: 6, episode_limit: self.cfg.max_episode_steps }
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
