//! One environment instance of a task: the piece that users and the vector env step.
//!
//! It owns the instance's generator, draws the variant of each episode, validates actions before
//! anything changes (so a bad call leaves the state intact), enforces the reset/step/close
//! lifecycle, and keeps per-agent episode returns and the episode length natively.

use crate::chance::StepChance;
use crate::domains::DomainEnv;
use crate::env::{Dims, Env, StepStatus};
use crate::error::{EnvError, Result};
use crate::registry::TaskSpec;
use crate::render::Frame;
use crate::rng::Rng;
use serde_json::{json, Value};
use std::sync::Arc;

/// Where an instance is in its life.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Phase {
    /// Built, never reset.
    New,
    /// In an episode.
    Running,
    /// The last step ended the episode; `reset` starts the next one.
    Done,
    /// Closed; every call fails.
    Closed,
}

impl Phase {
    fn name(self) -> &'static str {
        match self {
            Phase::New => "new",
            Phase::Running => "running",
            Phase::Done => "done",
            Phase::Closed => "closed",
        }
    }
    fn parse(s: &str) -> Option<Phase> {
        Some(match s {
            "new" => Phase::New,
            "running" => Phase::Running,
            "done" => Phase::Done,
            "closed" => Phase::Closed,
            _ => return None,
        })
    }
}

/// One instance of a task.
#[derive(Debug, Clone)]
pub struct TaskEnv {
    task: Arc<TaskSpec>,
    /// One prebuilt env per variant: switching variants at reset allocates nothing.
    envs: Vec<DomainEnv>,
    /// The variants' envs as built, before any episode: what a seeded reset starts from.
    /// Shared by the copies and siblings of an instance (they are never changed).
    pristine: Arc<Vec<DomainEnv>>,
    current: usize,
    fixed_variant: Option<usize>,
    rng: Rng,
    phase: Phase,
    episode_returns: Vec<f64>,
    episode_length: u32,
    rewards: Vec<f64>,
}

impl TaskEnv {
    /// A new instance whose randomness is fully determined by `rng`.
    pub fn new(task: Arc<TaskSpec>, rng: Rng) -> Result<Self> {
        let pristine = Arc::new(task.variants.iter().map(|v| v.config.build()).collect::<Result<Vec<_>>>()?);
        Ok(TaskEnv::from_pristine(task, pristine, rng))
    }

    /// A fresh instance of the same task with its own generator, sharing this one's built
    /// variant envs (the vector env's instances: building a task's envs once, not E times).
    pub fn sibling(&self, rng: Rng) -> Self {
        TaskEnv::from_pristine(self.task.clone(), self.pristine.clone(), rng)
    }

    fn from_pristine(task: Arc<TaskSpec>, pristine: Arc<Vec<DomainEnv>>, rng: Rng) -> Self {
        let n = task.dims.n_agents;
        TaskEnv {
            task,
            envs: pristine.as_ref().clone(),
            pristine,
            current: 0,
            fixed_variant: None,
            rng,
            phase: Phase::New,
            episode_returns: vec![0.0; n],
            episode_length: 0,
            rewards: vec![0.0; n],
        }
    }

    /// The task this instance runs.
    pub fn task(&self) -> &Arc<TaskSpec> {
        &self.task
    }
    /// Sizes of the task.
    pub fn dims(&self) -> Dims {
        self.task.dims
    }
    /// Variant index of the current episode.
    pub fn variant(&self) -> usize {
        self.current
    }
    /// Lifecycle phase.
    pub fn phase(&self) -> Phase {
        self.phase
    }
    /// Per-agent returns of the current (or just finished) episode.
    pub fn episode_returns(&self) -> &[f64] {
        &self.episode_returns
    }
    /// Steps of the current (or just finished) episode.
    pub fn episode_length(&self) -> u32 {
        self.episode_length
    }
    /// The domain env of the current variant (read-only).
    pub fn env(&self) -> &DomainEnv {
        &self.envs[self.current]
    }

