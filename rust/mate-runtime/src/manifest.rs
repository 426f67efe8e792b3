//! The bundle manifest (`manifest.json`) and the contract every model must meet.
//!
//! The contract is derived from the manifest's sizes alone (see `models/README.md`): the runtime
//! does not trust a manifest entry's own description of a model's inputs, it checks that entry
//! against the contract, and later the model against the entry.

use crate::error::{Result, RuntimeError};
use crate::onnx::{read_capped, ModelInfo, MAX_MODEL_BYTES, SUPPORTED_OPSETS};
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

    /// Check the manifest against the contract: the algorithm and opset, the model set the
    /// variant needs, sizes, and every entry's inputs and outputs.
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
        let variant_of = |algorithm: &str| match algorithm {
            "maa2c" => Some(Variant::None),
            "ind-mate" => Some(Variant::IndMate),
            "cen-mate" => Some(Variant::CenMate),
            "mix-mate" => Some(Variant::MixMate),
            _ => None,
        };
        match variant_of(&self.algorithm) {
            None => return bad(format!("algorithm {:?} is not one of maa2c, ind-mate, cen-mate, mix-mate", self.algorithm)),
            Some(v) if v != self.variant => {
                return bad(format!("algorithm {} trains variant {v}, the manifest says variant {}", self.algorithm, self.variant))
            }
            Some(_) => {}
        }
        if !SUPPORTED_OPSETS.contains(&i64::from(self.opset)) {
            return bad(format!(
                "opset {} is outside the supported range {}..={}",
                self.opset,
                SUPPORTED_OPSETS.start(),
                SUPPORTED_OPSETS.end()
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
    manifest_sha256: String,
}

/// Largest `manifest.json` read (bytes); real ones are a few KiB.
pub const MAX_MANIFEST_BYTES: u64 = 16 << 20;
/// Largest size (agents, observation, actions, widths) a manifest may declare.
pub const MAX_SIZE: usize = 1 << 20;

/// Lower-case hex SHA-256 of bytes.
pub(crate) fn sha256_hex(bytes: &[u8]) -> String {
    Sha256::digest(bytes).iter().map(|b| format!("{b:02x}")).collect()
}

/// Lower-case hex SHA-256 of a file: a regular file of at most [`MAX_MODEL_BYTES`].
pub fn sha256_file(path: &Path) -> Result<String> {
    Ok(sha256_hex(&read_capped(path, MAX_MODEL_BYTES, "model file")?))
}

/// The manifest hash written into every model (`mate.manifest_sha256`): SHA-256 of the
/// manifest's canonical JSON with each model entry's `sha256` removed (the model files hold this
/// hash, so their own hashes cannot be part of it). Canonical JSON is what Python's
/// `json.dumps(m, sort_keys=True, separators=(",", ":"), ensure_ascii=True)` writes
/// (`mate.export.manifest_sha256`), reproduced here by [`canonical_json`].
pub fn manifest_sha256(manifest: &serde_json::Value) -> String {
    let mut body = manifest.clone();
    if let Some(models) = body.get_mut("models").and_then(|m| m.as_array_mut()) {
        for m in models.iter_mut().filter_map(|m| m.as_object_mut()) {
            m.remove("sha256");
        }
    }
    let mut text = String::new();
    canonical_json(&body, &mut text);
    sha256_hex(text.as_bytes())
}

/// Python's `repr(float)`: the shortest digits that read back as `x`, in fixed notation for
/// decimal exponents -4..16 and as `1e-05` / `1.5e+16` outside.
fn python_float(x: f64, out: &mut String) {
    use std::fmt::Write;
    if x == 0.0 {
        out.push_str(if x.is_sign_negative() { "-0.0" } else { "0.0" });
        return;
    }
    // `{:e}` is Rust's shortest round-trip form: `d[.ddd]e[-]x`
    let sci = format!("{:e}", x.abs());
    let (mantissa, exp) = sci.split_once('e').unwrap_or((&sci, "0"));
    let digits: String = mantissa.chars().filter(char::is_ascii_digit).collect();
    let exp: i64 = exp.parse().unwrap_or(0);
    let decpt = exp + 1; // x = 0.d1d2... × 10^decpt
    if x < 0.0 {
        out.push('-');
    }
    if decpt <= -4 || decpt > 16 {
        out.push_str(&digits[..1]);
        if digits.len() > 1 {
            out.push('.');
            out.push_str(&digits[1..]);
        }
        let _ = write!(out, "e{}{:02}", if exp < 0 { '-' } else { '+' }, exp.abs());
    } else if decpt <= 0 {
        out.push_str("0.");
        out.extend(std::iter::repeat_n('0', (-decpt) as usize));
        out.push_str(&digits);
    } else if (decpt as usize) < digits.len() {
        out.push_str(&digits[..decpt as usize]);
        out.push('.');
        out.push_str(&digits[decpt as usize..]);
    } else {
        out.push_str(&digits);
        out.extend(std::iter::repeat_n('0', decpt as usize - digits.len()));
        out.push_str(".0");
    }
}

/// A JSON string as Python's `json.dumps(..., ensure_ascii=True)` writes it.
fn python_string(s: &str, out: &mut String) {
    use std::fmt::Write;
    out.push('"');
    for c in s.chars() {
        match c {
            '"' => out.push_str("\\\""),
            '\\' => out.push_str("\\\\"),
            '\n' => out.push_str("\\n"),
            '\r' => out.push_str("\\r"),
            '\t' => out.push_str("\\t"),
            '\u{8}' => out.push_str("\\b"),
            '\u{c}' => out.push_str("\\f"),
            c if !(' '..='~').contains(&c) => {
                let mut units = [0u16; 2];
                for u in c.encode_utf16(&mut units) {
                    let _ = write!(out, "\\u{u:04x}");
                }
            }
            c => out.push(c),
        }
    }
    out.push('"');
}

/// Canonical JSON of a value: keys sorted, no spaces, ASCII only, floats as Python prints them.
pub fn canonical_json(v: &serde_json::Value, out: &mut String) {
    use serde_json::Value;
    match v {
        Value::Null => out.push_str("null"),
        Value::Bool(b) => out.push_str(if *b { "true" } else { "false" }),
        Value::Number(n) => match (n.as_i64(), n.as_u64(), n.as_f64()) {
            (Some(i), ..) => out.push_str(&i.to_string()),
            (None, Some(u), _) => out.push_str(&u.to_string()),
            (None, None, Some(f)) => python_float(f, out),
            _ => out.push_str(&n.to_string()),
        },
        Value::String(s) => python_string(s, out),
        Value::Array(items) => {
            out.push('[');
            for (i, item) in items.iter().enumerate() {
                if i > 0 {
                    out.push(',');
                }
                canonical_json(item, out);
            }
            out.push(']');
        }
        Value::Object(map) => {
            let mut keys: Vec<&String> = map.keys().collect();
            keys.sort();
            out.push('{');
            for (i, k) in keys.into_iter().enumerate() {
                if i > 0 {
                    out.push(',');
                }
                python_string(k, out);
                out.push(':');
                canonical_json(&map[k], out);
            }
            out.push('}');
        }
    }
}

impl Bundle {
    /// Read `dir/manifest.json`, validate it against the contract, and verify every model's SHA-256.
    pub fn open(dir: impl AsRef<Path>) -> Result<Bundle> {
        let dir = dir.as_ref().to_path_buf();
        let path = dir.join(MANIFEST_NAME);
        let bytes = read_capped(&path, MAX_MANIFEST_BYTES, "manifest")?;
        let bad = |message: String| RuntimeError::Manifest { path: path.clone(), message };
        let value: serde_json::Value = serde_json::from_slice(&bytes).map_err(|e| bad(e.to_string()))?;
        let manifest: Manifest = serde_json::from_value(value.clone()).map_err(|e| bad(e.to_string()))?;
        manifest.validate(&path)?;
        for m in &manifest.models {
            let file = dir.join(&m.file);
            let actual = sha256_file(&file)?;
            if actual != m.sha256.to_ascii_lowercase() {
                return Err(RuntimeError::HashMismatch { path: file, expected: m.sha256.clone(), actual });
            }
        }
        Ok(Bundle { dir, manifest, manifest_sha256: manifest_sha256(&value) })
    }

    /// The bundle folder.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// The validated manifest.
    pub fn manifest(&self) -> &Manifest {
        &self.manifest
    }

    /// The manifest's hash as written into its models (see [`manifest_sha256`]).
    pub fn manifest_sha256(&self) -> &str {
        &self.manifest_sha256
    }

    /// The description a model file carries of itself (doc strings, `metadata_props`), read
    /// from the file without loading it in either backend, after the checks every load makes
    /// (hash, opset, no NaN weights, its metadata against the manifest).
    pub fn model_info(&self, entry: &ModelEntry) -> Result<ModelInfo> {
        let (_, _, model) = crate::model::read_checked(self, entry)?;
        Ok(ModelInfo::of(&model))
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

#[cfg(test)]
mod tests {
    use super::*;

    /// Expected values printed by Python (`json.dumps(..., sort_keys=True, separators=(",", ":"),
    /// ensure_ascii=True)` and `hashlib.sha256`) for the same input.
    #[test]
    fn canonical_json_and_manifest_hash_match_python() {
        let text: String = serde_json::from_str(
            r#""{\"b\": [1e-05, 1e+16, 1000000000000000.0, 0.0001, 123456789.125, -2.5e-300, 1.5e+300, 0.1, 100.0, -0.0, 0.3, 9223372036854775808, -7, 5e-324, 1.7976931348623157e+308], \"a\": \"\\u00e9\\u007f\\u2028\\ud83d\\ude00\\\"\\\\\\n\\t\", \"c\": {\"z\": true, \"y\": null, \"x\": false}, \"models\": [{\"sha256\": \"ab\", \"file\": \"p.onnx\"}]}""#,
        )
        .unwrap();
        let python: String = serde_json::from_str(
            r#""{\"a\":\"\\u00e9\\u007f\\u2028\\ud83d\\ude00\\\"\\\\\\n\\t\",\"b\":[1e-05,1e+16,1000000000000000.0,0.0001,123456789.125,-2.5e-300,1.5e+300,0.1,100.0,-0.0,0.3,9223372036854775808,-7,5e-324,1.7976931348623157e+308],\"c\":{\"x\":false,\"y\":null,\"z\":true},\"models\":[{\"file\":\"p.onnx\"}]}""#,
        )
        .unwrap();
        let value: serde_json::Value = serde_json::from_str(&text).unwrap();
        let mut body = value.clone();
        body["models"][0].as_object_mut().unwrap().remove("sha256");
        let mut canon = String::new();
        canonical_json(&body, &mut canon);
        assert_eq!(canon, python);
        assert_eq!(manifest_sha256(&value), "516ef0d924e420072eee176e751687dec23c7a69b4e45ad50a02e3f0f5f93eab");
        // the models' own hashes are not part of it; everything else is
        let mut other = value.clone();
        other["models"][0]["sha256"] = "cd".into();
        assert_eq!(manifest_sha256(&other), manifest_sha256(&value));
        other["b"][0] = 2e-5.into();
        assert_ne!(manifest_sha256(&other), manifest_sha256(&value));
    }
}
