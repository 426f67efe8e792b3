//! A team acting: every agent with its own policy, its own task encoder and its own recurrent
//! states, batched over many environments.
//!
//! The acting loop (the contract's, see `models/README.md`), per environment step:
//! 1. [`Team::act`]: each agent runs its policy on `(its observation, its current embedding, its
//!    policy state)` and picks an action (greedy, or sampled from its own seeded generator);
//! 2. the caller steps its environments;
//! 3. [`Team::observe`]: each agent's encoder consumes its transition `(observation acted on,
//!    one-hot action, reward)` and yields the embedding for the next step; environments whose
//!    episode ended get their states zeroed (and, per the manifest, the prior embedding back).
//!
//! Ind-MATE and Mix-MATE teams are decentralised: an [`Agent`] needs only its own observation,
//! action and reward, and [`Team::into_agents`] hands them out to run separately. Cen-MATE is
//! **not** decentralised: its single encoder reads every agent's transition, so it runs at team
//! level and its agents cannot be separated.

use crate::bundle::Bundle;
use crate::error::{Result, RuntimeError};
use crate::manifest::{EmbeddingAfterDone, EncoderState, Manifest, Role, Semantics, Variant};
use crate::model::{Backend, Model};

/// How actions are picked from the policy logits.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ActionSelection {
    /// The highest logit (the first one on ties, like `torch.argmax`).
    Greedy,
    /// A sample from `softmax(logits)`; agent `i` draws from its own stream of `seed`.
    Sample {
        /// Seed of every agent's generator.
        seed: u64,
    },
}

/// SplitMix64: a tiny, well-mixed generator; one per agent keeps agents independent of each
/// other's call order.
#[derive(Debug, Clone)]
struct SplitMix64(u64);

impl SplitMix64 {
    fn for_agent(seed: u64, agent: usize) -> Self {
        let mut g = SplitMix64(seed ^ (agent as u64 + 1).wrapping_mul(0xA076_1D64_78BD_642F));
        g.next_u64();
        g
    }
    fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    /// Uniform in [0, 1).
    fn next_f64(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }
}

fn argmax(row: &[f32]) -> usize {
    let mut best = 0;
    for (i, &v) in row.iter().enumerate().skip(1) {
        if v > row[best] || (row[best].is_nan() && !v.is_nan()) {
            best = i;
        }
    }
    best
}

/// `weights` is scratch space (one row's worth), reused so that sampling allocates nothing.
fn sample(row: &[f32], rng: &mut SplitMix64, weights: &mut Vec<f64>) -> usize {
    let max = row.iter().copied().fold(f32::NEG_INFINITY, f32::max);
    weights.clear();
    weights.extend(row.iter().map(|&v| f64::from(v - max).exp()));
    let total: f64 = weights.iter().sum();
    if !total.is_finite() || total <= 0.0 {
        return argmax(row);
    }
    let mut u = rng.next_f64() * total;
    for (i, w) in weights.iter().enumerate() {
        if u < *w {
            return i;
        }
        u -= w;
    }
    row.len() - 1
}

/// `what` is only formatted on a mismatch (`format_args!` at the call site): these checks run on
/// every call, and a call is a few microseconds.
fn check_len(what: impl std::fmt::Display, expected: usize, got: usize) -> Result<()> {
    if expected != got {
        return Err(RuntimeError::input(what.to_string(), format!("{expected} values"), format!("{got} values")));
    }
    Ok(())
}

/// The sizes an agent works with.
#[derive(Debug, Clone, Copy)]
struct Sizes {
    obs: usize,
    actions: usize,
    hidden: usize,
    enc_hidden: usize,
    latent: usize,
    emb: usize,
}

impl Sizes {
    fn of(m: &Manifest) -> Sizes {
        Sizes {
            obs: m.obs_dim,
            actions: m.n_actions,
            hidden: m.actor_hidden,
            enc_hidden: m.encoder_hidden,
            latent: m.latent_dim,
            emb: m.embedding_dim,
        }
    }
}

/// One agent: its policy, its task encoder (Ind/Mix-MATE) and its recurrent states for `batch`
/// environments. It needs only its own observation, action and reward.
#[derive(Debug)]
pub struct Agent {
    index: usize,
    batch: usize,
    sizes: Sizes,
    semantics: Semantics,
    policy: Model,
    encoder: Option<Model>,
    selection: ActionSelection,
    rng: SplitMix64,
    actor_state: Vec<f32>,   // (B, H)
    encoder_state: Vec<f32>, // (B, He)
    embedding: Vec<f32>,     // (B, 2d)
    logits: Vec<f32>,        // (B, K)
    // scratch
    weights: Vec<f64>, // (K,) sampling
    state_out: Vec<f32>,
    onehot: Vec<f32>,
    mu: Vec<f32>,
    logvar: Vec<f32>,
    enc_in: Vec<f32>,
}

