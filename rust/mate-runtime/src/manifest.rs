//! The bundle manifest (`manifest.json`) and the contract every model must meet.
//!
//! The contract is derived from the manifest's sizes alone (see `models/README.md`): the runtime
//! does not trust a manifest entry's own description of a model's inputs, it checks that entry
//! against the contract, and later the model against the entry.

use crate::error::{Result, RuntimeError};
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};
use std::fmt;
use std::path::{Path, PathBuf};

/// File name of the manifest inside a bundle folder.
pub const MANIFEST_NAME: &str = "manifest.json";
/// The `format` field of every bundle manifest.
pub const BUNDLE_FORMAT: &str = "mate-team-bundle";
/// The contract version this runtime implements.
pub const BUNDLE_FORMAT_VERSION: u32 = 1;
/// Name of the dynamic batch dimension.
pub const BATCH_DIM: &str = "batch";

/// Which task-embedding variant the team was trained with.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum Variant {
    /// Plain MAA2C: no task embedding.
    #[serde(rename = "none")]
    None,
    /// Ind-MATE: one encoder per agent on its own transitions.
    #[serde(rename = "ind-mate")]
    IndMate,
    /// Cen-MATE: one encoder on the joint transition (team level, not decentralised).
    #[serde(rename = "cen-mate")]
    CenMate,
    /// Mix-MATE: per-agent encoders plus a mixing network over agents.
    #[serde(rename = "mix-mate")]
    MixMate,
}

impl fmt::Display for Variant {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Variant::None => "none",
            Variant::IndMate => "ind-mate",
            Variant::CenMate => "cen-mate",
            Variant::MixMate => "mix-mate",
        })
    }
}

/// What a model file is for.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Role {
    /// An agent's recurrent policy.
    Policy,
    /// An agent's task encoder (Ind/Mix-MATE).
    Encoder,
    /// Cen-MATE's team-level encoder.
    JointEncoder,
    /// Mix-MATE's mixing network.
    Mixer,
}

/// How the encoder's recurrent state evolves between steps.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum EncoderState {
    /// No encoder (MAA2C).
    None,
    /// Carried through the episode, zeroed when it ends.
    Carried,
    /// Every transition is encoded from a zero state (the released code's Ind/Mix-MATE).
    ResetEveryStep,
}

/// Which embedding an agent acts with at the first step of the next episode.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum EmbeddingAfterDone {
    /// The prior `[μ = 0, log σ² = 0]`.
    Prior,
    /// The last embedding of the episode that ended (the released code's alignment).
    Kept,
}

/// The acting loop's switches (see `models/README.md`, "acting loop").
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Semantics {
    /// Encoder state between steps.
    pub encoder_state: EncoderState,
    /// Embedding at the start of the next episode.
    pub embedding_after_done: EmbeddingAfterDone,
}

/// One dimension of a tensor: a fixed size or the symbolic batch.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum Dim {
    /// A fixed size.
    Fixed(i64),
    /// A named dynamic dimension (always `batch` in this contract).
    Symbol(String),
}

impl fmt::Display for Dim {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Dim::Fixed(n) => write!(f, "{n}"),
            Dim::Symbol(s) => f.write_str(s),
        }
    }
}

/// A named input or output tensor.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct TensorSpec {
    /// Tensor name in the ONNX graph.
    pub name: String,
    /// Shape, batch first.
    pub shape: Vec<Dim>,
    /// Element type; always `float32`.
    pub dtype: String,
}

impl TensorSpec {
    fn batched(name: &str, dims: &[usize]) -> TensorSpec {
        let mut shape = vec![Dim::Symbol(BATCH_DIM.into())];
        shape.extend(dims.iter().map(|&d| Dim::Fixed(d as i64)));
        TensorSpec { name: name.into(), shape, dtype: "float32".into() }
    }
}

/// Formats a list of tensors as `name[batch, 14], ...`.
pub fn describe(specs: &[TensorSpec]) -> String {
    specs
        .iter()
        .map(|s| format!("{}[{}]", s.name, s.shape.iter().map(Dim::to_string).collect::<Vec<_>>().join(", ")))
        .collect::<Vec<_>>()
        .join(", ")
}

/// One model file of the bundle.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct ModelEntry {
    /// What the model is for.
    pub role: Role,
    /// File name inside the bundle folder.
    pub file: String,
    /// The agent it belongs to (policies and per-agent encoders).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub agent: Option<usize>,
    /// Graph inputs, in order.
    pub inputs: Vec<TensorSpec>,
    /// Graph outputs, in order.
    pub outputs: Vec<TensorSpec>,
    /// Lower-case hex SHA-256 of the file.
    pub sha256: String,
}

