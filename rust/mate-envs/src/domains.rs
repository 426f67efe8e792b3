//! Enum dispatch over the four domains (RWARE, LBF, BPUSH, MPE): [`EnvConfig`] names a domain
//! and its parameters, [`DomainEnv`] is one environment of any domain behind the [`Env`] trait.
//!
//! This is the one module that knows every domain; the trait it dispatches lives in
//! [`crate::env`], which names none (as tokenizers keeps its `Model` trait apart from the
//! `ModelWrapper` enum over the models).

use crate::bpush::{Bpush, BpushConfig};
use crate::chance::StepChance;
use crate::env::{Dims, Env, StepStatus};
use crate::error::Result;
use crate::lbf::{Lbf, LbfConfig};
use crate::mpe::{Mpe, MpeConfig};
use crate::render::Frame;
use crate::rng::Rng;
use crate::rware::{Rware, RwareConfig};
use serde::{Deserialize, Serialize};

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
