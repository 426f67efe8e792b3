//! # mate-runtime
//!
//! Runs exported MATE teams outside Python. A *bundle* (written by `mate export`, contract in
//! `models/README.md`) holds one ONNX policy per agent, one task encoder per agent (Ind/Mix-MATE)
//! or a joint encoder (Cen-MATE), the Mix-MATE mixer, a manifest with the sizes, and the models'
//! SHA-256s (`SHA256SUMS`; inside the manifest in legacy version-1 bundles).
//!
//! This crate knows nothing of environments: it takes observations as `&[f32]` and returns
//! actions and embeddings. Two [`Backend`]s run the models: ONNX Runtime (the default; cargo
//! feature `ort`, on by default; this is the only crate that uses `ort`, which loads ONNX Runtime
//! at run time from `ORT_DYLIB_PATH` or the project's `.venv`, the `onnxruntime` wheel), and a
//! native interpreter of the operators `mate export` writes, which needs no library and is
//! several times faster at small batches ([`Team::load_with`]). Built with
//! `--no-default-features`, the crate is native-only and links no `ort` at all.
//!
//! Modules, bottom to top (each uses only those before it): `contract` (`models/contract.json`:
//! tensors per role, format constants) → `manifest` (the manifest's types and validation) →
//! `onnx` (decoding model files) → `check` (the checks every model passes, for both backends) →
//! `bundle` (the folder: reads, size caps, hashes, `SHA256SUMS`) → `native` / `onnxruntime` (the
//! backends) → `model` (one model behind either) → `team` (the acting loop).
//!
//! ```no_run
//! use mate_runtime::{ActionSelection, Bundle, Team};
//! # fn main() -> mate_runtime::Result<()> {
//! let bundle = Bundle::open("models/lbf-8x8-2p-2f-mix-mate")?; // manifest + hashes checked
//! let m = bundle.manifest().clone();
//! let mut team = Team::load(&bundle, 1, ActionSelection::Greedy)?; // models checked
//! let obs = vec![0.0f32; m.n_agents * m.obs_dim]; // (envs, agents, obs_dim) from your env
//! let mut actions = vec![0i64; m.n_agents];
//! team.act(&obs, &mut actions)?;
//! // ... step the environment with `actions`, get rewards and done ...
//! let (rewards, done) = (vec![0.0f32; m.n_agents], [false]);
//! team.observe(&obs, &actions, &rewards, &done)?; // encoders consume the transition
//! # Ok(())
//! # }
//! ```
//!
//! ## A closed loop with `mate-envs`
//!
//! The crate takes no environment, but the project's `mate-envs` gives the bundle's task. The
//! loop `mate-rt eval` runs, in full (with argument parsing and printing) in
//! `examples/closed_loop.rs` (`cargo run -p mate-runtime --example closed_loop -- BUNDLE
//! EPISODES [--native]`, run by `make test-rust`); the [`Team`] carries each agent's policy and
//! encoder states between calls and zeroes them where an episode ends:
//!
//! ```no_run
//! use mate_envs::{vector::StepBuffers, AutoReset, Registry, VecEnv};
//! use mate_runtime::{ActionSelection, Backend, Bundle, Team};
//! # fn main() -> Result<(), Box<dyn std::error::Error>> {
//! let bundle = Bundle::open("models/lbf-8x8-2p-2f-mix-mate")?;
//! let task = Registry::builtin().get(&bundle.manifest().task)?;
//! let (e, d) = (8, task.dims); // 8 environments, one batch
//! let mut team = Team::load_with(&bundle, e, ActionSelection::Greedy, Backend::Native)?;
//! let mut env = VecEnv::new(task.clone(), e, 0, AutoReset::SameStep)?;
//! let mut obs = vec![0f32; e * d.n_agents * d.obs_dim];
//! let (mut next_obs, mut final_obs) = (obs.clone(), obs.clone());
//! let (mut actions, mut rewards) = (vec![0i64; e * d.n_agents], vec![0f32; e * d.n_agents]);
//! let (mut term, mut trunc) = (vec![false; e], vec![false; e]);
//! env.reset(Some(0), &mut obs)?;
//! for _ in 0..d.episode_limit {
//!     team.act(&obs, &mut actions)?;
//!     let out = StepBuffers { obs: &mut next_obs, rewards: &mut rewards, terminated: &mut term, truncated: &mut trunc, final_obs: &mut final_obs };
//!     env.step(&actions, out)?; // an env that ends resets in the same step
//!     let done: Vec<bool> = term.iter().zip(&trunc).map(|(t, u)| t | u).collect();
//!     team.observe(&obs, &actions, &rewards, &done)?;
//!     std::mem::swap(&mut obs, &mut next_obs);
//! }
//! // every env has finished its first episode (what `mate-rt eval` averages); some a second
//! for ep in env.pop_episodes() {
//!     println!("env {}: return {}", ep.env, ep.agent_returns.iter().sum::<f64>());
//! }
//! # Ok(())
//! # }
//! ```

mod bundle;
mod check;
mod contract;
mod error;
mod manifest;
mod model;
mod native;
mod onnx;
#[cfg(feature = "ort")]
mod onnxruntime;
mod team;

pub use bundle::{sha256_file, Bundle, MAX_MANIFEST_BYTES, MAX_MODEL_BYTES};
pub use contract::{contract, keys as metadata_keys, Contract, Opsets, RoleTensors, ShapeDim, TensorTemplate, CONTRACT_JSON};
pub use error::{Result, RuntimeError};
pub use manifest::{describe, Dim, EmbeddingAfterDone, EncoderState, Manifest, ModelEntry, Role, Semantics, TensorSpec, Variant, MAX_SIZE};
pub use model::Backend;
pub use native::{kernels_name as native_kernels, KERNELS_ENV as NATIVE_KERNELS_ENV};
pub use onnx::ModelInfo;
#[cfg(feature = "ort")]
pub use onnxruntime::library::{find_library, loaded_library, ORT_DYLIB_ENV};
pub use team::{ActionSelection, Agent, Team, MAX_BATCH};