impl Agent {
    fn new(index: usize, batch: usize, m: &Manifest, policy: Model, encoder: Option<Model>, selection: ActionSelection) -> Agent {
        let s = Sizes::of(m);
        let seed = if let ActionSelection::Sample { seed } = selection { seed } else { 0 };
        Agent {
            index,
            batch,
            sizes: s,
            semantics: m.runtime,
            policy,
            encoder,
            selection,
            rng: SplitMix64::for_agent(seed, index),
            actor_state: vec![0.0; batch * s.hidden],
            encoder_state: vec![0.0; batch * s.enc_hidden],
            embedding: vec![0.0; batch * s.emb],
            logits: vec![0.0; batch * s.actions],
            weights: Vec::with_capacity(s.actions),
            state_out: vec![0.0; batch * s.hidden.max(s.enc_hidden)],
            onehot: vec![0.0; batch * s.actions],
            mu: vec![0.0; batch * s.latent],
            logvar: vec![0.0; batch * s.latent],
            enc_in: vec![0.0; batch * s.enc_hidden],
        }
    }

    /// Which agent of the team this is.
    pub fn index(&self) -> usize {
        self.index
    }
    /// Environments it acts in per call.
    pub fn batch(&self) -> usize {
        self.batch
    }
    /// Whether this agent has its own task encoder (false for MAA2C and Cen-MATE agents).
    pub fn has_encoder(&self) -> bool {
        self.encoder.is_some()
    }

    /// Pick actions  # (B,) for observations  # (B, D); advances the policy state.
    pub fn act(&mut self, obs: &[f32], actions: &mut [i64]) -> Result<()> {
        let (b, s) = (self.batch, self.sizes);
        check_len(format_args!("agent {} observations", self.index), b * s.obs, obs.len())?;
        check_len(format_args!("agent {} actions", self.index), b, actions.len())?;
        let out_len = b * s.hidden;
        {
            let state_out = &mut self.state_out[..out_len];
            if s.emb > 0 {
                self.policy.run(&[obs, &self.embedding, &self.actor_state], &mut [&mut self.logits, state_out])?;
            } else {
                self.policy.run(&[obs, &self.actor_state], &mut [&mut self.logits, state_out])?;
            }
        }
        self.actor_state.copy_from_slice(&self.state_out[..out_len]);
        for (row, a) in self.logits.chunks_exact(s.actions).zip(actions.iter_mut()) {
            *a = match self.selection {
                ActionSelection::Greedy => argmax(row),
                ActionSelection::Sample { .. } => sample(row, &mut self.rng, &mut self.weights),
            } as i64;
        }
        Ok(())
    }

    /// The logits  # (B, K) of the last [`Agent::act`].
    pub fn logits(&self) -> &[f32] {
        &self.logits
    }

    /// The embedding `[μ, log σ²]`  # (B, 2d) the next [`Agent::act`] uses (empty for MAA2C).
    pub fn embedding(&self) -> &[f32] {
        &self.embedding
    }

    /// Consume this agent's transition: the observation it acted on  # (B, D), its actions
    /// # (B,), its rewards  # (B,), and which environments' episodes ended  # (B,).
    pub fn observe(&mut self, obs: &[f32], actions: &[i64], rewards: &[f32], done: &[bool]) -> Result<()> {
        let (b, s) = (self.batch, self.sizes);
        let who = self.index;
        check_len(format_args!("agent {who} observations"), b * s.obs, obs.len())?;
        check_len(format_args!("agent {who} actions"), b, actions.len())?;
        check_len(format_args!("agent {who} rewards"), b, rewards.len())?;
        check_len(format_args!("agent {who} done flags"), b, done.len())?;
        if let Some(encoder) = self.encoder.as_mut() {
            self.onehot.fill(0.0);
            for (e, &a) in actions.iter().enumerate() {
                if a < 0 || a as usize >= s.actions {
                    return Err(RuntimeError::input(format!("agent {who} action in env {e}"), format!("0..{}", s.actions), a));
                }
                self.onehot[e * s.actions + a as usize] = 1.0;
            }
            match self.semantics.encoder_state {
                EncoderState::ResetEveryStep => self.enc_in.fill(0.0),
                _ => self.enc_in.copy_from_slice(&self.encoder_state),
            }
            let out_len = b * s.enc_hidden;
            encoder
                .run(&[obs, &self.onehot, rewards, &self.enc_in], &mut [&mut self.mu, &mut self.logvar, &mut self.state_out[..out_len]])?;
            self.encoder_state.copy_from_slice(&self.state_out[..out_len]);
            let l = s.latent;
            for e in 0..b {
                self.embedding[e * s.emb..e * s.emb + l].copy_from_slice(&self.mu[e * l..(e + 1) * l]);
                self.embedding[e * s.emb + l..(e + 1) * s.emb].copy_from_slice(&self.logvar[e * l..(e + 1) * l]);
            }
        }
        self.end_step(done);
        Ok(())
    }

