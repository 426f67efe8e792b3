//! The bundle manifest (`manifest.json`) and the contract every model must meet.
//!
//! The contract is derived from the manifest's sizes alone and the tensor table of
//! `models/contract.json` ([`crate::contract`]): the runtime does not trust a manifest entry's
//! own description of a model's inputs, it checks that entry against the contract, and later the
//! model against the entry. Reading the files of a bundle is [`crate::Bundle`]'s.

use crate::contract::{contract, ShapeDim};
use crate::error::{Result, RuntimeError};
use serde::{Deserialize, Serialize};
use std::fmt;
use std::path::Path;

/// The first version of the format: every model entry carries its file's `sha256`.
pub const FORMAT_V1: u32 = 1;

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

impl Role {
    /// The name in manifests, metadata and `models/contract.json` (`policy`, `joint_encoder`, ...).
    pub fn name(self) -> &'static str {
        match self {
            Role::Policy => "policy",
            Role::Encoder => "encoder",
            Role::JointEncoder => "joint_encoder",
            Role::Mixer => "mixer",
        }
    }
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
    /// Lower-case hex SHA-256 of the file: format version 1 only (version 2 lists the hashes in
    /// `SHA256SUMS` beside the manifest, so that the manifest's bytes can be hashed into the models).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sha256: Option<String>,
}

/// `manifest.json`.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Manifest {
    /// Always `mate-team-bundle` ([`crate::Contract::format`]).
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
    /// A team of a task from a task file: that task's definition (a JSON task file of one task,
    /// `{"task": [{...}]}`), which `mate-rt` registers, so the bundle plays without the file.
    /// Absent for the built-in tasks. Covered by the manifest hash like every other field.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub task_definition: Option<serde_json::Value>,
}

impl Manifest {
    /// The inputs and outputs the contract prescribes for a model of `role`: the role's tensors
    /// of `models/contract.json` with the manifest's sizes put in for their symbols.
    pub fn contract(&self, role: Role) -> (Vec<TensorSpec>, Vec<TensorSpec>) {
        let c = contract();
        let Some(tensors) = c.tensors.get(role.name()) else { return (Vec::new(), Vec::new()) };
        let size = |symbol: &str| c.sizes.get(symbol).and_then(|field| self.size(field));
        let bind = |list: &[crate::contract::TensorTemplate]| {
            list.iter()
                .filter(|t| t.absent_when_zero.as_deref().is_none_or(|s| size(s) != Some(0)))
                .map(|t| TensorSpec {
                    name: t.name.clone(),
                    shape: t
                        .shape
                        .iter()
                        .map(|d| match d {
                            ShapeDim::Fixed(n) => Dim::Fixed(*n),
                            ShapeDim::Symbol(s) if *s == c.batch_dim => Dim::Symbol(s.clone()),
                            ShapeDim::Symbol(s) => size(s).map_or_else(|| Dim::Symbol(s.clone()), |n| Dim::Fixed(n as i64)),
                        })
                        .collect(),
                    dtype: c.dtype.clone(),
                })
                .collect()
        };
        (bind(&tensors.inputs), bind(&tensors.outputs))
    }

    /// The size a manifest field gives (`n_agents`, `obs_dim`, ...), for the symbols of the contract.
    fn size(&self, field: &str) -> Option<usize> {
        Some(match field {
            "n_agents" => self.n_agents,
            "obs_dim" => self.obs_dim,
            "n_actions" => self.n_actions,
            "actor_hidden" => self.actor_hidden,
            "encoder_hidden" => self.encoder_hidden,
            "latent_dim" => self.latent_dim,
            "embedding_dim" => self.embedding_dim,
            _ => return None,
        })
    }

    /// The model entries of `role`, policies and encoders ordered by agent.
    pub fn models_of(&self, role: Role) -> Vec<&ModelEntry> {
        let mut v: Vec<&ModelEntry> = self.models.iter().filter(|m| m.role == role).collect();
        v.sort_by_key(|m| m.agent);
        v
    }

    /// Check the manifest against the contract: the algorithm and opset, the model set the
    /// variant needs, sizes, and every entry's inputs and outputs.
    pub fn validate(&self, path: &Path) -> Result<()> {
        let bad = |message: String| Err(RuntimeError::Manifest { path: path.to_path_buf(), message });
        let c = contract();
        if self.format != c.format {
            return bad(format!("format is {:?}, expected {:?}", self.format, c.format));
        }
        if !c.readable_format_versions.contains(&self.format_version) {
            let versions: Vec<String> = c.readable_format_versions.iter().map(u32::to_string).collect();
            return bad(format!(
                "format_version {} is not supported (this runtime reads versions {})",
                self.format_version,
                versions.join(", ")
            ));
        }
        match c.algorithms.get(&self.algorithm) {
            None => {
                let known: Vec<&str> = c.algorithms.keys().map(String::as_str).collect();
                return bad(format!("algorithm {:?} is not one of {}", self.algorithm, known.join(", ")));
            }
            Some(v) if *v != self.variant.to_string() => {
                return bad(format!("algorithm {} trains variant {v}, the manifest says variant {}", self.algorithm, self.variant))
            }
            Some(_) => {}
        }
        let opsets = c.opsets.readable_range();
        if !opsets.contains(&i64::from(self.opset)) {
            return bad(format!("opset {} is outside the supported range {}..={}", self.opset, opsets.start(), opsets.end()));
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
        let sizes = [self.n_agents, self.obs_dim, self.n_actions, self.actor_hidden, self.encoder_hidden, self.latent_dim];
        if let Some(big) = sizes.iter().find(|&&x| x > MAX_SIZE) {
            return bad(format!("size {big} is larger than the limit of {MAX_SIZE}"));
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
                match (&m.sha256, self.format_version) {
                    (None, FORMAT_V1) => return bad(format!("{}: the entry has no sha256 (format_version 1 needs one)", m.file)),
                    (Some(h), FORMAT_V1) if h.len() != 64 || !h.bytes().all(|b| b.is_ascii_hexdigit()) => {
                        return bad(format!("{}: sha256 {h:?} is not 64 hex digits", m.file))
                    }
                    (Some(_), v) if v != FORMAT_V1 => {
                        return bad(format!(
                            "{}: the entry has a sha256; format_version {v} lists the hashes in {} instead",
                            m.file, c.checksums_file
                        ))
                    }
                    _ => {}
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

/// Largest size (agents, observation, actions, widths) a manifest may declare.
pub const MAX_SIZE: usize = 1 << 20;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn role_names_are_their_serde_names_and_the_contracts() {
        for role in [Role::Policy, Role::Encoder, Role::JointEncoder, Role::Mixer] {
            assert_eq!(serde_json::to_value(role).unwrap(), role.name());
            assert!(contract().tensors.contains_key(role.name()), "{role:?}");
        }
    }
}
