//! Decoding ONNX model files: the protobuf types compiled from the vendored schema
//! (`proto/onnx.proto`, by `prost-build` in `build.rs`) and what the runtime reads off a decoded
//! model before any backend sees it: the default-domain opset, external or non-finite weights, and the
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

/// Element type codes of the other floating-point tensors whose values are checked.
const FLOAT16: i32 = 10;
const DOUBLE: i32 = 11;
const BFLOAT16: i32 = 16;

/// The first value of a floating-point tensor that is not finite: its index and what it is
/// (`NaN`, `+inf` or `-inf`). Tensors of other types give `None`.
pub(crate) fn first_non_finite(t: &pb::TensorProto) -> Option<(usize, &'static str)> {
    fn first(values: impl Iterator<Item = f64>) -> Option<(usize, &'static str)> {
        values.enumerate().find_map(|(i, v)| match v {
            v if v.is_nan() => Some((i, "NaN")),
            f64::INFINITY => Some((i, "+inf")),
            f64::NEG_INFINITY => Some((i, "-inf")),
            _ => None,
        })
    }
    // float16: all exponent bits (0x7C00) set is NaN or an infinity; bfloat16 is the top half
    // of a float32
    let f16 = |bits: u16| match (bits & 0x7C00 == 0x7C00, bits & 0x03FF != 0, bits & 0x8000 != 0) {
        (false, _, _) => 0.0,
        (true, true, _) => f64::NAN,
        (true, false, false) => f64::INFINITY,
        (true, false, true) => f64::NEG_INFINITY,
    };
    let bf16 = |bits: u16| f64::from(f32::from_bits(u32::from(bits) << 16));
    let le16 = |c: &[u8]| u16::from_le_bytes([c[0], c[1]]);
    match (t.data_type(), t.raw_data.as_deref()) {
        (FLOAT, Some(r)) => first(r.chunks_exact(4).map(|c| f64::from(f32::from_le_bytes([c[0], c[1], c[2], c[3]])))),
        (FLOAT, None) => first(t.float_data.iter().map(|&v| f64::from(v))),
        (DOUBLE, Some(r)) => first(r.chunks_exact(8).map(|c| f64::from_le_bytes([c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7]]))),
        (DOUBLE, None) => first(t.double_data.iter().copied()),
        // without raw data, each float16 / bfloat16 value is the low half of an int32_data entry
        (FLOAT16, Some(r)) => first(r.chunks_exact(2).map(|c| f16(le16(c)))),
        (FLOAT16, None) => first(t.int32_data.iter().map(|&v| f16(v as u16))),
        (BFLOAT16, Some(r)) => first(r.chunks_exact(2).map(|c| bf16(le16(c)))),
        (BFLOAT16, None) => first(t.int32_data.iter().map(|&v| bf16(v as u16))),
        _ => None,
    }
}

/// Whether a tensor's data lives outside the model file (`data_location = EXTERNAL`, or any
/// `external_data` entry), and if so the `location` it names (empty if it names none).
pub(crate) fn external_location(t: &pb::TensorProto) -> Option<String> {
    let external = t.data_location() == pb::tensor_proto::DataLocation::External || !t.external_data.is_empty();
    external.then(|| t.external_data.iter().find(|e| e.key() == "location").map(|e| e.value().to_string()).unwrap_or_default())
}

