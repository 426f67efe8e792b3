//! A reader for the part of the ONNX protobuf format that inference needs: the graph's nodes,
//! attributes, initializers, inputs and outputs, and the default-domain opset.
//!
//! The format is protocol buffers (`onnx.proto3`); this decodes its wire format directly rather
//! than pulling in a protobuf code generator for a dozen messages. Every length and index is
//! checked: a truncated or corrupt file gives an error naming the message and the offset, never
//! a panic. Fields the runtime does not use (doc strings, metadata, training info) are skipped.

use std::fmt;

/// A decoding failure: what was being read and where.
#[derive(Debug, Clone, PartialEq, Eq)]
pub(crate) struct DecodeError(pub(crate) String);

impl fmt::Display for DecodeError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}

type Result<T> = std::result::Result<T, DecodeError>;

/// ONNX `TensorProto.DataType` codes the runtime handles.
pub(crate) const FLOAT: i32 = 1;
pub(crate) const INT64: i32 = 7;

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

/// A cursor over one message's bytes.
struct Reader<'a> {
    buf: &'a [u8],
    pos: usize,
    what: &'static str,
}

/// The payload of one field.
enum Wire<'a> {
    Varint(u64),
    Fixed64,
    Bytes(&'a [u8]),
    Fixed32(u32),
}

impl<'a> Reader<'a> {
    fn new(buf: &'a [u8], what: &'static str) -> Self {
        Reader { buf, pos: 0, what }
    }

    fn fail<T>(&self, message: &str) -> Result<T> {
        Err(DecodeError(format!("{} at byte {} of {}: {message}", self.what, self.pos, self.buf.len())))
    }

    fn varint(&mut self) -> Result<u64> {
        let mut value = 0u64;
        for shift in (0..64).step_by(7) {
            let Some(&byte) = self.buf.get(self.pos) else {
                return self.fail("truncated varint");
            };
            self.pos += 1;
            value |= u64::from(byte & 0x7f) << shift;
            if byte & 0x80 == 0 {
                return Ok(value);
            }
        }
        self.fail("varint longer than 10 bytes")
    }

    fn take(&mut self, n: usize) -> Result<&'a [u8]> {
        match self.pos.checked_add(n).filter(|&end| end <= self.buf.len()) {
            Some(end) => {
                let out = &self.buf[self.pos..end];
                self.pos = end;
                Ok(out)
            }
            None => self.fail(&format!("a field of {n} bytes runs past the end")),
        }
    }

    /// The next `(field number, payload)`, or `None` at the end of the message.
    fn field(&mut self) -> Result<Option<(u32, Wire<'a>)>> {
        if self.pos >= self.buf.len() {
            return Ok(None);
        }
        let key = self.varint()?;
        let number = u32::try_from(key >> 3).or_else(|_| self.fail("field number out of range"))?;
        let wire = match key & 7 {
            0 => Wire::Varint(self.varint()?),
            1 => {
                self.take(8)?; // no field the runtime reads is a 64-bit fixed
                Wire::Fixed64
            }
            2 => {
                let len = usize::try_from(self.varint()?).or_else(|_| self.fail("length out of range"))?;
                Wire::Bytes(self.take(len)?)
            }
            5 => Wire::Fixed32(u32::from_le_bytes(self.take(4)?.try_into().unwrap_or_default())),
            t => return self.fail(&format!("unsupported wire type {t} (field {number})")),
        };
        Ok(Some((number, wire)))
    }
}

fn bytes<'a>(w: Wire<'a>, what: &str) -> Result<&'a [u8]> {
    match w {
        Wire::Bytes(b) => Ok(b),
        _ => Err(DecodeError(format!("{what}: expected a length-delimited field"))),
    }
}

fn string(w: Wire<'_>, what: &str) -> Result<String> {
    String::from_utf8(bytes(w, what)?.to_vec()).map_err(|_| DecodeError(format!("{what}: not UTF-8")))
}

fn varint(w: Wire<'_>, what: &str) -> Result<u64> {
    match w {
        Wire::Varint(v) => Ok(v),
        _ => Err(DecodeError(format!("{what}: expected a varint"))),
    }
}

/// A repeated int64 field, packed or one value per field.
fn push_i64s(w: Wire<'_>, out: &mut Vec<i64>, what: &'static str) -> Result<()> {
    match w {
        Wire::Varint(v) => out.push(v as i64),
        Wire::Bytes(b) => {
            let mut r = Reader::new(b, what);
            while r.pos < b.len() {
                out.push(r.varint()? as i64);
            }
        }
        _ => return Err(DecodeError(format!("{what}: expected int64 values"))),
    }
    Ok(())
}

