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

#[cfg(all(test, feature = "ort"))]
mod tests {
    //! Regression tests of hostile model files, loaded as a team with both backends: graphs
    //! `onnx.checker` rejects, non-finite or external weights, opsets and self-descriptions that
    //! disagree with the manifest, NaN inputs and outputs, batch caps. Each edits a real fixture
    //! model with the `prost` types, re-hashes it, and loads it with [`Team::load_with`].
    use super::*;
    use crate::bundle::sha256_hex;
    use crate::contract::keys;
    use crate::onnx;
    use prost::Message;
    use std::path::{Path, PathBuf};

    fn fixture(name: &str) -> PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../../tests/fixtures/tiny_bundle").join(name)
    }

    fn copy_fixture(name: &str) -> tempfile::TempDir {
        let dir = tempfile::tempdir().unwrap();
        for entry in std::fs::read_dir(fixture(name)).unwrap() {
            let p = entry.unwrap().path();
            std::fs::copy(&p, dir.path().join(p.file_name().unwrap())).unwrap();
        }
        dir
    }

    fn edit_manifest(dir: &Path, f: impl FnOnce(&mut serde_json::Value)) {
        let path = dir.join("manifest.json");
        let mut v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
        f(&mut v);
        std::fs::write(&path, serde_json::to_string_pretty(&v).unwrap()).unwrap();
    }

    /// Rewrite `file` of the bundle in `dir` through `f` and record its new hash (in the
    /// manifest of a version-1 bundle, in `SHA256SUMS` of a version-2 one).
    fn edit_model(dir: &Path, file: &str, f: impl FnOnce(&mut onnx::pb::ModelProto)) {
        let path = dir.join(file);
        let mut model = onnx::decode(&std::fs::read(&path).unwrap()).unwrap();
        f(&mut model);
        let bytes = model.encode_to_vec();
        std::fs::write(&path, &bytes).unwrap();
        if dir.join("SHA256SUMS").exists() {
            write_sums(dir);
            return;
        }
        let digest = sha256_hex(&bytes);
        edit_manifest(dir, |v| {
            for m in v["models"].as_array_mut().unwrap() {
                if m["file"] == file {
                    m["sha256"] = digest.clone().into();
                }
            }
        });
    }

    /// `SHA256SUMS` of the model files of the bundle in `dir`.
    fn write_sums(dir: &Path) {
        let v: serde_json::Value = serde_json::from_slice(&std::fs::read(dir.join("manifest.json")).unwrap()).unwrap();
        let mut files: Vec<String> = v["models"].as_array().unwrap().iter().map(|m| m["file"].as_str().unwrap().to_string()).collect();
        files.sort();
        let lines: String = files.iter().map(|f| format!("{}  {f}\n", sha256_hex(&std::fs::read(dir.join(f)).unwrap()))).collect();
        std::fs::write(dir.join("SHA256SUMS"), lines).unwrap();
    }

    /// A copy of a fixture rewritten as format version 2.
    fn copy_fixture_v2(name: &str) -> tempfile::TempDir {
        let dir = copy_fixture(name);
        edit_manifest(dir.path(), |v| {
            v["format_version"] = 2.into();
            for m in v["models"].as_array_mut().unwrap() {
                m.as_object_mut().unwrap().remove("sha256");
            }
        });
        write_sums(dir.path());
        dir
    }

    /// The load error of each backend.
    fn load_errors(dir: &Path) -> Vec<RuntimeError> {
        let bundle = Bundle::open(dir).unwrap();
        Backend::ALL.iter().map(|&b| Team::load_with(&bundle, 2, ActionSelection::Greedy, b).expect_err("must not load")).collect()
    }

    fn graph(m: &mut onnx::pb::ModelProto) -> &mut onnx::pb::GraphProto {
        m.graph.as_mut().unwrap()
    }

    #[test]
    fn a_tensor_defined_twice_is_refused_by_both_backends() {
        // An extra node redefining the output of an earlier node that later nodes read: the
        // native backend used to let the second definition win silently.
        let dir = copy_fixture("mix");
        edit_model(dir.path(), "policy_0.onnx", |m| {
            let g = graph(m);
            let first = g.node.iter().find(|n| n.op_type() == "MatMul" || n.op_type() == "Gemm").unwrap().clone();
            let mut twin = onnx::pb::NodeProto {
                op_type: Some("Relu".into()),
                name: Some("twin".into()),
                input: vec![first.output[0].clone()],
                output: first.output.clone(),
                ..Default::default()
            };
            twin.domain = Some(String::new());
            let at = g.node.iter().position(|n| n.name == first.name).unwrap() + 1;
            g.node.insert(at, twin);
        });
        for err in load_errors(dir.path()) {
            let msg = err.to_string();
            assert!(msg.contains("policy_0.onnx"), "{msg}");
            if matches!(err, RuntimeError::Model { .. }) && msg.contains("native backend") {
                assert!(msg.contains("defined twice"), "{msg}");
            }
        }
    }

    #[test]
    fn nodes_out_of_topological_order_are_refused() {
        let dir = copy_fixture("mix");
        edit_model(dir.path(), "policy_0.onnx", |m| graph(m).node.reverse());
        let bundle = Bundle::open(dir.path()).unwrap();
        let err = Team::load_with(&bundle, 1, ActionSelection::Greedy, Backend::Native).unwrap_err().to_string();
        assert!(err.contains("no earlier node or initializer defines"), "{err}");
    }

    #[test]
    fn non_finite_weights_are_refused_by_both_backends() {
        for (value, what) in [(f32::NAN, "NaN"), (f32::INFINITY, "+inf"), (f32::NEG_INFINITY, "-inf")] {
            let dir = copy_fixture("mix");
            edit_model(dir.path(), "encoder_1.onnx", |m| {
                let t = graph(m).initializer.iter_mut().find(|t| t.data_type() == onnx::FLOAT && t.dims.len() >= 2).unwrap();
                match &mut t.raw_data {
                    Some(raw) => raw[..4].copy_from_slice(&value.to_le_bytes()),
                    None => t.float_data[0] = value,
                }
            });
            for err in load_errors(dir.path()) {
                assert!(matches!(err, RuntimeError::Model { .. }), "{err}");
                let msg = err.to_string();
                assert!(msg.contains("encoder_1.onnx") && msg.contains(&format!("holds {what} (element 0)")), "{msg}");
            }
        }
    }

    #[test]
    fn external_data_is_refused_by_both_backends_wherever_it_would_resolve() {
        // One initializer's data moved out to `weights.bin` beside the model: a real external-data
        // model, refused before either backend sees it (ONNX Runtime, given the bytes, would look
        // for the file in the working folder).
        let dir = copy_fixture("mix");
        let mut name = String::new();
        edit_model(dir.path(), "policy_0.onnx", |m| {
            let t = graph(m).initializer.iter_mut().find(|t| t.data_type() == onnx::FLOAT && t.raw_data.is_some()).unwrap();
            let raw = t.raw_data.take().unwrap();
            std::fs::write(dir.path().join("weights.bin"), &raw).unwrap();
            name = t.name().to_string();
            t.data_location = Some(onnx::pb::tensor_proto::DataLocation::External as i32);
            let entry = |k: &str, v: String| onnx::pb::StringStringEntryProto { key: Some(k.into()), value: Some(v) };
            t.external_data =
                vec![entry("location", "weights.bin".into()), entry("offset", "0".into()), entry("length", raw.len().to_string())];
        });
        let bundle = Bundle::open(dir.path()).unwrap();
        let entry = bundle.manifest().models.iter().find(|e| e.file == "policy_0.onnx").unwrap().clone();
        let errors = load_errors(dir.path()).into_iter().chain([bundle.model_info(&entry).unwrap_err()]);
        for err in errors {
            let msg = err.to_string();
            assert!(
                matches!(&err, RuntimeError::ExternalData { tensor, location, .. } if *tensor == format!("tensor {name}") && location == "weights.bin"),
                "{msg}"
            );
            assert!(msg.contains("policy_0.onnx") && msg.contains("save_as_external_data=False"), "{msg}");
        }
    }

    #[test]
    fn nan_inputs_and_outputs_are_errors_not_actions() {
        let bundle = Bundle::open(fixture("mix")).unwrap();
        let m = bundle.manifest().clone();
        let mut obs = vec![0.5f32; m.n_agents * m.obs_dim];
        let mut actions = vec![0i64; m.n_agents];
        for backend in Backend::ALL {
            let mut team = Team::load_with(&bundle, 1, ActionSelection::Greedy, backend).unwrap();
            obs[m.obs_dim + 3] = f32::NAN;
            let err = team.act(&obs, &mut actions).unwrap_err();
            assert!(matches!(err, RuntimeError::Input { .. }), "{backend}: {err}");
            assert!(err.to_string().contains("policy_1.onnx input obs: expected no NaN, got NaN at element 3"), "{backend}: {err}");
            obs[m.obs_dim + 3] = 0.5;
            let mut rewards = vec![0.0f32; m.n_agents];
            rewards[1] = f32::NAN;
            let err = team.observe(&obs, &actions, &rewards, &[false]).unwrap_err();
            assert!(err.to_string().contains("encoder_1.onnx input reward"), "{backend}: {err}");
        }
        // finite weights and finite inputs can still make NaN logits (here sqrt(-exp(x)) after
        // the logits layer): an error naming the output, not an argmax over NaN
        let dir = copy_fixture("mix");
        edit_model(dir.path(), "policy_0.onnx", |model| {
            let g = graph(model);
            let logits = g.output[0].name().to_string();
            let last = g.node.iter_mut().find(|n| n.output.contains(&logits)).unwrap();
            last.output.iter_mut().filter(|o| **o == logits).for_each(|o| *o = "pre_logits".into());
            let unary = |op: &str, input: &str, output: &str| onnx::pb::NodeProto {
                op_type: Some(op.into()),
                name: Some(format!("{op}_nan")),
                domain: Some(String::new()),
                input: vec![input.into()],
                output: vec![output.into()],
                ..Default::default()
            };
            g.node.push(unary("Exp", "pre_logits", "exp_logits"));
            g.node.push(unary("Neg", "exp_logits", "neg_logits"));
            g.node.push(unary("Sqrt", "neg_logits", &logits));
        });
        let bundle = Bundle::open(dir.path()).unwrap();
        for backend in Backend::ALL {
            let mut team = Team::load_with(&bundle, 1, ActionSelection::Greedy, backend).unwrap();
            let err = team.act(&obs, &mut actions).unwrap_err();
            assert!(matches!(err, RuntimeError::Inference { .. }), "{backend}: {err}");
            assert!(err.to_string().contains("policy_0.onnx: inference failed: output logits holds NaN"), "{backend}: {err}");
        }
    }

    #[test]
    fn the_declared_opset_must_be_the_manifests() {
        let dir = copy_fixture("cen");
        edit_manifest(dir.path(), |v| v["opset"] = 16.into());
        for err in load_errors(dir.path()) {
            assert!(matches!(err, RuntimeError::Contract { .. }), "{err}");
            assert!(err.to_string().contains("imports opset 17, the manifest says 16"), "{err}");
        }
        let dir = copy_fixture("cen");
        edit_model(dir.path(), "encoder.onnx", |m| m.opset_import.retain(|o| !matches!(o.domain(), "" | "ai.onnx")));
        for err in load_errors(dir.path()) {
            assert!(err.to_string().contains("imports no default-domain opset"), "{err}");
        }
    }

    /// The `metadata_props` `mate export` writes, for `file` of the bundle in `dir`, with the
    /// bundle's manifest hash as [`Bundle::manifest_sha256`] gives it.
    fn describe(dir: &Path, file: &str, edit: impl Fn(&mut Vec<(String, String)>)) {
        let bundle = Bundle::open(dir).unwrap();
        let m = bundle.manifest().clone();
        let entry = m.models.iter().find(|e| e.file == file).unwrap().clone();
        let mut props = vec![
            (keys::FORMAT.to_string(), "mate-team-bundle".to_string()),
            (keys::FORMAT_VERSION.into(), m.format_version.to_string()),
            (keys::TASK.into(), m.task.clone()),
            (keys::VARIANT.into(), m.variant.to_string()),
            (keys::ROLE.into(), entry.role.name().to_string()),
            (keys::MANIFEST_SHA256.into(), bundle.manifest_sha256().to_string()),
        ];
        if let Some(a) = entry.agent {
            props.push((keys::AGENT.into(), a.to_string()));
        }
        edit(&mut props);
        // version 2: the hashes live in SHA256SUMS, so the manifest's bytes (and hash) stay;
        // version 1: the manifest's entries change, and the first described model sets the hash
        edit_model(dir, file, |model| {
            model.metadata_props =
                props.iter().map(|(k, v)| onnx::pb::StringStringEntryProto { key: Some(k.clone()), value: Some(v.clone()) }).collect();
        });
    }

    fn set_key(key: &'static str, value: Option<&'static str>) -> impl Fn(&mut Vec<(String, String)>) {
        move |props| {
            props.retain(|(k, _)| k != key);
            if let Some(v) = value {
                props.push((key.to_string(), v.to_string()));
            }
        }
    }

    #[test]
    fn a_self_description_must_match_the_manifest() {
        for v2 in [false, true] {
            let copy = |name: &str| if v2 { copy_fixture_v2(name) } else { copy_fixture(name) };
            let dir = copy("mix");
            describe(dir.path(), "policy_1.onnx", |_| {});
            describe(dir.path(), "mixer.onnx", |_| {});
            let bundle = Bundle::open(dir.path()).unwrap();
            if v2 {
                assert_eq!(bundle.manifest_sha256(), sha256_hex(&std::fs::read(dir.path().join("manifest.json")).unwrap()));
            }
            for backend in Backend::ALL {
                Team::load_with(&bundle, 1, ActionSelection::Greedy, backend).unwrap();
            }
            let info = bundle.model_info(bundle.manifest().models.iter().find(|e| e.file == "policy_1.onnx").unwrap()).unwrap();
            assert_eq!(info.get(keys::AGENT), Some("1"));
            assert_eq!(info.get(keys::FORMAT_VERSION), Some(if v2 { "2" } else { "1" }));
            assert_eq!(info.get(keys::MANIFEST_SHA256), Some(bundle.manifest_sha256()));

            let cases: [(&str, &str, Option<&str>); 4] = [
                (keys::TASK, "metadata mate.task is \"lbf-8x8-2p-2f\"", Some("lbf-8x8-2p-2f")),
                (keys::AGENT, "metadata mate.agent is \"0\"", Some("0")),
                (keys::FORMAT_VERSION, "metadata mate.format_version is \"3\"", Some("3")),
                (keys::ROLE, "metadata mate.role is absent", None),
            ];
            for (key, needle, value) in cases {
                let dir = copy("mix");
                describe(dir.path(), "policy_1.onnx", set_key(key, value));
                for err in load_errors(dir.path()) {
                    assert!(matches!(err, RuntimeError::Contract { .. }), "{key}: {err}");
                    assert!(err.to_string().contains("policy_1.onnx") && err.to_string().contains(needle), "{key}: {err}");
                }
            }
            // two models that disagree on the manifest hash: the later one (in manifest order) is named
            let dir = copy("mix");
            describe(dir.path(), "mixer.onnx", |_| {});
            describe(dir.path(), "policy_1.onnx", set_key(keys::MANIFEST_SHA256, Some("0000")));
            for err in load_errors(dir.path()) {
                let msg = err.to_string();
                let (file, needle) = if v2 {
                    ("policy_1.onnx", "metadata mate.manifest_sha256 is \"0000\", the manifest gives")
                } else {
                    ("mixer.onnx", "the bundle's first self-describing model carries \"0000\"")
                };
                assert!(matches!(err, RuntimeError::Contract { .. }) && msg.contains(file) && msg.contains(needle), "v2 {v2}: {msg}");
            }
        }
        // version 2 only: a model of another manifest (everything matches but the hash; here
        // the provenance differs) is refused. Version 1 cannot tell (the legacy rule).
        let dir = copy_fixture_v2("mix");
        describe(dir.path(), "policy_0.onnx", |_| {});
        edit_manifest(dir.path(), |v| v["provenance"]["seed_note"] = "another run".into());
        for err in load_errors(dir.path()) {
            assert!(err.to_string().contains("mate.manifest_sha256"), "{err}");
        }
        // version 1: a lone self-describing model sets the hash (the legacy rule asks only that
        // the models agree), and the bundle loads
        let dir = copy_fixture("mix");
        describe(dir.path(), "policy_1.onnx", set_key(keys::MANIFEST_SHA256, Some("0000")));
        let bundle = Bundle::open(dir.path()).unwrap();
        assert_eq!((bundle.manifest_sha256(), bundle.manifest_sha256_of().as_str()), ("0000", "without the models' hashes"));
        Team::load_with(&bundle, 1, ActionSelection::Greedy, Backend::Native).unwrap();
    }

    #[test]
    fn batch_sizes_are_capped_before_allocation() {
        let bundle = Bundle::open(fixture("ind")).unwrap();
        for backend in Backend::ALL {
            let err = Team::load_with(&bundle, MAX_BATCH + 1, ActionSelection::Greedy, backend).unwrap_err();
            assert!(matches!(err, RuntimeError::Input { .. }) && err.to_string().contains("1 to 65536"), "{err}");
        }
    }
}
