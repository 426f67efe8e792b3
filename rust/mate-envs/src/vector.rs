//! The vector env: E instances of one task stepped in one call, writing into caller-owned
//! buffers (observations (E, N, D) f32, rewards (E, N) f32, terminated / truncated (E,)).
//!
//! # Autoreset
//! [`AutoReset::SameStep`] (the default, and what the trainer uses): when env `e`'s episode ends
//! in a step, `e` is reset inside that same step. `obs[e]` then holds the **first observation of
//! the next episode**, `final_obs[e]` the **last observation of the episode that ended** (needed
//! to bootstrap truncated episodes), and the flags say how it ended. `final_obs` rows of envs
//! that did not end are left untouched. The finished episode's per-agent returns, length and
//! variant are queued in [`VecEnv::pop_episodes`].
//!
//! [`AutoReset::Disabled`]: ended envs stay ended; stepping them is an error until
//! [`VecEnv::reset_env`] or [`VecEnv::reset`] is called.

use crate::env::Dims;
use crate::error::{EnvError, Result};
use crate::registry::TaskSpec;
use crate::rng::Rng;
use crate::task_env::{Phase, TaskEnv};
use serde_json::{json, Value};
use std::sync::Arc;

/// What happens to an env whose episode ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum AutoReset {
    /// Reset inside the step that ended it (final observation kept in `final_obs`).
    SameStep,
    /// Leave it ended; the caller resets it.
    Disabled,
}

/// A finished episode.
#[derive(Debug, Clone, PartialEq)]
pub struct EpisodeRecord {
    /// Which env of the vector.
    pub env: usize,
    /// Per-agent undiscounted returns.
    pub agent_returns: Vec<f64>,
    /// Steps.
    pub length: u32,
    /// Variant index of the episode.
    pub variant: usize,
    /// True if it ended in a terminal state, false if truncated.
    pub terminated: bool,
}

/// Output buffers of one vector step, all owned by the caller.
#[derive(Debug)]
pub struct StepBuffers<'a> {
    /// (E, N, D) observations after the step.
    pub obs: &'a mut [f32],
    /// (E, N) rewards.
    pub rewards: &'a mut [f32],
    /// (E,) terminal flags.
    pub terminated: &'a mut [bool],
    /// (E,) time-limit flags.
    pub truncated: &'a mut [bool],
    /// (E, N, D) final observations of the episodes that ended (SameStep mode).
    pub final_obs: &'a mut [f32],
}

/// E instances of one task.
#[derive(Debug, Clone)]
pub struct VecEnv {
    envs: Vec<TaskEnv>,
    dims: Dims,
    autoreset: AutoReset,
    finished: Vec<EpisodeRecord>,
}

/// The most instances one vector env may hold. Beyond this the per-instance state (one prebuilt
/// domain env per variant) and the caller's buffers run into gigabytes; asking for more is almost
/// always a typo (`10**7`), so it is refused with a clear error before anything is allocated.
pub const MAX_NUM_ENVS: usize = 1 << 16;

/// The most observation values (E·N·D) one vector env may write per step: 2^28 f32 = 1 GiB per
/// buffer (`obs` and `final_obs` each).
pub const MAX_OBS_VALUES: usize = 1 << 28;

fn check_len(name: &'static str, expected: usize, got: usize) -> Result<()> {
    if expected != got {
        return Err(EnvError::BufferShape { name, expected, got });
    }
    Ok(())
}

impl VecEnv {
    /// `num_envs` instances of `task`; instance `i` uses stream `i` of `seed`.
    pub fn new(task: Arc<TaskSpec>, num_envs: usize, seed: u64, autoreset: AutoReset) -> Result<Self> {
        if num_envs == 0 {
            return Err(EnvError::config(task.family, "num_envs must be at least 1"));
        }
        let dims = task.dims;
        if num_envs > MAX_NUM_ENVS {
            return Err(EnvError::config(
                task.family,
                format!("num_envs {num_envs} exceeds the limit of {MAX_NUM_ENVS} instances per vector env; use fewer envs (or several vector envs)"),
            ));
        }
        let values = num_envs.saturating_mul(dims.n_agents).saturating_mul(dims.obs_dim);
        if values > MAX_OBS_VALUES {
            return Err(EnvError::config(
                task.family,
                format!(
                    "num_envs {num_envs} x {} agents x {} observation values = {values} exceeds the limit of {MAX_OBS_VALUES} values per buffer; use fewer envs",
                    dims.n_agents, dims.obs_dim
                ),
            ));
        }
        // The task's variant envs are built once and shared by the instances.
        let first = TaskEnv::new(task, Rng::for_stream(seed, 0))?;
        let mut envs = Vec::with_capacity(num_envs);
        for i in 1..num_envs {
            envs.push(first.sibling(Rng::for_stream(seed, i as u64)));
        }
        envs.insert(0, first);
        Ok(VecEnv { envs, dims, autoreset, finished: Vec::new() })
    }

