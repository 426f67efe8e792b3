//! The part of an ONNX model the native backend compiles: the graph's nodes, attributes,
//! constant tensors, inputs and outputs, and the default-domain opset, taken from the `prost`
//! types of the decoded file ([`crate::onnx`]) into plain values with everything the plan
//! relies on checked here: tensor data sizes against their dimensions (overflow-safe), element
//! types, data held in the file (no external data, no sparse initializers). A failure is an
//! error naming the tensor, never a panic.

use crate::onnx::{self, pb};
use std::fmt;

/// A conversion failure: which tensor or field, and what is wrong.
#[derive(Debug, Clone, PartialEq, Eq)]
pub(crate) struct DecodeError(pub(crate) String);

impl fmt::Display for DecodeError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}

type Result<T> = std::result::Result<T, DecodeError>;

pub(crate) use crate::onnx::{FLOAT, INT64};

/// The values of a tensor (initializer or `Constant`).
#[derive(Debug, Clone, PartialEq)]
pub(crate) enum TensorValues {
    F32(Vec<f32>),
    I64(Vec<i64>),
}

/// A constant tensor.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct TensorProto {
    pub(crate) name: String,
    pub(crate) dims: Vec<i64>,
    pub(crate) values: TensorValues,
}

/// An attribute value.
#[derive(Debug, Clone, PartialEq)]
pub(crate) enum AttrValue {
    Float(f32),
    Int(i64),
    Str(Vec<u8>),
    Tensor(TensorProto),
    Floats(Vec<f32>),
    Ints(Vec<i64>),
    /// Graphs, sparse tensors, type protos: never used by the supported operators.
    Other,
}

/// A node attribute.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Attribute {
    pub(crate) name: String,
    pub(crate) value: AttrValue,
}

/// A graph node.
#[derive(Debug, Clone, PartialEq, Default)]
pub(crate) struct NodeProto {
    pub(crate) inputs: Vec<String>,
    pub(crate) outputs: Vec<String>,
    pub(crate) name: String,
    pub(crate) op_type: String,
    pub(crate) domain: String,
    pub(crate) attributes: Vec<Attribute>,
}

/// One dimension of a declared shape.
#[derive(Debug, Clone, PartialEq, Eq)]
pub(crate) enum DimProto {
    Value(i64),
    Param(String),
    Unknown,
}

/// A graph input or output: name, element type and shape.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub(crate) struct ValueInfo {
    pub(crate) name: String,
    /// `TensorProto.DataType`; 0 if the type is not a tensor.
    pub(crate) elem_type: i32,
    /// `None` when the shape is not declared.
    pub(crate) shape: Option<Vec<DimProto>>,
}

/// The graph.
#[derive(Debug, Clone, PartialEq, Default)]
pub(crate) struct GraphProto {
    pub(crate) nodes: Vec<NodeProto>,
    pub(crate) initializers: Vec<TensorProto>,
    pub(crate) inputs: Vec<ValueInfo>,
    pub(crate) outputs: Vec<ValueInfo>,
}

/// A model: its graph and the version of the default (`ai.onnx`) operator set.
#[derive(Debug, Clone, PartialEq, Default)]
pub(crate) struct ModelProto {
    pub(crate) graph: GraphProto,
    pub(crate) opset: Option<i64>,
}

fn f32s_le(raw: &[u8]) -> Vec<f32> {
    raw.chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect()
}

fn i64s_le(raw: &[u8]) -> Vec<i64> {
    raw.chunks_exact(8).map(|c| i64::from_le_bytes([c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7]])).collect()
}

