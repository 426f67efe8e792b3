//! The bundle contract as data: `models/contract.json`, compiled into the crate and parsed on
//! first use.
//!
//! That one file is the machine-readable form of the Tensors table of `models/README.md` plus
//! the bundle constants (format name and versions, file names, metadata keys, opsets). The
//! Python exporter reads the same file (through `mate._core.bundle_contract()`), so neither side
//! restates the contract: the runtime derives every model's expected inputs and outputs from it
//! ([`crate::Manifest::contract`]) and checks manifests against its constants.

use serde::Deserialize;
use std::collections::BTreeMap;
use std::ops::RangeInclusive;
use std::sync::OnceLock;

/// The text of `models/contract.json`, as compiled into this crate.
pub const CONTRACT_JSON: &str = include_str!("../../../models/contract.json");

/// `models/contract.json`.
#[derive(Debug, Clone, PartialEq, Eq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Contract {
    /// What the file is (a sentence for people).
    pub about: String,
    /// The `format` of every manifest (`mate-team-bundle`).
    pub format: String,
    /// The version `mate export` writes.
    pub format_version: u32,
    /// Every version the runtime reads.
    pub readable_format_versions: Vec<u32>,
    /// File name of the manifest inside a bundle folder.
    pub manifest_file: String,
    /// File name of the checksum list of a version-2 bundle (`sha256sum` text format).
    pub checksums_file: String,
    /// The `metadata_props` keys every exported model carries, in the order they are written
    /// (`mate.agent` only on per-agent models).
    pub metadata_keys: Vec<String>,
    /// Every training algorithm a manifest may name, and the `variant` it trains (`none` for
    /// plain MAA2C). The Python registry (`mate.config.registry.ALGORITHMS`) is tested against it.
    pub algorithms: BTreeMap<String, String>,
    /// ONNX default-domain opsets.
    pub opsets: Opsets,
    /// Element type of every tensor.
    pub dtype: String,
    /// Name of the dynamic first dimension of every tensor.
    pub batch_dim: String,
    /// Each size symbol of the tensor shapes (`N`, `D`, `2d`, ...) and the manifest field that
    /// gives its value.
    pub sizes: BTreeMap<String, String>,
    /// Per role (`policy`, `encoder`, `joint_encoder`, `mixer`): its inputs and outputs, in order.
    pub tensors: BTreeMap<String, RoleTensors>,
}

/// The ONNX opsets of the contract; ranges are inclusive `[first, last]`.
#[derive(Debug, Clone, PartialEq, Eq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Opsets {
    /// What `mate export` writes unless told otherwise.
    pub export_default: i64,
    /// What `mate export --opset` accepts.
    pub export: [i64; 2],
    /// What the runtime reads (the native backend's range; ONNX Runtime reads them all).
    pub readable: [i64; 2],
}

impl Opsets {
    /// [`Opsets::readable`] as a range.
    pub fn readable_range(&self) -> RangeInclusive<i64> {
        self.readable[0]..=self.readable[1]
    }
    /// [`Opsets::export`] as a range.
    pub fn export_range(&self) -> RangeInclusive<i64> {
        self.export[0]..=self.export[1]
    }
}

/// The inputs and outputs of one role.
#[derive(Debug, Clone, PartialEq, Eq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RoleTensors {
    /// Graph inputs, in order.
    pub inputs: Vec<TensorTemplate>,
    /// Graph outputs, in order.
    pub outputs: Vec<TensorTemplate>,
}

/// A tensor of the contract with a symbolic shape (`["batch", "N", "D"]`).
#[derive(Debug, Clone, PartialEq, Eq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TensorTemplate {
    /// Tensor name in the ONNX graph.
    pub name: String,
    /// Shape: the batch dimension, size symbols and fixed sizes.
    pub shape: Vec<ShapeDim>,
    /// A size symbol: the tensor is absent when that size is 0 (the policy's `task_embedding`
    /// without MATE).
    #[serde(default)]
    pub absent_when_zero: Option<String>,
}