/// `manifest.json`.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Manifest {
    /// Always [`BUNDLE_FORMAT`].
    pub format: String,
    /// Contract version.
    pub format_version: u32,
    /// Task id the team was trained on.
    pub task: String,
    /// Training algorithm (`maa2c`, `ind-mate`, ...).
    pub algorithm: String,
    /// Task-embedding variant.
    pub variant: Variant,
    /// False for Cen-MATE: its encoder needs every agent's transition.
    pub decentralised: bool,
    /// Number of agents N.
    pub n_agents: usize,
    /// Observation size D per agent.
    pub obs_dim: usize,
    /// Number of discrete actions K per agent.
    pub n_actions: usize,
    /// Actor GRU width H.
    pub actor_hidden: usize,
    /// Encoder GRU width (0 without MATE).
    pub encoder_hidden: usize,
    /// Latent size d (0 without MATE).
    pub latent_dim: usize,
    /// Task-embedding size 2d the policies read (0 without MATE).
    pub embedding_dim: usize,
    /// ONNX opset of every model.
    pub opset: u32,
    /// Acting-loop switches.
    pub runtime: Semantics,
    /// Every model file.
    pub models: Vec<ModelEntry>,
    /// Where the team came from: run, step, config, profile (free-form JSON).
    #[serde(default)]
    pub provenance: serde_json::Value,
}

impl Manifest {
    /// The inputs and outputs the contract prescribes for a model of `role`.
    pub fn contract(&self, role: Role) -> (Vec<TensorSpec>, Vec<TensorSpec>) {
        let (n, d, k) = (self.n_agents, self.obs_dim, self.n_actions);
        let (h, he, l, e) = (self.actor_hidden, self.encoder_hidden, self.latent_dim, self.embedding_dim);
        let t = TensorSpec::batched;
        match role {
            Role::Policy => {
                let mut inputs = vec![t("obs", &[d])];
                if e > 0 {
                    inputs.push(t("task_embedding", &[e]));
                }
                inputs.push(t("state_in", &[h]));
                (inputs, vec![t("logits", &[k]), t("state_out", &[h])])
            }
            Role::Encoder => (
                vec![t("obs", &[d]), t("action", &[k]), t("reward", &[1]), t("state_in", &[he])],
                vec![t("mu", &[l]), t("logvar", &[l]), t("state_out", &[he])],
            ),
            Role::JointEncoder => (
                vec![t("obs", &[n, d]), t("action", &[n, k]), t("reward", &[n]), t("state_in", &[he])],
                vec![t("mu", &[l]), t("logvar", &[l]), t("state_out", &[he])],
            ),
            Role::Mixer => (vec![t("obs", &[n, d])], vec![t("mixing_weights", &[n])]),
        }
    }

    /// The model entries of `role`, policies and encoders ordered by agent.
    pub fn models_of(&self, role: Role) -> Vec<&ModelEntry> {
        let mut v: Vec<&ModelEntry> = self.models.iter().filter(|m| m.role == role).collect();
        v.sort_by_key(|m| m.agent);
        v
    }