/// Every tensor a model stores, wherever it is: the initializers (dense and sparse) and every
/// node attribute's tensors, in the main graph, in every subgraph (`If`, `Loop`, `Scan`
/// bodies), in the local functions and in the training graphs. Nesting is bounded by the
/// decoder's recursion limit, so the walk is too.
pub(crate) fn tensors(model: &pb::ModelProto) -> Vec<&pb::TensorProto> {
    fn sparse<'a>(s: &'a pb::SparseTensorProto, out: &mut Vec<&'a pb::TensorProto>) {
        out.extend(s.values.iter().chain(&s.indices));
    }
    fn attribute<'a>(a: &'a pb::AttributeProto, out: &mut Vec<&'a pb::TensorProto>) {
        out.extend(a.t.iter().chain(&a.tensors));
        for s in a.sparse_tensor.iter().chain(&a.sparse_tensors) {
            sparse(s, out);
        }
        for g in a.g.iter().chain(&a.graphs) {
            graph(g, out);
        }
    }
    fn nodes<'a>(ns: &'a [pb::NodeProto], out: &mut Vec<&'a pb::TensorProto>) {
        for a in ns.iter().flat_map(|n| &n.attribute) {
            attribute(a, out);
        }
    }
    fn graph<'a>(g: &'a pb::GraphProto, out: &mut Vec<&'a pb::TensorProto>) {
        out.extend(&g.initializer);
        for s in &g.sparse_initializer {
            sparse(s, out);
        }
        nodes(&g.node, out);
    }
    let mut out = Vec::new();
    if let Some(g) = &model.graph {
        graph(g, &mut out);
    }
    for f in &model.functions {
        nodes(&f.node, &mut out);
        for a in &f.attribute_proto {
            attribute(a, &mut out);
        }
    }
    for t in &model.training_info {
        for g in t.initialization.iter().chain(&t.algorithm) {
            graph(g, &mut out);
        }
    }
    out
}

/// What [`check_weights`] refuses.
#[derive(Debug, Clone, PartialEq, Eq)]
pub(crate) enum WeightProblem {
    /// A tensor whose data lives in another file.
    External {
        /// `tensor NAME`, or `a constant tensor` for one without a name.
        tensor: String,
        /// Its `external_data` `location`.
        location: String,
    },
    /// A floating-point tensor holding NaN or an infinity; the message names it.
    NonFinite(String),
}

fn label(t: &pb::TensorProto) -> String {
    if t.name().is_empty() {
        "a constant tensor".to_string()
    } else {
        format!("tensor {}", t.name())
    }
}

