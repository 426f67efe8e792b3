//! # mate-envs
//!
//! The four multi-agent environments of the MATE paper (RWARE, LBF, BPUSH and MPE cooperative
//! navigation), exactly as the paper's code ran them, plus the task registry (the single source
//! of truth for task ids), an episode driver with per-instance seeding and variant draws, a vector
//! env that writes into caller-owned buffers, and software rendering.
//!
//! Layers, bottom to top: [`rng`] and [`chance`] (randomness and its test seam) → the
//! [`env::Env`] trait (it names no domain) → the domain modules ([`rware`], [`lbf`], [`bpush`],
//! [`mpe`]) that implement it → [`domains`] (enum dispatch over them) → [`registry`]
//! (tasks = named lists of variants) → [`task_env`] (one instance: validation, variants, episode
//! stats) → [`vector`] (E instances stepped in one call).

pub mod bpush;
pub mod chance;
pub mod domains;
pub mod env;
pub mod error;
mod grid;
pub mod lbf;
pub mod mpe;
pub mod registry;
pub mod render;
pub mod rng;
pub mod rware;
pub mod task_env;
pub mod vector;

pub use chance::{ScriptedChance, StepChance};
pub use domains::{DomainEnv, EnvConfig};
pub use env::{Dims, Env, StepStatus};
pub use error::{EnvError, Result};
pub use registry::{Registry, TaskSpec};
pub use render::Frame;
pub use rng::Rng;
pub use task_env::TaskEnv;
pub use vector::{AutoReset, VecEnv};
