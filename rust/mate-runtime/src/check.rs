//! The checks every model passes whichever backend builds it, written once:
//!
//! - [`check_file`], on the decoded file before either backend sees it: the opset it imports,
//!   its stored tensors in the file itself (no external data) and finite (no NaN, no ±inf), and
//!   its own description (`metadata_props`) against the manifest;
//! - [`check_signature`], on the graph inputs and outputs a backend declares (ONNX Runtime's
//!   session, or the native backend's reading of the file): names in order, `float32`, shapes.

use crate::contract::{contract, keys};
use crate::error::{Result, RuntimeError};
use crate::manifest::{Dim, Manifest, ModelEntry, TensorSpec};
use crate::onnx;
use std::path::Path;

/// Checks made on every model file before either backend builds it: the default-domain opset
/// it imports is the manifest's `opset`, every tensor it stores is held in the file itself
/// ([`RuntimeError::ExternalData`] otherwise: a loader would resolve the external file's
/// `location` against whatever folder it runs in) and is finite (no NaN, no ±inf), and, when the file
/// describes itself (`metadata_props` of `mate export`, see `models/README.md`), that
/// description is the manifest's: task, variant, role, agent, contract version, and the manifest
/// hash `manifest_sha256` ([`crate::Bundle::manifest_sha256`]; `hash_source` says where that
/// value comes from, for the message). Files exported before models described themselves carry
/// no `mate.*` keys and pass.
pub(crate) fn check_file(
    m: &Manifest,
    (manifest_sha256, hash_source): (&str, &str),
    entry: &ModelEntry,
    path: &Path,
    proto: &onnx::pb::ModelProto,
) -> Result<()> {
    let model_err = |message: String| RuntimeError::Model { path: path.to_path_buf(), message };
    let contract_err = |message: String| RuntimeError::Contract { path: path.to_path_buf(), message };
    match onnx::default_opset(proto).map_err(model_err)? {
        None => return Err(model_err("the model imports no default-domain opset".into())),
        Some(v) if v != i64::from(m.opset) => {
            return Err(contract_err(format!("the model imports opset {v}, the manifest says {}", m.opset)))
        }
        Some(_) => {}
    }
    match onnx::check_weights(proto) {
        Ok(()) => {}
        Err(onnx::WeightProblem::External { tensor, location }) => {
            return Err(RuntimeError::ExternalData { path: path.to_path_buf(), tensor, location });
        }
        Err(onnx::WeightProblem::NonFinite(message)) => return Err(model_err(message)),
    }
    let info = onnx::ModelInfo::of(proto);
    if !info.metadata.iter().any(|(k, _)| k.starts_with("mate.")) {
        return Ok(());
    }
    let want: [(&str, Option<String>); 7] = [
        (keys::FORMAT, Some(contract().format.clone())),
        (keys::FORMAT_VERSION, Some(m.format_version.to_string())),
        (keys::TASK, Some(m.task.clone())),
        (keys::VARIANT, Some(m.variant.to_string())),
        (keys::ROLE, Some(entry.role.name().to_string())),
        (keys::AGENT, entry.agent.map(|a| a.to_string())),
        (keys::MANIFEST_SHA256, Some(manifest_sha256.to_string())),
    ];
    for (key, expected) in want {
        let got = info.get(key);
        if got != expected.as_deref() {
            let show = |v: Option<&str>| v.map_or("absent".to_string(), |v| format!("{v:?}"));
            let source = if key == keys::MANIFEST_SHA256 { hash_source } else { "the manifest gives" };
            return Err(contract_err(format!(
                "metadata {key} is {}, {source} {} (a model of another bundle?)",
                show(got),
                show(expected.as_deref())
            )));
        }
    }
    Ok(())
}

/// The element type of a declared graph input or output.
#[derive(Debug, Clone, PartialEq, Eq)]
pub(crate) enum ElemType {
    /// `float32`, the contract's only type.
    Float32,
    /// Another tensor type, as the backend names it.
    Other(String),
    /// Not a tensor at all (a sequence, a map, an undeclared type).
    NotTensor,
}

/// A graph input or output as a backend declares it.
#[derive(Debug, Clone)]
pub(crate) struct Declared {
    /// Tensor name in the graph.
    pub(crate) name: String,
    /// Element type.
    pub(crate) elem: ElemType,
    /// The declared shape; `None` for a symbolic or unknown dimension (empty when undeclared).
    pub(crate) dims: Vec<Option<i64>>,
}

fn show_dims(dims: &[Option<i64>]) -> String {
    dims.iter().map(|d| d.map_or_else(|| "batch".to_string(), |n| n.to_string())).collect::<Vec<_>>().join(", ")
}

/// The graph's declared `kind`s (`input` or `output`) against the manifest's `want`: names in
/// order, `float32`, and the shapes (a symbolic dimension where the manifest says `batch`).
/// A mismatch is a [`RuntimeError::Contract`] naming the file, the tensor and both sides.
pub(crate) fn check_signature(path: &Path, kind: &str, got: &[Declared], want: &[TensorSpec]) -> Result<()> {
    let contract = |message: String| Err(RuntimeError::Contract { path: path.to_path_buf(), message });
    let names: Vec<&str> = got.iter().map(|d| d.name.as_str()).collect();
    let want_names: Vec<&str> = want.iter().map(|s| s.name.as_str()).collect();
    if names != want_names {
        return contract(format!("{kind}s are [{}], the manifest says [{}]", names.join(", "), want_names.join(", ")));
    }
    for (declared, spec) in got.iter().zip(want) {
        match &declared.elem {
            ElemType::Float32 => {}
            ElemType::NotTensor => return contract(format!("{kind} {} is not a tensor", spec.name)),
            ElemType::Other(ty) => {
                return contract(format!("{kind} {} has element type {ty}, the manifest says float32", spec.name));
            }
        }
        let want_dims: Vec<Option<i64>> = spec.shape.iter().map(|d| if let Dim::Fixed(n) = d { Some(*n) } else { None }).collect();
        if declared.dims != want_dims {
            return contract(format!(
                "{kind} {} has shape [{}], the manifest says [{}]",
                spec.name,
                show_dims(&declared.dims),
                show_dims(&want_dims)
            ));
        }
    }
    Ok(())
}