fn tensor(t: &pb::TensorProto) -> Result<TensorProto> {
    let name = t.name().to_string();
    let label = if name.is_empty() { "a constant tensor".to_string() } else { format!("tensor {name}") };
    if t.data_location() == pb::tensor_proto::DataLocation::External || !t.external_data.is_empty() {
        return Err(DecodeError(format!("{label} keeps its data in an external file; export single-file models")));
    }
    let dims = t.dims.clone();
    if dims.iter().any(|&d| d < 0) {
        return Err(DecodeError(format!("{label} has a negative dimension {dims:?}")));
    }
    let Some(count) = dims.iter().try_fold(1usize, |acc, &d| usize::try_from(d).ok().and_then(|d| acc.checked_mul(d))) else {
        return Err(DecodeError(format!("{label}: dimensions {dims:?} overflow")));
    };
    let raw = t.raw_data.as_deref();
    // raw data of the wrong length is refused before any value is copied
    let check_raw = |b: &[u8], width: usize, what: &str| {
        if count.checked_mul(width) != Some(b.len()) {
            return Err(DecodeError(format!("{label}: {} bytes of raw data for {count} {what}", b.len())));
        }
        Ok(())
    };
    let values = match t.data_type() {
        FLOAT => TensorValues::F32(match raw {
            Some(b) => {
                check_raw(b, 4, "floats")?;
                f32s_le(b)
            }
            None => t.float_data.clone(),
        }),
        INT64 => TensorValues::I64(match raw {
            Some(b) => {
                check_raw(b, 8, "int64s")?;
                i64s_le(b)
            }
            None => t.int64_data.clone(),
        }),
        other => {
            return Err(DecodeError(format!("{label} has element type {other}; only float32 (1) and int64 (7) are supported")));
        }
    };
    let len = match &values {
        TensorValues::F32(v) => v.len(),
        TensorValues::I64(v) => v.len(),
    };
    if len != count {
        return Err(DecodeError(format!("{label} holds {len} values for dimensions {dims:?}")));
    }
    Ok(TensorProto { name, dims, values })
}

fn attribute(a: &pb::AttributeProto) -> Result<Attribute> {
    use pb::attribute_proto::AttributeType as T;
    let t = a.t.as_ref().map(tensor).transpose()?;
    // the declared type decides; undeclared (IR < 2 writers), the one value that is present
    let value = match (a.r#type(), a.f, a.i, a.s.clone(), t) {
        (T::Float, f, ..) => AttrValue::Float(f.unwrap_or(0.0)),
        (T::Int, _, i, ..) => AttrValue::Int(i.unwrap_or(0)),
        (T::String, _, _, Some(s), _) => AttrValue::Str(s),
        (T::Tensor, .., Some(t)) => AttrValue::Tensor(t),
        (T::Floats, ..) => AttrValue::Floats(a.floats.clone()),
        (T::Ints, ..) => AttrValue::Ints(a.ints.clone()),
        (T::Undefined, Some(v), None, None, None) => AttrValue::Float(v),
        (T::Undefined, None, Some(v), None, None) => AttrValue::Int(v),
        (T::Undefined, None, None, Some(v), None) => AttrValue::Str(v),
        (T::Undefined, None, None, None, Some(v)) => AttrValue::Tensor(v),
        (T::Undefined, ..) if !a.floats.is_empty() => AttrValue::Floats(a.floats.clone()),
        (T::Undefined, ..) if !a.ints.is_empty() => AttrValue::Ints(a.ints.clone()),
        _ => AttrValue::Other,
    };
    Ok(Attribute { name: a.name().to_string(), value })
}

fn node(n: &pb::NodeProto) -> Result<NodeProto> {
    Ok(NodeProto {
        inputs: n.input.clone(),
        outputs: n.output.clone(),
        name: n.name().to_string(),
        op_type: n.op_type().to_string(),
        domain: n.domain().to_string(),
        attributes: n.attribute.iter().map(attribute).collect::<Result<_>>()?,
    })
}

fn value_info(v: &pb::ValueInfoProto) -> ValueInfo {
    use pb::tensor_shape_proto::dimension::Value;
    use pb::type_proto::Value as Type;
    let mut out = ValueInfo { name: v.name().to_string(), ..ValueInfo::default() };
    if let Some(Type::TensorType(t)) = v.r#type.as_ref().and_then(|t| t.value.as_ref()) {
        out.elem_type = t.elem_type();
        out.shape = t.shape.as_ref().map(|s| {
            s.dim
                .iter()
                .map(|d| match &d.value {
                    Some(Value::DimValue(n)) => DimProto::Value(*n),
                    Some(Value::DimParam(p)) => DimProto::Param(p.clone()),
                    None => DimProto::Unknown,
                })
                .collect()
        });
    }
    out
}

