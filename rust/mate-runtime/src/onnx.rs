//! Decoding ONNX model files: the protobuf types compiled from the vendored schema
//! (`proto/onnx.proto`, by `prost-build` in `build.rs`) and what the runtime reads off a decoded
//! model before any backend sees it: the default-domain opset, NaN among the weights, and the
//! model's own description ([`ModelInfo`], `metadata_props` written by `mate export`). Comparing
//! those with the manifest is [`crate::check`]'s.
//!
//! Decoding is `prost`'s: every length is checked, strings must be UTF-8, nesting is limited,
//! and a truncated or corrupt file is an error naming the message and field, never a panic.

use prost::Message;

/// The types of `onnx.proto` (package `onnx`), generated at build time.
#[allow(missing_docs, clippy::all, clippy::pedantic, dead_code)]
pub(crate) mod pb {
    include!(concat!(env!("OUT_DIR"), "/onnx.rs"));
}

/// `TensorProto.DataType` codes the runtime reads.
pub(crate) const FLOAT: i32 = 1;
pub(crate) const INT64: i32 = 7;

/// Decode a serialised `ModelProto`; the message says what is wrong, for the caller to wrap
/// with the file's path.
pub(crate) fn decode(bytes: &[u8]) -> std::result::Result<pb::ModelProto, String> {
    let model = pb::ModelProto::decode(bytes).map_err(|e| format!("not an ONNX model ({e})"))?;
    if model.graph.is_none() {
        return Err("ModelProto has no graph (not an ONNX model?)".into());
    }
    Ok(model)
}

/// The version of the default-domain opset the model imports (`None`: it imports none). Two
/// imports of the default domain are an error, as in `onnx.checker`.
pub(crate) fn default_opset(model: &pb::ModelProto) -> std::result::Result<Option<i64>, String> {
    let mut found = None;
    for o in &model.opset_import {
        if matches!(o.domain(), "" | "ai.onnx") {
            if found.is_some() {
                return Err("the model imports the default opset twice".into());
            }
            found = Some(o.version());
        }
    }
    Ok(found)
}

/// The index of the first NaN of a float tensor, if any (tensors of other types: `None`).
pub(crate) fn first_nan(t: &pb::TensorProto) -> Option<usize> {
    if t.data_type() != FLOAT {
        return None;
    }
    match &t.raw_data {
        Some(raw) => raw.chunks_exact(4).position(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]).is_nan()),
        None => t.float_data.iter().position(|v| v.is_nan()),
    }
}

/// Every constant tensor of the main graph: initializers and `Constant` node values.
fn constants(g: &pb::GraphProto) -> impl Iterator<Item = &pb::TensorProto> {
    let attrs = g.node.iter().filter(|n| n.op_type() == "Constant").flat_map(|n| n.attribute.iter().filter_map(|a| a.t.as_ref()));
    g.initializer.iter().chain(attrs)
}

/// An error naming the first constant tensor of the graph that holds a NaN.
pub(crate) fn check_no_nan(model: &pb::ModelProto) -> std::result::Result<(), String> {
    let Some(g) = &model.graph else { return Ok(()) };
    for t in constants(g) {
        if let Some(i) = first_nan(t) {
            let name = if t.name().is_empty() { "a constant tensor".to_string() } else { format!("tensor {}", t.name()) };
            return Err(format!("{name} holds NaN (element {i}); the weights are damaged"));
        }
    }
    Ok(())
}

/// A model file's own description: what `mate export` writes into it and `mate-rt inspect` shows.
#[derive(Debug, Clone, Default, PartialEq, Eq, serde::Serialize)]
pub struct ModelInfo {
    /// `ModelProto.doc_string`.
    pub doc: String,
    /// `GraphProto.doc_string`.
    pub graph_doc: String,
    /// `producer_name producer_version`.
    pub producer: String,
    /// ONNX IR version.
    pub ir_version: i64,
    /// Default-domain opset, 0 if none is imported.
    pub opset: i64,
    /// Graph inputs (initializers excluded) and their doc strings, in order.
    pub inputs: Vec<(String, String)>,
    /// Graph outputs and their doc strings, in order.
    pub outputs: Vec<(String, String)>,
    /// `metadata_props`, in file order.
    pub metadata: Vec<(String, String)>,
}

impl ModelInfo {
    pub(crate) fn of(model: &pb::ModelProto) -> ModelInfo {
        let g = model.graph.clone().unwrap_or_default();
        let inits: std::collections::HashSet<&str> = g.initializer.iter().map(|t| t.name()).collect();
        let io = |v: &pb::ValueInfoProto| (v.name().to_string(), v.doc_string().to_string());
        ModelInfo {
            doc: model.doc_string().to_string(),
            graph_doc: g.doc_string().to_string(),
            producer: format!("{} {}", model.producer_name(), model.producer_version()).trim().to_string(),
            ir_version: model.ir_version(),
            opset: default_opset(model).ok().flatten().unwrap_or(0),
            inputs: g.input.iter().filter(|v| !inits.contains(v.name())).map(io).collect(),
            outputs: g.output.iter().map(io).collect(),
            metadata: model.metadata_props.iter().map(|p| (p.key().to_string(), p.value().to_string())).collect(),
        }
    }

    /// The value of metadata key `key`, if present.
    pub fn get(&self, key: &str) -> Option<&str> {
        self.metadata.iter().find(|(k, _)| k == key).map(|(_, v)| v.as_str())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn decode_errors_are_messages_not_panics() {
        assert!(decode(b"not onnx at all").unwrap_err().contains("not an ONNX model"));
        assert!(decode(&[]).unwrap_err().contains("no graph"));
        let bytes = std::fs::read(concat!(env!("CARGO_MANIFEST_DIR"), "/../../tests/fixtures/tiny_bundle/mix/policy_0.onnx")).unwrap();
        let model = decode(&bytes).unwrap();
        assert_eq!(default_opset(&model).unwrap(), Some(17));
        // every truncation is an error or a smaller message, never a panic
        for cut in (0..bytes.len()).step_by(97) {
            let _ = decode(&bytes[..cut]);
        }
        assert!(decode(&bytes[..bytes.len() - 3]).is_err());
        let mut twice = model.clone();
        twice.opset_import.push(pb::OperatorSetIdProto { domain: Some("ai.onnx".into()), version: Some(13) });
        assert!(default_opset(&twice).unwrap_err().contains("twice"));
    }

    #[test]
    fn nan_weights_are_found() {
        let bytes = std::fs::read(concat!(env!("CARGO_MANIFEST_DIR"), "/../../tests/fixtures/tiny_bundle/mix/policy_0.onnx")).unwrap();
        let mut model = decode(&bytes).unwrap();
        assert!(check_no_nan(&model).is_ok());
        let g = model.graph.as_mut().unwrap();
        let t = g.initializer.iter_mut().find(|t| t.data_type() == FLOAT && t.raw_data.as_ref().is_some_and(|r| r.len() >= 8)).unwrap();
        let name = t.name().to_string();
        t.raw_data.as_mut().unwrap()[4..8].copy_from_slice(&f32::NAN.to_le_bytes());
        let err = check_no_nan(&model).unwrap_err();
        assert!(err.contains(&name) && err.contains("element 1"), "{err}");
    }
}