    /// Pin every following episode to one variant (`None`: draw uniformly, the default).
    pub fn set_fixed_variant(&mut self, variant: Option<usize>) -> Result<()> {
        self.check_open()?;
        if let Some(v) = variant {
            if v >= self.envs.len() {
                return Err(EnvError::config(
                    self.task.family,
                    format!("variant {v} does not exist: task {:?} has variants 0..{}", self.task.id, self.envs.len() - 1),
                ));
            }
        }
        self.fixed_variant = variant;
        // Before the first reset the pinned variant is already the current one, so `variant()`
        // and the layout agree with what the first episode will use.
        if let (Some(v), Phase::New) = (variant, self.phase) {
            self.current = v;
        }
        Ok(())
    }

    /// Start a new episode from `rng` alone: the instance becomes what a fresh one built with
    /// `rng` (and the same pinned variant) is, then resets. Every variant's domain env goes back
    /// to its state as built, because a domain env may keep state across episodes (LBF players
    /// respawn away from their previous positions, as in the reference) and the variants not
    /// drawn lately keep theirs; a seeded episode must not depend on any of it.
    pub fn reset_seeded(&mut self, rng: Rng) -> Result<()> {
        self.check_open()?;
        self.envs.clone_from(&self.pristine);
        self.rng = rng;
        self.reset()
    }

    /// Start a new episode: draw its variant, then its initial state.
    pub fn reset(&mut self) -> Result<()> {
        self.check_open()?;
        self.current = match self.fixed_variant {
            Some(v) => v,
            None => self.rng.below(self.envs.len()),
        };
        self.envs[self.current].reset(&mut self.rng);
        self.episode_returns.iter_mut().for_each(|r| *r = 0.0);
        self.episode_length = 0;
        self.phase = Phase::Running;
        Ok(())
    }

    /// Check a joint action without changing anything.
    pub fn validate_actions(&self, actions: &[i64]) -> Result<()> {
        let d = self.task.dims;
        if actions.len() != d.n_agents {
            return Err(EnvError::ActionShape { expected: d.n_agents, got: actions.len(), envs: 1 });
        }
        for (agent, &a) in actions.iter().enumerate() {
            if a < 0 || a as usize >= d.n_actions {
                return Err(EnvError::InvalidAction { env: None, agent, action: a, n_actions: d.n_actions });
            }
        }
        Ok(())
    }

    fn check_open(&self) -> Result<()> {
        if self.phase == Phase::Closed {
            return Err(EnvError::Lifecycle("the environment is closed; create a new one".into()));
        }
        Ok(())
    }

    fn check_can_step(&self) -> Result<()> {
        match self.phase {
            Phase::Running => Ok(()),
            Phase::New => Err(EnvError::Lifecycle("step called before reset; call reset() first".into())),
            Phase::Done => Err(EnvError::Lifecycle("the episode has ended; call reset() before stepping again".into())),
            Phase::Closed => self.check_open(),
        }
    }

    /// Step with the instance's own generator deciding in-step randomness. Rewards are written
    /// as the reference computes them (f64). Nothing changes if the call fails.
    pub fn step(&mut self, actions: &[i64], rewards: &mut [f64]) -> Result<StepStatus> {
        self.check_can_step()?;
        self.validate_actions(actions)?;
        let mut rng = std::mem::replace(&mut self.rng, Rng::from_state([1, 2, 3, 4]));
        let status = self.step_unchecked(actions, &mut rng, rewards);
        self.rng = rng;
        Ok(status)
    }

    /// Step with an explicit source of in-step randomness (scripted replays).
    pub fn step_with_chance(&mut self, actions: &[i64], chance: &mut dyn StepChance, rewards: &mut [f64]) -> Result<StepStatus> {
        self.check_can_step()?;
        self.validate_actions(actions)?;
        Ok(self.step_unchecked(actions, chance, rewards))
    }