    /// Number of instances E.
    pub fn num_envs(&self) -> usize {
        self.envs.len()
    }
    /// Sizes of the task.
    pub fn dims(&self) -> Dims {
        self.dims
    }
    /// The autoreset mode.
    pub fn autoreset(&self) -> AutoReset {
        self.autoreset
    }
    /// The instances (read-only).
    pub fn envs(&self) -> &[TaskEnv] {
        &self.envs
    }
    /// Variant index of each instance's current episode.
    pub fn variants(&self) -> Vec<usize> {
        self.envs.iter().map(TaskEnv::variant).collect()
    }
    /// Take the episodes finished since the last call.
    pub fn pop_episodes(&mut self) -> Vec<EpisodeRecord> {
        std::mem::take(&mut self.finished)
    }

    fn row(&self) -> usize {
        self.dims.n_agents * self.dims.obs_dim
    }

    /// Reset every instance and write observations. With a seed, instance `i` starts over from
    /// stream `i` of `seed` as a fresh instance would ([`TaskEnv::reset_seeded`]).
    pub fn reset(&mut self, seed: Option<u64>, obs: &mut [f32]) -> Result<()> {
        check_len("obs", self.envs.len() * self.row(), obs.len())?;
        if self.envs.iter().any(|e| e.phase() == Phase::Closed) {
            return Err(EnvError::Lifecycle("the vector env is closed; create a new one".into()));
        }
        let row = self.row();
        for (i, (env, o)) in self.envs.iter_mut().zip(obs.chunks_exact_mut(row)).enumerate() {
            match seed {
                Some(s) => env.reset_seeded(Rng::for_stream(s, i as u64))?,
                None => env.reset()?,
            }
            env.write_obs(o)?;
        }
        self.finished.clear();
        Ok(())
    }

    /// Write every instance's current observations into `obs` (E, N, D) without stepping.
    pub fn write_obs(&self, obs: &mut [f32]) -> Result<()> {
        check_len("obs", self.envs.len() * self.row(), obs.len())?;
        for (env, o) in self.envs.iter().zip(obs.chunks_exact_mut(self.row())) {
            env.write_obs(o)?;
        }
        Ok(())
    }

    /// Reset one instance and write its observation row `(N, D)` into `obs_row`.
    pub fn reset_env(&mut self, index: usize, obs_row: &mut [f32]) -> Result<()> {
        let n = self.envs.len();
        let env = self.envs.get_mut(index).ok_or_else(|| EnvError::Lifecycle(format!("env index {index} out of range 0..{n}")))?;
        env.reset()?;
        env.write_obs(obs_row)
    }

    /// Pin (or release with `None`) the variant of every instance's following episodes.
    pub fn set_fixed_variant(&mut self, variant: Option<usize>) -> Result<()> {
        for e in &mut self.envs {
            e.set_fixed_variant(variant)?;
        }
        Ok(())
    }

    /// Step all instances with `actions` (E·N values, env-major). Everything is validated first:
    /// on error no instance has moved.
    pub fn step(&mut self, actions: &[i64], out: StepBuffers<'_>) -> Result<()> {
        let (e_n, row) = (self.envs.len(), self.row());
        let n = self.dims.n_agents;
        if actions.len() != e_n * n {
            return Err(EnvError::ActionShape { expected: n, got: actions.len(), envs: e_n });
        }
        check_len("obs", e_n * row, out.obs.len())?;
        check_len("final_obs", e_n * row, out.final_obs.len())?;
        check_len("rewards", e_n * n, out.rewards.len())?;
        check_len("terminated", e_n, out.terminated.len())?;
        check_len("truncated", e_n, out.truncated.len())?;
        for (i, env) in self.envs.iter().enumerate() {
            match env.phase() {
                Phase::Running => {}
                Phase::New => return Err(EnvError::Lifecycle(format!("env {i} was never reset; call reset() first"))),
                Phase::Done => {
                    return Err(EnvError::Lifecycle(format!("env {i}'s episode has ended (autoreset is disabled); reset it first")))
                }
                Phase::Closed => return Err(EnvError::Lifecycle("the vector env is closed; create a new one".into())),
            }
            env.validate_actions(&actions[i * n..(i + 1) * n]).map_err(|e| match e {
                EnvError::InvalidAction { agent, action, n_actions, .. } => {
                    EnvError::InvalidAction { env: Some(i), agent, action, n_actions }
                }
                other => other,
            })?;
        }
        for (i, env) in self.envs.iter_mut().enumerate() {
            let (status, rewards) = env.step_own_rng(&actions[i * n..(i + 1) * n]);
            for (d, &r) in out.rewards[i * n..(i + 1) * n].iter_mut().zip(rewards) {
                *d = r as f32;
            }
            out.terminated[i] = status.terminated;
            out.truncated[i] = status.truncated;
            let obs_row = &mut out.obs[i * row..(i + 1) * row];
            if status.done() {
                self.finished.push(EpisodeRecord {
                    env: i,
                    agent_returns: env.episode_returns().to_vec(),
                    length: env.episode_length(),
                    variant: env.variant(),
                    terminated: status.terminated,
                });
                if self.autoreset == AutoReset::SameStep {
                    env.write_obs(&mut out.final_obs[i * row..(i + 1) * row])?;
                    env.reset()?;
                }
            }
            env.write_obs(obs_row)?;
        }
        Ok(())
    }