    /// Check the manifest against the contract: the model set the variant needs, sizes, and
    /// every entry's inputs and outputs.
    pub fn validate(&self, path: &Path) -> Result<()> {
        let bad = |message: String| Err(RuntimeError::Manifest { path: path.to_path_buf(), message });
        if self.format != BUNDLE_FORMAT {
            return bad(format!("format is {:?}, expected {BUNDLE_FORMAT:?}", self.format));
        }
        if self.format_version != BUNDLE_FORMAT_VERSION {
            return bad(format!(
                "format_version {} is not supported (this runtime reads version {BUNDLE_FORMAT_VERSION})",
                self.format_version
            ));
        }
        if self.n_agents == 0 || self.obs_dim == 0 || self.n_actions == 0 || self.actor_hidden == 0 {
            return bad("n_agents, obs_dim, n_actions and actor_hidden must be at least 1".into());
        }
        let mate = self.variant != Variant::None;
        if mate && (self.latent_dim == 0 || self.encoder_hidden == 0) {
            return bad(format!("variant {} needs latent_dim and encoder_hidden of at least 1", self.variant));
        }
        let want_emb = if mate { 2 * self.latent_dim } else { 0 };
        if self.embedding_dim != want_emb {
            return bad(format!(
                "embedding_dim is {}, but variant {} with latent_dim {} gives {want_emb}",
                self.embedding_dim, self.variant, self.latent_dim
            ));
        }
        if self.decentralised == (self.variant == Variant::CenMate) {
            return bad(format!("decentralised is {} for variant {}", self.decentralised, self.variant));
        }
        if mate == (self.runtime.encoder_state == EncoderState::None) {
            return bad(format!("runtime.encoder_state {:?} does not fit variant {}", self.runtime.encoder_state, self.variant));
        }
        let n = self.n_agents;
        let expected: &[(Role, usize)] = match self.variant {
            Variant::None => &[(Role::Policy, n), (Role::Encoder, 0), (Role::JointEncoder, 0), (Role::Mixer, 0)],
            Variant::IndMate => &[(Role::Policy, n), (Role::Encoder, n), (Role::JointEncoder, 0), (Role::Mixer, 0)],
            Variant::CenMate => &[(Role::Policy, n), (Role::Encoder, 0), (Role::JointEncoder, 1), (Role::Mixer, 0)],
            Variant::MixMate => &[(Role::Policy, n), (Role::Encoder, n), (Role::JointEncoder, 0), (Role::Mixer, 1)],
        };
        for &(role, count) in expected {
            let models = self.models_of(role);
            if models.len() != count {
                return bad(format!(
                    "variant {} with {n} agents needs {count} {role:?} model(s), the manifest lists {}",
                    self.variant,
                    models.len()
                ));
            }
            let per_agent = matches!(role, Role::Policy | Role::Encoder);
            for (i, m) in models.iter().enumerate() {
                if per_agent && m.agent != Some(i) {
                    return bad(format!("{role:?} models must be numbered 0..{n}; {} has agent {:?}", m.file, m.agent));
                }
                if m.file.contains('/') || m.file.contains('\\') || m.file.starts_with('.') {
                    return bad(format!("model file {:?} must be a plain file name inside the bundle", m.file));
                }
                if m.sha256.len() != 64 || !m.sha256.bytes().all(|b| b.is_ascii_hexdigit()) {
                    return bad(format!("{}: sha256 {:?} is not 64 hex digits", m.file, m.sha256));
                }
                let (inputs, outputs) = self.contract(role);
                if m.inputs != inputs {
                    return bad(format!("{}: inputs {} differ from the contract {}", m.file, describe(&m.inputs), describe(&inputs)));
                }
                if m.outputs != outputs {
                    return bad(format!("{}: outputs {} differ from the contract {}", m.file, describe(&m.outputs), describe(&outputs)));
                }
            }
        }
        Ok(())
    }
}

/// A bundle folder whose manifest was read, validated and whose files match their hashes.
/// Opening one needs no ONNX Runtime; [`crate::Team::load`] builds the sessions.
#[derive(Debug, Clone)]
pub struct Bundle {
    dir: PathBuf,
    manifest: Manifest,
}

/// Lower-case hex SHA-256 of a file.
pub fn sha256_file(path: &Path) -> Result<String> {
    let bytes = std::fs::read(path).map_err(|source| RuntimeError::Io { path: path.to_path_buf(), source })?;
    Ok(Sha256::digest(&bytes).iter().map(|b| format!("{b:02x}")).collect())
}

impl Bundle {
    /// Read `dir/manifest.json`, validate it against the contract, and verify every model's SHA-256.
    pub fn open(dir: impl AsRef<Path>) -> Result<Bundle> {
        let dir = dir.as_ref().to_path_buf();
        let path = dir.join(MANIFEST_NAME);
        let text = std::fs::read_to_string(&path).map_err(|source| RuntimeError::Io { path: path.clone(), source })?;
        let manifest: Manifest =
            serde_json::from_str(&text).map_err(|e| RuntimeError::Manifest { path: path.clone(), message: e.to_string() })?;
        manifest.validate(&path)?;
        for m in &manifest.models {
            let file = dir.join(&m.file);
            let actual = sha256_file(&file)?;
            if actual != m.sha256.to_ascii_lowercase() {
                return Err(RuntimeError::HashMismatch { path: file, expected: m.sha256.clone(), actual });
            }
        }
        Ok(Bundle { dir, manifest })
    }

    /// The bundle folder.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// The validated manifest.
    pub fn manifest(&self) -> &Manifest {
        &self.manifest
    }

    /// Path of a model file.
    pub fn file(&self, entry: &ModelEntry) -> PathBuf {
        self.dir.join(&entry.file)
    }

    /// Check that the team fits an environment with these sizes (`target` names it in errors).
    pub fn check_fits(&self, target: &str, n_agents: usize, obs_dim: usize, n_actions: usize) -> Result<()> {
        let m = &self.manifest;
        let mut problems = Vec::new();
        for (what, bundle, env) in
            [("agents", m.n_agents, n_agents), ("observation size", m.obs_dim, obs_dim), ("actions", m.n_actions, n_actions)]
        {
            if bundle != env {
                problems.push(format!("{what}: bundle {bundle}, {target} {env}"));
            }
        }
        if problems.is_empty() {
            Ok(())
        } else {
            Err(RuntimeError::DoesNotFit { bundle: self.dir.clone(), target: target.into(), message: problems.join("; ") })
        }
    }
}