    /// Zero the states of environments whose episode ended.
    fn end_step(&mut self, done: &[bool]) {
        for (e, _) in done.iter().enumerate().filter(|(_, d)| **d) {
            self.reset_env_unchecked(e);
        }
    }

    fn reset_env_unchecked(&mut self, e: usize) {
        let s = self.sizes;
        self.actor_state[e * s.hidden..(e + 1) * s.hidden].fill(0.0);
        self.encoder_state[e * s.enc_hidden..(e + 1) * s.enc_hidden].fill(0.0);
        if self.semantics.embedding_after_done == EmbeddingAfterDone::Prior {
            self.embedding[e * s.emb..(e + 1) * s.emb].fill(0.0);
        }
    }

    /// Start a new episode in every environment: all states and embeddings back to zero.
    pub fn reset(&mut self) {
        self.actor_state.fill(0.0);
        self.encoder_state.fill(0.0);
        self.embedding.fill(0.0);
    }

    /// Start a new episode in environment `e` (states zeroed, as at an episode end).
    pub fn reset_env(&mut self, e: usize) -> Result<()> {
        if e >= self.batch {
            return Err(RuntimeError::input("environment index", format!("0..{}", self.batch), e));
        }
        self.reset_env_unchecked(e);
        Ok(())
    }

    /// The policy model file.
    pub fn policy_file(&self) -> &std::path::Path {
        self.policy.path()
    }
}

/// Cen-MATE's team-level encoder and its state.
#[derive(Debug)]
struct JointEncoder {
    model: Model,
    state: Vec<f32>, // (B, He)
    state_in: Vec<f32>,
    state_out: Vec<f32>,
    onehot: Vec<f32>, // (B, N, K)
    mu: Vec<f32>,
    logvar: Vec<f32>,
}

/// The most environments one [`Team`] runs in a batch.
pub const MAX_BATCH: usize = 1 << 16;
/// The most values a team's per-environment buffers may hold in all (2^28 floats: 1 GiB).
const MAX_TEAM_VALUES: usize = 1 << 28;

/// A whole team for `batch` environments.
#[derive(Debug)]
pub struct Team {
    bundle: Bundle,
    batch: usize,
    agents: Vec<Agent>,
    joint: Option<JointEncoder>,
    mixer: Option<Model>,
    obs_rows: Vec<f32>, // (B, D) one agent's observations
    act_rows: Vec<i64>,
    rew_rows: Vec<f32>,
}

impl Team {
    /// Build the sessions of every model of `bundle` for `batch` environments, checking each
    /// model's inputs and outputs against the manifest, with the default [`Backend`] (ONNX
    /// Runtime; the native backend in a build without the `ort` feature; see [`Team::load_with`]).
    pub fn load(bundle: &Bundle, batch: usize, selection: ActionSelection) -> Result<Team> {
        Team::load_with(bundle, batch, selection, Backend::default())
    }