    /// The hot path: actions already validated and the instance running.
    pub(crate) fn step_unchecked(&mut self, actions: &[i64], chance: &mut dyn StepChance, rewards: &mut [f64]) -> StepStatus {
        let mut acts = [0u32; 32];
        let n = actions.len();
        let status = if n <= acts.len() {
            for (d, &a) in acts.iter_mut().zip(actions) {
                *d = a as u32;
            }
            self.envs[self.current].step(&acts[..n], chance, rewards)
        } else {
            let acts: Vec<u32> = actions.iter().map(|&a| a as u32).collect();
            self.envs[self.current].step(&acts, chance, rewards)
        };
        for (r, x) in self.episode_returns.iter_mut().zip(rewards.iter()) {
            *r += *x;
        }
        self.episode_length += 1;
        if status.done() {
            self.phase = Phase::Done;
        }
        status
    }

    /// Step using the generator, for the vector env (validation done by the caller).
    pub(crate) fn step_own_rng(&mut self, actions: &[i64]) -> (StepStatus, &[f64]) {
        let mut rewards = std::mem::take(&mut self.rewards);
        let mut rng = std::mem::replace(&mut self.rng, Rng::from_state([1, 2, 3, 4]));
        let status = self.step_unchecked(actions, &mut rng, &mut rewards);
        self.rng = rng;
        self.rewards = rewards;
        (status, &self.rewards)
    }

    /// Write the current observations (N·D values, agent-major).
    pub fn write_obs(&self, out: &mut [f32]) -> Result<()> {
        self.check_open()?;
        if self.phase == Phase::New {
            return Err(EnvError::Lifecycle("no observation before the first reset; call reset() first".into()));
        }
        let need = self.task.dims.n_agents * self.task.dims.obs_dim;
        if out.len() != need {
            return Err(EnvError::BufferShape { name: "obs", expected: need, got: out.len() });
        }
        self.envs[self.current].write_obs(out);
        Ok(())
    }

    /// Render the current state as RGB.
    pub fn render_rgb(&self) -> Result<Frame> {
        self.check_open()?;
        if self.phase == Phase::New {
            return Err(EnvError::Lifecycle("nothing to render before the first reset; call reset() first".into()));
        }
        Ok(self.envs[self.current].render_rgb())
    }

    /// Render the current state as text.
    pub fn render_text(&self) -> Result<String> {
        self.check_open()?;
        if self.phase == Phase::New {
            return Err(EnvError::Lifecycle("nothing to render before the first reset; call reset() first".into()));
        }
        Ok(self.envs[self.current].render_text())
    }

    /// Close the instance; every later call fails with a lifecycle error.
    pub fn close(&mut self) {
        self.phase = Phase::Closed;
    }

    /// Everything needed to continue this instance exactly: task id, variant, generator, phase,
    /// episode statistics and the domain env's state.
    pub fn state(&self) -> Value {
        let rng: Vec<String> = self.rng.state().iter().map(|w| format!("{w:016x}")).collect();
        json!({
            "task": self.task.id,
            "variant": self.current,
            "fixed_variant": self.fixed_variant,
            "rng": rng,
            "phase": self.phase.name(),
            "episode_returns": self.episode_returns,
            "episode_length": self.episode_length,
            "env": if self.phase == Phase::New { Value::Null } else { self.envs[self.current].state() },
        })
    }

    /// Put the current variant's domain env into an explicit state (the golden-fixture schema)
    /// and mark the episode running. On error nothing changes.
    pub fn set_env_state(&mut self, state: &Value) -> Result<()> {
        self.check_open()?;
        let mut env = self.envs[self.current].clone();
        env.set_state(state)?;
        self.envs[self.current] = env;
        self.phase = Phase::Running;
        Ok(())
    }

    /// Restore a state produced by [`TaskEnv::state`] (of the same task). On error nothing
    /// changes. A closed instance, or a state whose phase is `closed`, is refused.
    pub fn set_state(&mut self, state: &Value) -> Result<()> {
        self.check_open()?;
        self.restore(state, false)
    }

    /// Rebuild an instance of `task` from [`TaskEnv::state`] output (copies, pickles).
    pub fn from_snapshot(task: Arc<TaskSpec>, state: &Value) -> Result<Self> {
        let mut env = TaskEnv::new(task, Rng::new(0))?;
        env.restore_snapshot(state)?;
        Ok(env)
    }