/// A repeated float field, packed or one value per field.
fn push_f32s(w: Wire<'_>, out: &mut Vec<f32>, what: &str) -> Result<()> {
    match w {
        Wire::Fixed32(v) => out.push(f32::from_bits(v)),
        Wire::Bytes(b) => {
            if b.len() % 4 != 0 {
                return Err(DecodeError(format!("{what}: packed floats of {} bytes", b.len())));
            }
            out.extend(b.chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])));
        }
        _ => return Err(DecodeError(format!("{what}: expected float values"))),
    }
    Ok(())
}

fn tensor(buf: &[u8]) -> Result<TensorProto> {
    let mut r = Reader::new(buf, "TensorProto");
    let (mut dims, mut data_type, mut name) = (Vec::new(), 0i32, String::new());
    let (mut floats, mut int64s, mut raw) = (Vec::new(), Vec::new(), None::<&[u8]>);
    let mut external = false;
    while let Some((number, w)) = r.field()? {
        match number {
            1 => push_i64s(w, &mut dims, "TensorProto.dims")?,
            2 => data_type = varint(w, "TensorProto.data_type")? as i32,
            4 => push_f32s(w, &mut floats, "TensorProto.float_data")?,
            7 => push_i64s(w, &mut int64s, "TensorProto.int64_data")?,
            8 => name = string(w, "TensorProto.name")?,
            9 => raw = Some(bytes(w, "TensorProto.raw_data")?),
            13 => external = true,
            14 => external |= varint(w, "TensorProto.data_location")? == 1,
            _ => {}
        }
    }
    let label = if name.is_empty() { "a constant tensor".to_string() } else { format!("tensor {name}") };
    if external {
        return Err(DecodeError(format!("{label} keeps its data in an external file; export single-file models")));
    }
    if dims.iter().any(|&d| d < 0) {
        return Err(DecodeError(format!("{label} has a negative dimension {dims:?}")));
    }
    let count = dims.iter().try_fold(1usize, |acc, &d| acc.checked_mul(d as usize));
    let Some(count) = count else {
        return Err(DecodeError(format!("{label}: dimensions {dims:?} overflow")));
    };
    let values = match data_type {
        FLOAT => {
            let v = match raw {
                Some(b) if b.len() % 4 == 0 && b.len() / 4 == count => {
                    b.chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect()
                }
                Some(b) => return Err(DecodeError(format!("{label}: {} bytes of raw data for {count} floats", b.len()))),
                None => floats,
            };
            TensorValues::F32(v)
        }
        INT64 => {
            let v = match raw {
                Some(b) if b.len() % 8 == 0 && b.len() / 8 == count => {
                    b.chunks_exact(8).map(|c| i64::from_le_bytes([c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7]])).collect()
                }
                Some(b) => return Err(DecodeError(format!("{label}: {} bytes of raw data for {count} int64s", b.len()))),
                None => int64s,
            };
            TensorValues::I64(v)
        }
        t => return Err(DecodeError(format!("{label} has element type {t}; only float32 (1) and int64 (7) are supported"))),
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

fn attribute(buf: &[u8]) -> Result<Attribute> {
    let mut r = Reader::new(buf, "AttributeProto");
    let mut name = String::new();
    let (mut f, mut i, mut s, mut t) = (None, None, None, None);
    let (mut floats, mut ints, mut kind) = (Vec::new(), Vec::new(), 0u64);
    while let Some((number, w)) = r.field()? {
        match number {
            1 => name = string(w, "AttributeProto.name")?,
            2 => match w {
                Wire::Fixed32(v) => f = Some(f32::from_bits(v)),
                _ => return Err(DecodeError("AttributeProto.f: expected a float".into())),
            },
            3 => i = Some(varint(w, "AttributeProto.i")? as i64),
            4 => s = Some(bytes(w, "AttributeProto.s")?.to_vec()),
            5 => t = Some(tensor(bytes(w, "AttributeProto.t")?)?),
            7 => push_f32s(w, &mut floats, "AttributeProto.floats")?,
            8 => push_i64s(w, &mut ints, "AttributeProto.ints")?,
            20 => kind = varint(w, "AttributeProto.type")?,
            _ => {} // graphs, sparse tensors, type protos: not used by the supported operators
        }
    }
    // AttributeType: FLOAT 1, INT 2, STRING 3, TENSOR 4, FLOATS 6, INTS 7; 0 = undeclared
    let value = match (kind, f, i, s, t) {
        (1, Some(v), ..) | (0, Some(v), None, None, None) => AttrValue::Float(v),
        (2, _, Some(v), ..) | (0, None, Some(v), None, None) => AttrValue::Int(v),
        (3, _, _, Some(v), _) | (0, None, None, Some(v), None) => AttrValue::Str(v),
        (4, .., Some(v)) | (0, None, None, None, Some(v)) => AttrValue::Tensor(v),
        (6, ..) => AttrValue::Floats(floats),
        (7, ..) => AttrValue::Ints(ints),
        (2, _, None, ..) => AttrValue::Int(0), // proto3 omits a zero
        (1, None, ..) => AttrValue::Float(0.0),
        (0, ..) if !floats.is_empty() => AttrValue::Floats(floats),
        (0, ..) if !ints.is_empty() => AttrValue::Ints(ints),
        _ => AttrValue::Other,
    };
    Ok(Attribute { name, value })
}

fn node(buf: &[u8]) -> Result<NodeProto> {
    let mut r = Reader::new(buf, "NodeProto");
    let mut n = NodeProto::default();
    while let Some((number, w)) = r.field()? {
        match number {
            1 => n.inputs.push(string(w, "NodeProto.input")?),
            2 => n.outputs.push(string(w, "NodeProto.output")?),
            3 => n.name = string(w, "NodeProto.name")?,
            4 => n.op_type = string(w, "NodeProto.op_type")?,
            5 => n.attributes.push(attribute(bytes(w, "NodeProto.attribute")?)?),
            7 => n.domain = string(w, "NodeProto.domain")?,
            _ => {}
        }
    }
    Ok(n)
}

fn shape(buf: &[u8]) -> Result<Vec<DimProto>> {
    let mut r = Reader::new(buf, "TensorShapeProto");
    let mut dims = Vec::new();
    while let Some((number, w)) = r.field()? {
        if number != 1 {
            continue;
        }
        let mut d = Reader::new(bytes(w, "TensorShapeProto.dim")?, "Dimension");
        let mut dim = DimProto::Unknown;
        while let Some((n, w)) = d.field()? {
            match n {
                1 => dim = DimProto::Value(varint(w, "Dimension.dim_value")? as i64),
                2 => dim = DimProto::Param(string(w, "Dimension.dim_param")?),
                _ => {}
            }
        }
        dims.push(dim);
    }
    Ok(dims)
}

fn value_info(buf: &[u8]) -> Result<ValueInfo> {
    let mut r = Reader::new(buf, "ValueInfoProto");
    let mut v = ValueInfo::default();
    while let Some((number, w)) = r.field()? {
        match number {
            1 => v.name = string(w, "ValueInfoProto.name")?,
            2 => {
                // TypeProto.tensor_type (1) → Tensor.elem_type (1), Tensor.shape (2)
                let mut t = Reader::new(bytes(w, "ValueInfoProto.type")?, "TypeProto");
                while let Some((n, w)) = t.field()? {
                    if n != 1 {
                        continue;
                    }
                    let mut tt = Reader::new(bytes(w, "TypeProto.tensor_type")?, "TypeProto.Tensor");
                    while let Some((n, w)) = tt.field()? {
                        match n {
                            1 => v.elem_type = varint(w, "TypeProto.Tensor.elem_type")? as i32,
                            2 => v.shape = Some(shape(bytes(w, "TypeProto.Tensor.shape")?)?),
                            _ => {}
                        }
                    }
                }
            }
            _ => {}
        }
    }
    Ok(v)
}

fn graph(buf: &[u8]) -> Result<GraphProto> {
    let mut r = Reader::new(buf, "GraphProto");
    let mut g = GraphProto::default();
    while let Some((number, w)) = r.field()? {
        match number {
            1 => g.nodes.push(node(bytes(w, "GraphProto.node")?)?),
            5 => g.initializers.push(tensor(bytes(w, "GraphProto.initializer")?)?),
            11 => g.inputs.push(value_info(bytes(w, "GraphProto.input")?)?),
            12 => g.outputs.push(value_info(bytes(w, "GraphProto.output")?)?),
            15 => return Err(DecodeError("the graph has sparse initializers, which are not supported".into())),
            _ => {}
        }
    }
    Ok(g)
}

/// Decode a serialised `ModelProto`.
pub(crate) fn decode_model(buf: &[u8]) -> Result<ModelProto> {
    let mut r = Reader::new(buf, "ModelProto");
    let mut m = ModelProto::default();
    let mut has_graph = false;
    while let Some((number, w)) = r.field()? {
        match number {
            7 => {
                m.graph = graph(bytes(w, "ModelProto.graph")?)?;
                has_graph = true;
            }
            8 => {
                let mut o = Reader::new(bytes(w, "ModelProto.opset_import")?, "OperatorSetIdProto");
                let (mut domain, mut version) = (String::new(), None);
                while let Some((n, w)) = o.field()? {
                    match n {
                        1 => domain = string(w, "OperatorSetIdProto.domain")?,
                        2 => version = Some(varint(w, "OperatorSetIdProto.version")? as i64),
                        _ => {}
                    }
                }
                if domain.is_empty() || domain == "ai.onnx" {
                    m.opset = version;
                }
            }
            _ => {}
        }
    }
    if !has_graph {
        return Err(DecodeError("ModelProto has no graph (not an ONNX model?)".into()));
    }
    Ok(m)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn key(number: u32, wire: u8) -> Vec<u8> {
        enc_varint(u64::from(number) << 3 | u64::from(wire))
    }
    fn enc_varint(mut v: u64) -> Vec<u8> {
        let mut out = Vec::new();
        loop {
            let byte = (v & 0x7f) as u8;
            v >>= 7;
            if v == 0 {
                out.push(byte);
                return out;
            }
            out.push(byte | 0x80);
        }
    }
    fn field_bytes(number: u32, payload: &[u8]) -> Vec<u8> {
        let mut out = key(number, 2);
        out.extend(enc_varint(payload.len() as u64));
        out.extend_from_slice(payload);
        out
    }
    fn field_varint(number: u32, v: u64) -> Vec<u8> {
        let mut out = key(number, 0);
        out.extend(enc_varint(v));
        out
    }

    fn float_tensor(name: &str, dims: &[i64], values: &[f32]) -> Vec<u8> {
        let mut t = Vec::new();
        for &d in dims {
            t.extend(field_varint(1, d as u64));
        }
        t.extend(field_varint(2, FLOAT as u64));
        t.extend(field_bytes(8, name.as_bytes()));
        let raw: Vec<u8> = values.iter().flat_map(|v| v.to_le_bytes()).collect();
        t.extend(field_bytes(9, &raw));
        t
    }

    #[test]
    fn decodes_a_hand_built_model() {
        let mut node = field_bytes(1, b"x");
        node.extend(field_bytes(1, b"w"));
        node.extend(field_bytes(2, b"y"));
        node.extend(field_bytes(4, b"MatMul"));
        let mut attr = field_bytes(1, b"alpha");
        attr.extend(key(2, 5));
        attr.extend(2.5f32.to_le_bytes());
        attr.extend(field_varint(20, 1));
        node.extend(field_bytes(5, &attr));
        let mut graph = field_bytes(1, &node);
        graph.extend(field_bytes(5, &float_tensor("w", &[2, 1], &[1.0, -2.0])));
        let mut model = field_bytes(7, &graph);
        let mut opset = field_bytes(1, b"");
        opset.extend(field_varint(2, 17));
        model.extend(field_bytes(8, &opset));

        let m = decode_model(&model).unwrap();
        assert_eq!(m.opset, Some(17));
        assert_eq!(m.graph.nodes[0].op_type, "MatMul");
        assert_eq!(m.graph.nodes[0].inputs, vec!["x", "w"]);
        assert_eq!(m.graph.nodes[0].attributes[0].value, AttrValue::Float(2.5));
        assert_eq!(m.graph.initializers[0].dims, vec![2, 1]);
        assert_eq!(m.graph.initializers[0].values, TensorValues::F32(vec![1.0, -2.0]));

        // every truncation is an error, none a panic
        for cut in 0..model.len() {
            let _ = decode_model(&model[..cut]);
        }
        assert!(decode_model(&model[..model.len() - 3]).is_err());
    }

    #[test]
    fn rejects_bad_tensors() {
        // 3 floats of raw data for dims [2, 2]
        let bad = float_tensor("w", &[2, 2], &[1.0, 2.0, 3.0]);
        let err = tensor(&bad).unwrap_err();
        assert!(err.0.contains("tensor w") && err.0.contains("12 bytes"), "{err}");
        let mut ext = float_tensor("e", &[1], &[1.0]);
        ext.extend(field_varint(14, 1));
        assert!(tensor(&ext).unwrap_err().0.contains("external"));
        assert!(decode_model(b"not onnx at all").is_err());
        assert!(decode_model(&[]).unwrap_err().0.contains("no graph"));
    }
}