    /// [`Team::load`] with the models run by `backend`.
    pub fn load_with(bundle: &Bundle, batch: usize, selection: ActionSelection, backend: Backend) -> Result<Team> {
        if batch == 0 || batch > MAX_BATCH {
            return Err(RuntimeError::input("batch", format!("1 to {MAX_BATCH} environments"), batch));
        }
        let m = bundle.manifest();
        // the team's own buffers: (B, N, ·) rows of observations, states, embeddings, logits
        let row = m.n_agents * (m.obs_dim + m.actor_hidden + m.encoder_hidden + m.embedding_dim + m.n_actions);
        if batch.checked_mul(row).is_none_or(|v| v > MAX_TEAM_VALUES) {
            return Err(RuntimeError::input(
                "batch",
                format!("at most {} environments for this bundle ({row} values each)", MAX_TEAM_VALUES / row.max(1)),
                batch,
            ));
        }
        let encoders = m.models_of(Role::Encoder);
        let mut agents = Vec::with_capacity(m.n_agents);
        for (i, entry) in m.models_of(Role::Policy).into_iter().enumerate() {
            let policy = Model::load(bundle, entry, batch, backend)?;
            let encoder = encoders.get(i).map(|e| Model::load(bundle, e, batch, backend)).transpose()?;
            agents.push(Agent::new(i, batch, m, policy, encoder, selection));
        }
        let joint = match m.models_of(Role::JointEncoder).first() {
            Some(entry) => {
                let (n, k, he, l) = (m.n_agents, m.n_actions, m.encoder_hidden, m.latent_dim);
                Some(JointEncoder {
                    model: Model::load(bundle, entry, batch, backend)?,
                    state: vec![0.0; batch * he],
                    state_in: vec![0.0; batch * he],
                    state_out: vec![0.0; batch * he],
                    onehot: vec![0.0; batch * n * k],
                    mu: vec![0.0; batch * l],
                    logvar: vec![0.0; batch * l],
                })
            }
            None => None,
        };
        let mixer = m.models_of(Role::Mixer).first().map(|e| Model::load(bundle, e, batch, backend)).transpose()?;
        let d = m.obs_dim;
        Ok(Team {
            bundle: bundle.clone(),
            batch,
            agents,
            joint,
            mixer,
            obs_rows: vec![0.0; batch * d],
            act_rows: vec![0; batch],
            rew_rows: vec![0.0; batch],
        })
    }

    /// The bundle's manifest.
    pub fn manifest(&self) -> &Manifest {
        self.bundle.manifest()
    }
    /// The bundle.
    pub fn bundle(&self) -> &Bundle {
        &self.bundle
    }
    /// Environments per call.
    pub fn batch(&self) -> usize {
        self.batch
    }
    /// Agents N.
    pub fn n_agents(&self) -> usize {
        self.agents.len()
    }
    /// The agents.
    pub fn agents(&self) -> &[Agent] {
        &self.agents
    }
    /// Whether each agent can act on its own information only (false for Cen-MATE).
    pub fn is_decentralised(&self) -> bool {
        self.joint.is_none()
    }
    /// Whether the bundle has a Mix-MATE mixing network.
    pub fn has_mixer(&self) -> bool {
        self.mixer.is_some()
    }

    /// Hand out the agents to run separately. Fails for Cen-MATE, whose encoder is team level.
    pub fn into_agents(self) -> Result<Vec<Agent>> {
        if self.joint.is_some() {
            return Err(RuntimeError::input(
                "Team::into_agents",
                "a decentralised team (ind-mate, mix-mate or maa2c)",
                format!("{} (its encoder reads every agent's transition)", Variant::CenMate),
            ));
        }
        Ok(self.agents)
    }

    fn dims(&self) -> (usize, usize, usize) {
        let m = self.bundle.manifest();
        (self.batch, m.n_agents, m.obs_dim)
    }

    fn gather_obs(obs: &[f32], rows: &mut [f32], agent: usize, n: usize, d: usize) {
        for (e, row) in rows.chunks_exact_mut(d).enumerate() {
            let start = (e * n + agent) * d;
            row.copy_from_slice(&obs[start..start + d]);
        }
    }

    /// Every agent acts: observations  # (B, N, D) → actions  # (B, N).
    pub fn act(&mut self, obs: &[f32], actions: &mut [i64]) -> Result<()> {
        let (b, n, d) = self.dims();
        check_len("team observations (envs × agents × obs_dim)", b * n * d, obs.len())?;
        check_len("team actions (envs × agents)", b * n, actions.len())?;
        for i in 0..n {
            let agent = &mut self.agents[i];
            if b == 1 {
                agent.act(&obs[i * d..(i + 1) * d], &mut self.act_rows)?;
            } else {
                Self::gather_obs(obs, &mut self.obs_rows, i, n, d);
                agent.act(&self.obs_rows, &mut self.act_rows)?;
            }
            for e in 0..b {
                actions[e * n + i] = self.act_rows[e];
            }
        }
        Ok(())
    }