    /// Restore any state produced by [`TaskEnv::state`], including that of a closed instance
    /// (copies and pickles carry the lifecycle phase too). On error nothing changes.
    pub fn restore_snapshot(&mut self, state: &Value) -> Result<()> {
        self.restore(state, true)
    }

    fn restore(&mut self, state: &Value, allow_closed: bool) -> Result<()> {
        let bad = |m: String| EnvError::state("task env", m);
        let task = state.get("task").and_then(Value::as_str).ok_or_else(|| bad("missing string field \"task\"".into()))?;
        if task != self.task.id {
            return Err(bad(format!("state is for task {task:?} but this env runs {:?}", self.task.id)));
        }
        let variant = state.get("variant").and_then(Value::as_u64).ok_or_else(|| bad("missing integer field \"variant\"".into()))? as usize;
        if variant >= self.envs.len() {
            return Err(bad(format!("variant {variant} out of range 0..{}", self.envs.len())));
        }
        let fixed_variant = match state.get("fixed_variant") {
            None | Some(Value::Null) => None,
            Some(v) => {
                Some(v.as_u64().filter(|&v| (v as usize) < self.envs.len()).ok_or_else(|| bad("bad \"fixed_variant\"".into()))? as usize)
            }
        };
        let words = state.get("rng").and_then(Value::as_array).ok_or_else(|| bad("missing list field \"rng\"".into()))?;
        if words.len() != 4 {
            return Err(bad("\"rng\" must hold 4 hex words".into()));
        }
        let mut rs = [0u64; 4];
        for (w, v) in rs.iter_mut().zip(words) {
            *w = v
                .as_str()
                .filter(|s| (1..=16).contains(&s.len()) && s.bytes().all(|b| b.is_ascii_hexdigit()))
                .and_then(|s| u64::from_str_radix(s, 16).ok())
                .ok_or_else(|| bad(format!("rng word {v} is not 1 to 16 hex digits")))?;
        }
        if rs == [0; 4] {
            // the one state xoshiro cannot be in; `state()` never writes it
            return Err(bad("\"rng\" is all zero, which is not a generator state".into()));
        }
        let phase = state
            .get("phase")
            .and_then(Value::as_str)
            .and_then(Phase::parse)
            .filter(|p| allow_closed || *p != Phase::Closed)
            .ok_or_else(|| bad("\"phase\" must be one of new, running, done".into()))?;
        let n = self.task.dims.n_agents;
        let returns: Vec<f64> = state
            .get("episode_returns")
            .and_then(Value::as_array)
            .filter(|a| a.len() == n)
            .and_then(|a| a.iter().map(Value::as_f64).collect::<Option<Vec<f64>>>())
            .ok_or_else(|| bad(format!("\"episode_returns\" must be a list of {n} numbers (one per agent)")))?;
        let limit = self.task.dims.episode_limit;
        let length = state.get("episode_length").and_then(Value::as_u64).filter(|&l| l <= u64::from(limit)).ok_or_else(|| {
            let got = state.get("episode_length").map_or("nothing".to_string(), Value::to_string);
            bad(format!("\"episode_length\" must be an integer in 0..={limit} (the task's episode limit), got {got}"))
        })? as u32;
        let env_state = state.get("env").unwrap_or(&Value::Null);
        if matches!(phase, Phase::Running | Phase::Done) && env_state.is_null() {
            return Err(bad("missing \"env\" (the domain state of a running or finished episode)".into()));
        }
        // A never-reset instance has no domain state (`null`); a closed one may have either.
        if !env_state.is_null() && phase != Phase::New {
            // Validate on a copy so a failure leaves this instance untouched.
            let mut env = self.envs[variant].clone();
            env.set_state(env_state)?;
            self.envs[variant] = env;
        }
        self.current = variant;
        self.fixed_variant = fixed_variant;
        self.rng = Rng::from_state(rs);
        self.phase = phase;
        self.episode_returns = returns;
        self.episode_length = length;
        Ok(())
    }
}