    /// Close every instance.
    pub fn close(&mut self) {
        self.envs.iter_mut().for_each(TaskEnv::close);
    }

    /// Per-instance states (see [`TaskEnv::state`]).
    pub fn state(&self) -> Vec<Value> {
        self.envs.iter().map(TaskEnv::state).collect()
    }

    /// Restore per-instance states; all or nothing.
    pub fn set_state(&mut self, states: &[Value]) -> Result<()> {
        if states.len() != self.envs.len() {
            return Err(EnvError::state("vector env", format!("got {} states for {} envs", states.len(), self.envs.len())));
        }
        let mut next = self.envs.clone();
        for (e, s) in next.iter_mut().zip(states) {
            e.set_state(s)?;
        }
        self.envs = next;
        Ok(())
    }

    /// Everything needed to continue this vector env exactly, closed instances included: the
    /// autoreset mode, every instance's state ([`TaskEnv::state`]) and the finished episodes not
    /// yet popped. [`VecEnv::from_snapshot`] rebuilds it (copies, pickles).
    pub fn snapshot(&self) -> Value {
        let finished: Vec<Value> = self
            .finished
            .iter()
            .map(|r| {
                json!({"env": r.env, "agent_returns": r.agent_returns, "length": r.length, "variant": r.variant, "terminated": r.terminated})
            })
            .collect();
        json!({
            "autoreset": self.autoreset == AutoReset::SameStep,
            "envs": self.state(),
            "finished": finished,
        })
    }

    /// Rebuild a vector env of `task` from [`VecEnv::snapshot`] output.
    pub fn from_snapshot(task: Arc<TaskSpec>, snapshot: &Value) -> Result<Self> {
        let bad = |m: String| EnvError::state("vector env", m);
        let autoreset = match snapshot.get("autoreset").and_then(Value::as_bool) {
            Some(true) => AutoReset::SameStep,
            Some(false) => AutoReset::Disabled,
            None => return Err(bad("missing boolean field \"autoreset\"".into())),
        };
        let states = snapshot.get("envs").and_then(Value::as_array).ok_or_else(|| bad("missing list field \"envs\"".into()))?;
        // Same limits as `new`, checked before anything is built.
        let mut out = VecEnv::new(task.clone(), states.len().max(1), 0, autoreset)?;
        if states.is_empty() {
            return Err(bad("\"envs\" must hold at least one state".into()));
        }
        for (env, state) in out.envs.iter_mut().zip(states) {
            env.restore_snapshot(state)?;
        }
        let records = snapshot.get("finished").and_then(Value::as_array).ok_or_else(|| bad("missing list field \"finished\"".into()))?;
        let n = task.dims.n_agents;
        for r in records {
            let field = |k: &str| r.get(k).ok_or_else(|| bad(format!("finished episode without \"{k}\"")));
            let env = field("env")?
                .as_u64()
                .map(|e| e as usize)
                .filter(|&e| e < states.len())
                .ok_or_else(|| bad("bad finished \"env\"".into()))?;
            let agent_returns: Vec<f64> = field("agent_returns")?
                .as_array()
                .filter(|a| a.len() == n)
                .and_then(|a| a.iter().map(Value::as_f64).collect::<Option<Vec<f64>>>())
                .ok_or_else(|| bad(format!("finished \"agent_returns\" must be {n} numbers")))?;
            let limit = task.dims.episode_limit;
            let length = field("length")?
                .as_u64()
                .filter(|&l| (1..=u64::from(limit)).contains(&l))
                .ok_or_else(|| bad(format!("finished \"length\" must be an integer in 1..={limit} (the task's episode limit)")))?
                as u32;
            let variant = field("variant")?
                .as_u64()
                .map(|v| v as usize)
                .filter(|&v| v < task.variants.len())
                .ok_or_else(|| bad("bad finished \"variant\"".into()))?;
            let terminated = field("terminated")?.as_bool().ok_or_else(|| bad("bad finished \"terminated\"".into()))?;
            out.finished.push(EpisodeRecord { env, agent_returns, length, variant, terminated });
        }
        Ok(out)
    }
}