    /// Consume the step's transitions: the observations acted on  # (B, N, D), the actions
    /// # (B, N), rewards  # (B, N) and done flags  # (B,) (terminated or truncated).
    pub fn observe(&mut self, obs: &[f32], actions: &[i64], rewards: &[f32], done: &[bool]) -> Result<()> {
        let (b, n, d) = self.dims();
        check_len("team observations (envs × agents × obs_dim)", b * n * d, obs.len())?;
        check_len("team actions (envs × agents)", b * n, actions.len())?;
        check_len("team rewards (envs × agents)", b * n, rewards.len())?;
        check_len("team done flags (envs)", b, done.len())?;
        let k = self.bundle.manifest().n_actions;
        if let Some((pos, &a)) = actions.iter().enumerate().find(|(_, &a)| a < 0 || a as usize >= k) {
            return Err(RuntimeError::input(format!("action of agent {} in env {}", pos % n, pos / n), format!("0..{k}"), a));
        }
        if let Some(joint) = self.joint.as_mut() {
            joint.onehot.fill(0.0);
            for (pos, &a) in actions.iter().enumerate() {
                joint.onehot[pos * k + a as usize] = 1.0;
            }
            match self.bundle.manifest().runtime.encoder_state {
                EncoderState::ResetEveryStep => joint.state_in.fill(0.0),
                _ => joint.state_in.copy_from_slice(&joint.state),
            }
            joint
                .model
                .run(&[obs, &joint.onehot, rewards, &joint.state_in], &mut [&mut joint.mu, &mut joint.logvar, &mut joint.state_out])?;
            let he = joint.state.len() / b;
            joint.state.copy_from_slice(&joint.state_out);
            let l = joint.mu.len() / b;
            for (e, &ended) in done.iter().enumerate() {
                if ended {
                    joint.state[e * he..(e + 1) * he].fill(0.0);
                }
                for agent in &mut self.agents {
                    let emb = &mut agent.embedding[e * 2 * l..(e + 1) * 2 * l];
                    emb[..l].copy_from_slice(&joint.mu[e * l..(e + 1) * l]);
                    emb[l..].copy_from_slice(&joint.logvar[e * l..(e + 1) * l]);
                }
            }
        }
        for i in 0..n {
            let agent = &mut self.agents[i];
            if agent.encoder.is_none() {
                agent.end_step(done);
                continue;
            }
            for e in 0..b {
                self.act_rows[e] = actions[e * n + i];
                self.rew_rows[e] = rewards[e * n + i];
            }
            if b == 1 {
                agent.observe(&obs[i * d..(i + 1) * d], &self.act_rows, &self.rew_rows, done)?;
            } else {
                Self::gather_obs(obs, &mut self.obs_rows, i, n, d);
                agent.observe(&self.obs_rows, &self.act_rows, &self.rew_rows, done)?;
            }
        }
        Ok(())
    }

    /// Every agent's current embedding into `out`  # (B, N, 2d).
    pub fn embeddings(&self, out: &mut [f32]) -> Result<()> {
        let (b, n, _) = self.dims();
        let e = self.bundle.manifest().embedding_dim;
        check_len("embeddings buffer (envs × agents × embedding_dim)", b * n * e, out.len())?;
        for (i, agent) in self.agents.iter().enumerate() {
            for env in 0..b {
                out[(env * n + i) * e..(env * n + i + 1) * e].copy_from_slice(&agent.embedding[env * e..(env + 1) * e]);
            }
        }
        Ok(())
    }

    /// Mix-MATE mixing weights  # (B, N) for observations  # (B, N, D); `Ok(false)` without a mixer.
    pub fn mixing_weights(&mut self, obs: &[f32], out: &mut [f32]) -> Result<bool> {
        let (b, n, d) = self.dims();
        check_len("team observations (envs × agents × obs_dim)", b * n * d, obs.len())?;
        check_len("mixing weights buffer (envs × agents)", b * n, out.len())?;
        match self.mixer.as_mut() {
            Some(mixer) => {
                mixer.run(&[obs], &mut [out])?;
                Ok(true)
            }
            None => Ok(false),
        }
    }

    /// The logits  # (K,) agent `i` computed for environment `e` at the last [`Team::act`].
    pub fn logits(&self, agent: usize, env: usize) -> &[f32] {
        let k = self.bundle.manifest().n_actions;
        &self.agents[agent].logits[env * k..(env + 1) * k]
    }

    /// New episodes everywhere: every state and embedding back to zero.
    pub fn reset(&mut self) {
        for a in &mut self.agents {
            a.reset();
        }
        if let Some(j) = self.joint.as_mut() {
            j.state.fill(0.0);
        }
    }

    /// A new episode in environment `e` only (as if it had just ended).
    pub fn reset_env(&mut self, e: usize) -> Result<()> {
        for a in &mut self.agents {
            a.reset_env(e)?;
        }
        if let Some(j) = self.joint.as_mut() {
            let he = j.state.len() / self.batch;
            j.state[e * he..(e + 1) * he].fill(0.0);
        }
        Ok(())
    }
}