/// One dimension of a [`TensorTemplate`].
#[derive(Debug, Clone, PartialEq, Eq, Deserialize)]
#[serde(untagged)]
pub enum ShapeDim {
    /// A fixed size.
    Fixed(i64),
    /// The batch dimension or a size symbol of [`Contract::sizes`].
    Symbol(String),
}

/// The parsed contract. `models/contract.json` is part of the source (tested to parse and to
/// be consistent), so a failure here is a build defect, not an input error.
pub fn contract() -> &'static Contract {
    static CONTRACT: OnceLock<Contract> = OnceLock::new();
    CONTRACT.get_or_init(|| serde_json::from_str(CONTRACT_JSON).expect("models/contract.json compiled into mate-runtime parses"))
}

/// The `metadata_props` keys `mate export` writes into every model (the names of
/// [`Contract::metadata_keys`], for code that reads one by its meaning; a test checks that the
/// two lists agree).
pub mod keys {
    /// Always `mate-team-bundle`.
    pub const FORMAT: &str = "mate.format";
    /// The contract version (`format_version` of the manifest).
    pub const FORMAT_VERSION: &str = "mate.format_version";
    /// Task id the team was trained on.
    pub const TASK: &str = "mate.task";
    /// Task-embedding variant (`none`, `ind-mate`, ...).
    pub const VARIANT: &str = "mate.variant";
    /// `policy`, `encoder`, `joint_encoder` or `mixer`.
    pub const ROLE: &str = "mate.role";
    /// Agent index (policies and per-agent encoders only).
    pub const AGENT: &str = "mate.agent";
    /// The manifest hash of the bundle the model was exported into ([`crate::Bundle::manifest_sha256`]).
    pub const MANIFEST_SHA256: &str = "mate.manifest_sha256";
    /// Every key, in the order of `models/contract.json`.
    pub const ALL: [&str; 7] = [FORMAT, FORMAT_VERSION, TASK, VARIANT, ROLE, AGENT, MANIFEST_SHA256];
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_contract_parses_and_is_consistent() {
        let c = contract();
        assert_eq!(c.format, "mate-team-bundle");
        assert!(c.readable_format_versions.contains(&c.format_version));
        assert_eq!(c.metadata_keys, keys::ALL);
        let (read, export) = (c.opsets.readable_range(), c.opsets.export_range());
        assert!(read.contains(export.start()) && read.contains(export.end()) && export.contains(&c.opsets.export_default));
        let roles: Vec<&str> = c.tensors.keys().map(String::as_str).collect();
        assert_eq!(roles, ["encoder", "joint_encoder", "mixer", "policy"]);
        // Every variant an algorithm trains is one the runtime knows, and every variant is trained.
        let mut trained: Vec<String> = c.algorithms.values().cloned().collect();
        trained.sort();
        let mut known: Vec<String> = [crate::Variant::None, crate::Variant::IndMate, crate::Variant::CenMate, crate::Variant::MixMate]
            .iter()
            .map(ToString::to_string)
            .collect();
        known.sort();
        assert_eq!(trained, known);
        for (role, t) in &c.tensors {
            for tensor in t.inputs.iter().chain(&t.outputs) {
                assert_eq!(tensor.shape.first(), Some(&ShapeDim::Symbol(c.batch_dim.clone())), "{role} {}", tensor.name);
                for d in &tensor.shape[1..] {
                    match d {
                        ShapeDim::Symbol(s) => assert!(c.sizes.contains_key(s), "{role} {}: unknown size {s}", tensor.name),
                        ShapeDim::Fixed(n) => assert!(*n >= 1, "{role} {}: size {n}", tensor.name),
                    }
                }
                if let Some(s) = &tensor.absent_when_zero {
                    assert!(c.sizes.contains_key(s), "{role} {}: unknown size {s}", tensor.name);
                }
            }
        }
    }
}
