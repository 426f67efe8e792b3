//! RWARE: the multi-robot warehouse (STUB — being implemented).

use crate::chance::StepChance;
use crate::env::{Dims, Env, StepStatus};
use crate::error::Result;
use crate::render::Frame;
use crate::rng::Rng;
use serde::{Deserialize, Serialize};

/// Where an RWARE layout comes from.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RwareLayout {
    /// The generated layout of the reference (`_make_layout_from_params`).
    Generated {
        /// Shelf rows (tiny 1, small 2, medium 2, large 3).
        shelf_rows: usize,
        /// Shelf columns, odd (3 for tiny/small, 5 for medium/large).
        shelf_columns: usize,
        /// Shelves per column block.
        column_height: usize,
    },
    /// A layout string: `x` shelf, `.` corridor, `g` goal; one line per row.
    Text(String),
}

/// Parameters of one RWARE variant.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct RwareConfig {
    /// The warehouse layout.
    pub layout: RwareLayout,
    /// Number of agents.
    pub n_agents: usize,
    /// Egocentric view radius (2 in the paper: a 5×5 view).
    #[serde(default = "default_sensor_range")]
    pub sensor_range: usize,
    /// Length of the request queue (the paper uses N).
    #[serde(default)]
    pub request_queue_size: Option<usize>,
    /// Episode length.
    #[serde(default = "default_max_steps")]
    pub max_steps: u32,
}

fn default_sensor_range() -> usize {
    2
}
fn default_max_steps() -> u32 {
    500
}

/// A warehouse instance.
#[derive(Debug, Clone)]
pub struct Rware {
    cfg: RwareConfig,
}

impl Rware {
    /// Build a warehouse from its configuration.
    pub fn new(cfg: &RwareConfig) -> Result<Self> {
        Ok(Rware { cfg: cfg.clone() })
    }
}

impl Env for Rware {
    fn dims(&self) -> Dims {
        let side = 2 * self.cfg.sensor_range + 1;
        Dims { n_agents: self.cfg.n_agents, obs_dim: 5 * side * side + 6, n_actions: 5, episode_limit: self.cfg.max_steps }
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