/// Refuse a model any of whose stored tensors keeps its data in an external file, or holds a
/// value that is not finite (NaN, +inf, -inf: damaged weights, which turn outputs into NaN or
/// make argmax meaningless). External data is looked for first: it is refused whatever it holds.
pub(crate) fn check_weights(model: &pb::ModelProto) -> std::result::Result<(), WeightProblem> {
    let all = tensors(model);
    if let Some((t, location)) = all.iter().find_map(|t| external_location(t).map(|l| (t, l))) {
        return Err(WeightProblem::External { tensor: label(t), location });
    }
    for t in all {
        if let Some((i, what)) = first_non_finite(t) {
            return Err(WeightProblem::NonFinite(format!("{} holds {what} (element {i}); the weights are damaged", label(t))));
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

    fn policy() -> pb::ModelProto {
        decode(&std::fs::read(concat!(env!("CARGO_MANIFEST_DIR"), "/../../tests/fixtures/tiny_bundle/mix/policy_0.onnx")).unwrap()).unwrap()
    }

    fn float_initializer(model: &mut pb::ModelProto) -> &mut pb::TensorProto {
        let g = model.graph.as_mut().unwrap();
        g.initializer.iter_mut().find(|t| t.data_type() == FLOAT && t.raw_data.as_ref().is_some_and(|r| r.len() >= 8)).unwrap()
    }

    #[test]
    fn non_finite_weights_are_found() {
        assert_eq!(check_weights(&policy()), Ok(()));
        for (value, what) in [(f32::NAN, "NaN"), (f32::INFINITY, "+inf"), (f32::NEG_INFINITY, "-inf")] {
            let mut model = policy();
            let t = float_initializer(&mut model);
            let name = t.name().to_string();
            t.raw_data.as_mut().unwrap()[4..8].copy_from_slice(&value.to_le_bytes());
            let Err(WeightProblem::NonFinite(err)) = check_weights(&model) else { panic!("{what} not found") };
            assert!(err.contains(&format!("tensor {name} holds {what} (element 1)")), "{err}");
        }
        // every floating-point type and both encodings (raw bytes, typed fields)
        let tensor = |data_type: i32| pb::TensorProto { name: Some("c".into()), data_type: Some(data_type), ..Default::default() };
        let cases: Vec<(pb::TensorProto, &str)> = vec![
            (pb::TensorProto { float_data: vec![1.0, f32::NEG_INFINITY], ..tensor(FLOAT) }, "-inf (element 1)"),
            (pb::TensorProto { double_data: vec![0.0, 2.0, f64::INFINITY], ..tensor(DOUBLE) }, "+inf (element 2)"),
            (pb::TensorProto { raw_data: Some(f64::NAN.to_le_bytes().to_vec()), ..tensor(DOUBLE) }, "NaN (element 0)"),
            (pb::TensorProto { raw_data: Some(vec![0x00, 0x3C, 0x00, 0x7C]), ..tensor(FLOAT16) }, "+inf (element 1)"),
            (pb::TensorProto { int32_data: vec![0xFC00], ..tensor(FLOAT16) }, "-inf (element 0)"),
            (pb::TensorProto { int32_data: vec![0x3F80, 0x7FC0], ..tensor(BFLOAT16) }, "NaN (element 1)"),
        ];
        for (t, needle) in cases {
            assert!(first_non_finite(&pb::TensorProto { float_data: vec![1.0, 65504.0], ..tensor(FLOAT) }).is_none());
            let mut model = policy();
            model.graph.as_mut().unwrap().initializer.push(t);
            let Err(WeightProblem::NonFinite(err)) = check_weights(&model) else { panic!("{needle} not found") };
            assert!(err.contains(needle), "{err}");
        }
        // a Constant node's value, inside a subgraph, is looked at too
        let mut model = policy();
        let constant = pb::NodeProto {
            op_type: Some("Constant".into()),
            attribute: vec![pb::AttributeProto {
                name: Some("value".into()),
                t: Some(pb::TensorProto { float_data: vec![f32::INFINITY], ..tensor(FLOAT) }),
                ..Default::default()
            }],
            ..Default::default()
        };
        let body = pb::GraphProto { node: vec![constant], ..Default::default() };
        let node = pb::NodeProto {
            op_type: Some("If".into()),
            attribute: vec![pb::AttributeProto { name: Some("then_branch".into()), g: Some(body), ..Default::default() }],
            ..Default::default()
        };
        model.graph.as_mut().unwrap().node.push(node);
        assert!(matches!(check_weights(&model), Err(WeightProblem::NonFinite(e)) if e.contains("tensor c holds +inf")));
    }

    #[test]
    fn external_data_is_found_before_values() {
        let mut model = policy();
        let t = float_initializer(&mut model);
        let name = t.name().to_string();
        t.raw_data = None;
        t.data_location = Some(pb::tensor_proto::DataLocation::External as i32);
        t.external_data = vec![pb::StringStringEntryProto { key: Some("location".into()), value: Some("weights.bin".into()) }];
        float_initializer_nan(&mut model);
        assert_eq!(
            check_weights(&model),
            Err(WeightProblem::External { tensor: format!("tensor {name}"), location: "weights.bin".into() })
        );
        // `external_data` alone (data_location left DEFAULT) is external too
        let mut model = policy();
        let t = float_initializer(&mut model);
        t.external_data = vec![pb::StringStringEntryProto { key: Some("location".into()), value: Some("../w".into()) }];
        assert!(matches!(check_weights(&model), Err(WeightProblem::External { location, .. }) if location == "../w"));
    }

    /// Put a NaN into the last float initializer with raw data.
    fn float_initializer_nan(model: &mut pb::ModelProto) {
        let g = model.graph.as_mut().unwrap();
        let t =
            g.initializer.iter_mut().rev().find(|t| t.data_type() == FLOAT && t.raw_data.as_ref().is_some_and(|r| r.len() >= 4)).unwrap();
        t.raw_data.as_mut().unwrap()[..4].copy_from_slice(&f32::NAN.to_le_bytes());
    }
}