/// The graph of a decoded model, ready for [`super::plan::Plan::build`].
pub(crate) fn from_onnx(model: &pb::ModelProto) -> Result<ModelProto> {
    let g = model.graph.as_ref().ok_or_else(|| DecodeError("ModelProto has no graph (not an ONNX model?)".into()))?;
    if !g.sparse_initializer.is_empty() {
        return Err(DecodeError("the graph has sparse initializers, which are not supported".into()));
    }
    let graph = GraphProto {
        nodes: g.node.iter().map(node).collect::<Result<_>>()?,
        initializers: g.initializer.iter().map(tensor).collect::<Result<_>>()?,
        inputs: g.input.iter().map(value_info).collect(),
        outputs: g.output.iter().map(value_info).collect(),
    };
    Ok(ModelProto { graph, opset: onnx::default_opset(model).map_err(DecodeError)? })
}

/// Decode a serialised model and take its graph (decoding and conversion in one; the loader
/// decodes once for both backends and calls [`from_onnx`]).
#[cfg(test)]
pub(crate) fn decode_model(bytes: &[u8]) -> Result<ModelProto> {
    from_onnx(&onnx::decode(bytes).map_err(DecodeError)?)
}

#[cfg(test)]
mod tests {
    use super::*;
    use prost::Message;

    fn float_tensor(name: &str, dims: &[i64], values: &[f32]) -> pb::TensorProto {
        pb::TensorProto {
            name: Some(name.into()),
            dims: dims.to_vec(),
            data_type: Some(FLOAT),
            raw_data: Some(values.iter().flat_map(|v| v.to_le_bytes()).collect()),
            ..Default::default()
        }
    }

    #[test]
    fn decodes_a_hand_built_model() {
        let attr = pb::AttributeProto {
            name: Some("alpha".into()),
            f: Some(2.5),
            r#type: Some(pb::attribute_proto::AttributeType::Float as i32),
            ..Default::default()
        };
        let node = pb::NodeProto {
            input: vec!["x".into(), "w".into()],
            output: vec!["y".into()],
            op_type: Some("MatMul".into()),
            attribute: vec![attr],
            ..Default::default()
        };
        let graph = pb::GraphProto { node: vec![node], initializer: vec![float_tensor("w", &[2, 1], &[1.0, -2.0])], ..Default::default() };
        let model = pb::ModelProto {
            graph: Some(graph),
            opset_import: vec![pb::OperatorSetIdProto { domain: Some(String::new()), version: Some(17) }],
            ..Default::default()
        };
        let bytes = model.encode_to_vec();
        let m = decode_model(&bytes).unwrap();
        assert_eq!(m.opset, Some(17));
        assert_eq!(m.graph.nodes[0].op_type, "MatMul");
        assert_eq!(m.graph.nodes[0].inputs, vec!["x", "w"]);
        assert_eq!(m.graph.nodes[0].attributes[0].value, AttrValue::Float(2.5));
        assert_eq!(m.graph.initializers[0].dims, vec![2, 1]);
        assert_eq!(m.graph.initializers[0].values, TensorValues::F32(vec![1.0, -2.0]));

        // every truncation is an error or a smaller model, never a panic
        for cut in 0..bytes.len() {
            let _ = decode_model(&bytes[..cut]);
        }
        assert!(decode_model(&bytes[..bytes.len() - 3]).is_err());
    }

    #[test]
    fn rejects_bad_tensors() {
        // 3 floats of raw data for dims [2, 2]
        let bad = float_tensor("w", &[2, 2], &[1.0, 2.0, 3.0]);
        let err = tensor(&bad).unwrap_err();
        assert!(err.0.contains("tensor w") && err.0.contains("12 bytes"), "{err}");
        let mut ext = float_tensor("e", &[1], &[1.0]);
        ext.data_location = Some(pb::tensor_proto::DataLocation::External as i32);
        assert!(tensor(&ext).unwrap_err().0.contains("external"));
        // dimensions whose product overflows, and raw data whose length would overflow
        let huge = float_tensor("h", &[i64::MAX, 4], &[]);
        assert!(tensor(&huge).unwrap_err().0.contains("overflow"));
        let wide = float_tensor("v", &[1 << 62], &[1.0]);
        assert!(tensor(&wide).unwrap_err().0.contains("raw data"));
        let mut f16 = float_tensor("half", &[1], &[1.0]);
        f16.data_type = Some(10);
        assert!(tensor(&f16).unwrap_err().0.contains("element type 10"));
        assert!(decode_model(b"not onnx at all").is_err());
        assert!(decode_model(&[]).unwrap_err().0.contains("no graph"));
    }
}
