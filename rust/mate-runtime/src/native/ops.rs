//! The operators of the native backend at load: for each ONNX operator (or family), the
//! output shapes it infers and the compiled [`Op`] it becomes, or, for `Constant` and `Shape`,
//! the constant it is. [`super::plan`] walks the graph, dispatches each node here by its
//! `op_type`, folds constants and runs the compiled steps; everything an operator means is here.
//!
//! Every function checks what it reads (attributes, axes, constant operands, shapes) and returns
//! a message naming the node, never a panic.

use super::kernels::{self, Unary};
use super::proto::{AttrValue, Attribute, NodeProto, TensorValues};

/// A message naming the node, for the plan builder to wrap with the model's path.
type Result<T> = std::result::Result<T, String>;

/// What is known of a value at load.
#[derive(Debug, Clone)]
pub(super) struct Info {
    pub(super) shape: Vec<usize>,
    pub(super) konst: Option<TensorValues>,
}

impl Info {
    pub(super) fn numel(&self) -> usize {
        self.shape.iter().product()
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum BinOp {
    Add,
    Sub,
    Mul,
    Div,
}

impl BinOp {
    #[inline(always)]
    pub(super) fn f32(self, a: f32, b: f32) -> f32 {
        match self {
            BinOp::Add => a + b,
            BinOp::Sub => a - b,
            BinOp::Mul => a * b,
            BinOp::Div => a / b,
        }
    }
    pub(super) fn i64(self, a: i64, b: i64) -> Result<i64> {
        let v = match self {
            BinOp::Add => a.checked_add(b),
            BinOp::Sub => a.checked_sub(b),
            BinOp::Mul => a.checked_mul(b),
            BinOp::Div => a.checked_div(b),
        };
        v.ok_or_else(|| format!("integer {self:?} of {a} and {b} overflows or divides by zero"))
    }
}

/// How the two operands of a binary operator line up with its output.
#[derive(Debug, Clone)]
pub(super) enum Broadcast {
    Same,
    /// `b` repeats every `len` elements (a trailing-dimension row or a scalar).
    RowB(usize),
    RowA(usize),
    /// Explicit source indices for each output element.
    Index(Vec<u32>, Vec<u32>),
}

/// One compiled operator. Inputs and outputs are value ids (see [`Plan`]).
#[derive(Debug, Clone)]
pub(super) enum Op {
    /// `out = bias; out += a · b` per batch slice; `b` packed `(k, n)` or gathered per run.
    MatMul {
        m: usize,
        k: usize,
        n: usize,
        a_gather: Option<Vec<u32>>,
        b: Operand,
        bias: Option<Vec<f32>>,
        slices: Vec<(usize, usize, usize)>,
    },
    Binary(BinOp, Broadcast),
    Unary(Unary),
    Softmax {
        outer: usize,
        len: usize,
        inner: usize,
    },
    /// Output chunks of `chunk[i]` elements taken from each input in turn, `outer` times.
    Concat {
        outer: usize,
        chunks: Vec<usize>,
    },
    /// The inverse of `Concat`: one input, the outputs' chunks in turn.
    Split {
        outer: usize,
        chunks: Vec<usize>,
    },
    Copy,
    Gather(Vec<u32>),
}

/// The source index of a padding element of a packed operand.
pub(super) const PAD: u32 = u32::MAX;

/// A matrix operand of `MatMul`/`Gemm`.
#[derive(Debug, Clone)]
pub(super) enum Operand {
    /// Packed once at load, `(k, n)` per batch slice.
    Packed(Vec<f32>),
    /// Gathered from the runtime input into `(k, n)` per run.
    Runtime(Vec<u32>),
}

/// A node and what is known of its inputs at load (`None`: an omitted optional input).
pub(super) struct Inputs<'a> {
    pub(super) node: &'a NodeProto,
    pub(super) infos: Vec<Option<&'a Info>>,
}

impl<'a> Inputs<'a> {
    /// Input `i`, which the operator needs.
    pub(super) fn get(&self, i: usize) -> Result<&'a Info> {
        self.optional(i).ok_or_else(|| format!("{} node {} lacks its input {i}", self.node.op_type, self.node.name))
    }
    /// Input `i` if it is given.
    pub(super) fn optional(&self, i: usize) -> Option<&'a Info> {
        self.infos.get(i).copied().flatten()
    }
    /// How many inputs the node lists (omitted ones included).
    pub(super) fn count(&self) -> usize {
        self.infos.len()
    }
}

/// A compiled operator and the shapes of its outputs.
pub(super) type Lowered = (Op, Vec<Vec<usize>>);

pub(super) fn attr<'a>(node: &'a NodeProto, name: &str) -> Option<&'a AttrValue> {
    node.attributes.iter().find(|a: &&Attribute| a.name == name).map(|a| &a.value)
}

pub(super) fn attr_int(node: &NodeProto, name: &str, default: i64) -> Result<i64> {
    match attr(node, name) {
        None => Ok(default),
        Some(AttrValue::Int(v)) => Ok(*v),
        Some(other) => Err(format!("{} attribute {name} is {other:?}, expected an integer", node.op_type)),
    }
}

pub(super) fn attr_float(node: &NodeProto, name: &str, default: f32) -> Result<f32> {
    match attr(node, name) {
        None => Ok(default),
        Some(AttrValue::Float(v)) => Ok(*v),
        Some(other) => Err(format!("{} attribute {name} is {other:?}, expected a float", node.op_type)),
    }
}

pub(super) fn attr_ints(node: &NodeProto, name: &str) -> Result<Option<Vec<i64>>> {
    match attr(node, name) {
        None => Ok(None),
        Some(AttrValue::Ints(v)) => Ok(Some(v.clone())),
        Some(AttrValue::Int(v)) => Ok(Some(vec![*v])),
        Some(other) => Err(format!("{} attribute {name} is {other:?}, expected integers", node.op_type)),
    }
}

/// An axis in `[-rank, rank)` as an index.
pub(super) fn axis(node: &NodeProto, a: i64, rank: usize) -> Result<usize> {
    let r = rank as i64;
    if a < -r || a >= r {
        return Err(format!("{} axis {a} is out of range for rank {rank}", node.op_type));
    }
    Ok(if a < 0 { (a + r) as usize } else { a as usize })
}

pub(super) fn strides(shape: &[usize]) -> Vec<usize> {
    let mut s = vec![1; shape.len()];
    for i in (0..shape.len().saturating_sub(1)).rev() {
        s[i] = s[i + 1] * shape[i + 1];
    }
    s
}

/// Numpy broadcasting of two shapes.
pub(super) fn broadcast_shape(a: &[usize], b: &[usize]) -> Option<Vec<usize>> {
    let rank = a.len().max(b.len());
    let dim = |s: &[usize], i: usize| if i + s.len() >= rank { s[i + s.len() - rank] } else { 1 };
    (0..rank)
        .map(|i| match (dim(a, i), dim(b, i)) {
            (x, y) if x == y => Some(x),
            (1, y) => Some(y),
            (x, 1) => Some(x),
            _ => None,
        })
        .collect()
}

/// For each element of `out_shape`, the flat index of the element of `shape` broadcast onto it.
pub(super) fn broadcast_index(shape: &[usize], out_shape: &[usize]) -> Vec<u32> {
    let rank = out_shape.len();
    let src_strides = strides(shape);
    let eff: Vec<usize> = (0..rank)
        .map(|i| {
            let j = (i + shape.len()).checked_sub(rank);
            match j {
                Some(j) if shape[j] != 1 => src_strides[j],
                _ => 0,
            }
        })
        .collect();
    let total: usize = out_shape.iter().product();
    let mut idx = vec![0usize; rank];
    let mut out = Vec::with_capacity(total);
    for _ in 0..total {
        out.push(idx.iter().zip(&eff).map(|(i, s)| i * s).sum::<usize>() as u32);
        for d in (0..rank).rev() {
            idx[d] += 1;
            if idx[d] < out_shape[d] {
                break;
            }
            idx[d] = 0;
        }
    }
    out
}

/// Whether `small` broadcast onto `out` just repeats every `numel(small)` elements.
pub(super) fn is_row(small: &[usize], out: &[usize]) -> bool {
    let n: usize = small.iter().product();
    let trailing = small.iter().skip_while(|&&d| d == 1).copied().collect::<Vec<_>>();
    n == 1 || (trailing.len() <= out.len() && out[out.len() - trailing.len()..] == trailing[..])
}

pub(super) fn ints_of(info: &Info, node: &NodeProto, what: &str) -> Result<Vec<i64>> {
    match &info.konst {
        Some(TensorValues::I64(v)) => Ok(v.clone()),
        Some(TensorValues::F32(_)) => Err(format!("{} input {what} must be int64", node.op_type)),
        None => Err(format!("{} input {what} must be a constant (it is computed at run time, which is not supported)", node.op_type)),
    }
}

/// `Constant`: its value, from whichever `value*` attribute it has.
pub(super) fn constant(node: &NodeProto) -> Result<Info> {
    Ok(
        match (
            attr(node, "value"),
            attr(node, "value_float"),
            attr(node, "value_int"),
            attr(node, "value_ints"),
            attr(node, "value_floats"),
        ) {
            (Some(AttrValue::Tensor(t)), ..) => Info { shape: t.dims.iter().map(|&d| d as usize).collect(), konst: Some(t.values.clone()) },
            (_, Some(AttrValue::Float(v)), ..) => Info { shape: vec![], konst: Some(TensorValues::F32(vec![*v])) },
            (_, _, Some(AttrValue::Int(v)), ..) => Info { shape: vec![], konst: Some(TensorValues::I64(vec![*v])) },
            (_, _, _, Some(AttrValue::Ints(v)), _) => Info { shape: vec![v.len()], konst: Some(TensorValues::I64(v.clone())) },
            (_, _, _, _, Some(AttrValue::Floats(v))) => Info { shape: vec![v.len()], konst: Some(TensorValues::F32(v.clone())) },
            _ => return Err(format!("Constant node {} has no supported value attribute", node.name)),
        },
    )
}

/// `Shape` (with `start`/`end`): the input's dimensions, a constant.
pub(super) fn shape(ins: &Inputs<'_>) -> Result<Info> {
    let node = ins.node;
    let shape = &ins.get(0)?.shape;
    let r = shape.len() as i64;
    let clampi = |v: i64| if v < 0 { (v + r).max(0) } else { v.min(r) } as usize;
    let (s, e) = (clampi(attr_int(node, "start", 0)?), clampi(attr_int(node, "end", r)?));
    let dims: Vec<i64> = shape[s..e.max(s)].iter().map(|&d| d as i64).collect();
    Ok(Info { shape: vec![dims.len()], konst: Some(TensorValues::I64(dims)) })
}

/// `Identity`: a copy.
pub(super) fn identity(ins: &Inputs<'_>) -> Result<Lowered> {
    Ok((Op::Copy, vec![ins.get(0)?.shape.clone()]))
}

/// The element-wise unary operators (`Relu`, `Sigmoid`, `Tanh`, `Exp`, `Neg`, `Abs`, `Sqrt`).
pub(super) fn unary(ins: &Inputs<'_>) -> Result<Lowered> {
    let node = ins.node;
    let kind = match node.op_type.as_str() {
        "Relu" => Unary::Relu,
        "Sigmoid" => Unary::Sigmoid,
        "Tanh" => Unary::Tanh,
        "Exp" => Unary::Exp,
        "Neg" => Unary::Neg,
        "Abs" => Unary::Abs,
        _ => Unary::Sqrt,
    };
    Ok((Op::Unary(kind), vec![ins.get(0)?.shape.clone()]))
}

/// `Add`, `Sub`, `Mul`, `Div` with numpy broadcasting.
pub(super) fn binary(ins: &Inputs<'_>) -> Result<Lowered> {
    let node = ins.node;
    let bin = match node.op_type.as_str() {
        "Add" => BinOp::Add,
        "Sub" => BinOp::Sub,
        "Mul" => BinOp::Mul,
        _ => BinOp::Div,
    };
    let (a, b) = (&ins.get(0)?.shape, &ins.get(1)?.shape);
    let out =
        broadcast_shape(a, b).ok_or_else(|| format!("{} node {}: shapes {a:?} and {b:?} do not broadcast", node.op_type, node.name))?;
    let plan = if a == b {
        Broadcast::Same
    } else if *a == out && is_row(b, &out) {
        Broadcast::RowB(b.iter().product())
    } else if *b == out && is_row(a, &out) {
        Broadcast::RowA(a.iter().product())
    } else {
        Broadcast::Index(broadcast_index(a, &out), broadcast_index(b, &out))
    };
    Ok((Op::Binary(bin, plan), vec![out]))
}

/// `Softmax` over one axis (opset 13+) or over the flattened trailing axes (before 13).
pub(super) fn softmax(ins: &Inputs<'_>, opset: i64) -> Result<Lowered> {
    let node = ins.node;
    let shape = ins.get(0)?.shape.clone();
    let default = if opset >= 13 { -1 } else { 1 };
    let ax = axis(node, attr_int(node, "axis", default)?, shape.len())?;
    let outer: usize = shape[..ax].iter().product();
    let (len, inner) = if opset >= 13 { (shape[ax], shape[ax + 1..].iter().product()) } else { (shape[ax..].iter().product(), 1) };
    Ok((Op::Softmax { outer, len, inner }, vec![shape]))
}

/// `Concat` along `axis`.
pub(super) fn concat(ins: &Inputs<'_>) -> Result<Lowered> {
    let node = ins.node;
    let first = ins.get(0)?.shape.clone();
    let ax = axis(node, attr_int(node, "axis", 0)?, first.len())?;
    let mut out = first.clone();
    out[ax] = 0;
    let mut chunks = Vec::new();
    for i in 0..ins.count() {
        let s = &ins.get(i)?.shape;
        if s.len() != first.len() || s.iter().enumerate().any(|(d, &v)| d != ax && v != first[d]) {
            return Err(format!("Concat node {}: input shapes {first:?} and {s:?} differ off axis {ax}", node.name));
        }
        out[ax] += s[ax];
        chunks.push(s[ax..].iter().product());
    }
    Ok((Op::Concat { outer: first[..ax].iter().product(), chunks }, vec![out]))
}

/// `Split` along `axis`: sizes from the input (opset 13+), the attribute, or equal parts.
pub(super) fn split(ins: &Inputs<'_>) -> Result<Lowered> {
    let node = ins.node;
    let shape = ins.get(0)?.shape.clone();
    let ax = axis(node, attr_int(node, "axis", 0)?, shape.len())?;
    let k = node.outputs.len();
    let sizes: Vec<i64> = match (ins.optional(1), attr_ints(node, "split")?) {
        (Some(info), _) => ints_of(info, node, "split")?,
        (None, Some(v)) => v,
        (None, None) => {
            let n = attr_int(node, "num_outputs", k as i64)?.max(1) as usize;
            let each = shape[ax].div_ceil(n);
            (0..n).map(|i| each.min(shape[ax].saturating_sub(i * each)) as i64).collect()
        }
    };
    if sizes.len() != k || sizes.iter().any(|&s| s < 0) || sizes.iter().sum::<i64>() != shape[ax] as i64 {
        return Err(format!("Split node {}: sizes {sizes:?} do not split axis {ax} of {shape:?} into {k} outputs", node.name));
    }
    let inner: usize = shape[ax + 1..].iter().product();
    let outs = sizes
        .iter()
        .map(|&s| {
            let mut o = shape.clone();
            o[ax] = s as usize;
            o
        })
        .collect();
    Ok((Op::Split { outer: shape[..ax].iter().product(), chunks: sizes.iter().map(|&s| s as usize * inner).collect() }, outs))
}

/// `Reshape` to a constant target shape (`-1` inferred, `0` copied unless `allowzero`).
pub(super) fn reshape(ins: &Inputs<'_>) -> Result<Lowered> {
    let node = ins.node;
    let src = ins.get(0)?;
    let target = ints_of(ins.get(1)?, node, "shape")?;
    let allowzero = attr_int(node, "allowzero", 0)? != 0;
    let mut out = Vec::with_capacity(target.len());
    let mut infer = None;
    for (i, &t) in target.iter().enumerate() {
        match t {
            -1 if infer.is_none() => {
                infer = Some(i);
                out.push(1);
            }
            0 if !allowzero => {
                out.push(*src.shape.get(i).ok_or_else(|| format!("Reshape node {}: 0 at {i} copies no dimension", node.name))?)
            }
            t if t >= 0 => out.push(t as usize),
            _ => return Err(format!("Reshape node {}: invalid target shape {target:?}", node.name)),
        }
    }
    if let Some(i) = infer {
        let known: usize = out.iter().product();
        if known == 0 || src.numel() % known != 0 {
            return Err(format!("Reshape node {}: cannot reshape {:?} to {target:?}", node.name, src.shape));
        }
        out[i] = src.numel() / known;
    }
    if out.iter().product::<usize>() != src.numel() {
        return Err(format!("Reshape node {}: cannot reshape {:?} to {target:?}", node.name, src.shape));
    }
    Ok((Op::Copy, vec![out]))
}

/// `Flatten` at `axis` into two dimensions.
pub(super) fn flatten(ins: &Inputs<'_>) -> Result<Lowered> {
    let node = ins.node;
    let shape = &ins.get(0)?.shape;
    let a = attr_int(node, "axis", 1)?;
    let ax = if a == shape.len() as i64 { shape.len() } else { axis(node, a, shape.len())? };
    Ok((Op::Copy, vec![vec![shape[..ax].iter().product(), shape[ax..].iter().product()]]))
}

/// `Squeeze` and `Unsqueeze`, axes from the input (opset 13+) or the attribute.
pub(super) fn squeeze(ins: &Inputs<'_>) -> Result<Lowered> {
    let node = ins.node;
    let shape = ins.get(0)?.shape.clone();
    let axes = match (ins.optional(1), attr_ints(node, "axes")?) {
        (Some(info), _) => Some(ints_of(info, node, "axes")?),
        (None, a) => a,
    };
    let out = if node.op_type == "Squeeze" {
        match axes {
            None => shape.iter().copied().filter(|&d| d != 1).collect(),
            Some(ax) => {
                let ax: Vec<usize> = ax.iter().map(|&a| axis(node, a, shape.len())).collect::<Result<_>>()?;
                if let Some(&bad) = ax.iter().find(|&&a| shape[a] != 1) {
                    return Err(format!("Squeeze node {}: axis {bad} of {shape:?} is not 1", node.name));
                }
                shape.iter().enumerate().filter(|(i, _)| !ax.contains(i)).map(|(_, &d)| d).collect()
            }
        }
    } else {
        let ax = axes.ok_or_else(|| format!("Unsqueeze node {} has no axes", node.name))?;
        let rank = shape.len() + ax.len();
        let ax: Vec<usize> = ax.iter().map(|&a| axis(node, a, rank)).collect::<Result<_>>()?;
        let mut rest = shape.iter();
        (0..rank).map(|i| if ax.contains(&i) { 1 } else { rest.next().copied().unwrap_or(1) }).collect()
    };
    Ok((Op::Copy, vec![out]))
}

/// `Transpose` by `perm` (reversed axes by default): an index gather.
pub(super) fn transpose(ins: &Inputs<'_>) -> Result<Lowered> {
    let node = ins.node;
    let shape = ins.get(0)?.shape.clone();
    let perm: Vec<usize> = match attr_ints(node, "perm")? {
        Some(p) => p.iter().map(|&a| axis(node, a, shape.len())).collect::<Result<_>>()?,
        None => (0..shape.len()).rev().collect(),
    };
    let mut sorted = perm.clone();
    sorted.sort_unstable();
    if sorted != (0..shape.len()).collect::<Vec<_>>() {
        return Err(format!("Transpose node {}: perm {perm:?} is not a permutation", node.name));
    }
    let out: Vec<usize> = perm.iter().map(|&p| shape[p]).collect();
    let (src, dst) = (strides(&shape), strides(&out));
    let idx = (0..out.iter().product::<usize>())
        .map(|flat| perm.iter().enumerate().map(|(d, &p)| (flat / dst[d]) % out[d] * src[p]).sum::<usize>() as u32)
        .collect();
    Ok((Op::Gather(idx), vec![out]))
}

/// `Slice` with constant starts, ends, axes and steps (inputs from opset 10, attributes before): an index gather.
pub(super) fn slice(ins: &Inputs<'_>, opset: i64) -> Result<Lowered> {
    let node = ins.node;
    let shape = ins.get(0)?.shape.clone();
    let (starts, ends, axes, steps) = if opset >= 10 {
        let starts = ints_of(ins.get(1)?, node, "starts")?;
        let ends = ints_of(ins.get(2)?, node, "ends")?;
        let axes = match ins.optional(3) {
            Some(info) => ints_of(info, node, "axes")?,
            None => (0..starts.len() as i64).collect(),
        };
        let steps = match ins.optional(4) {
            Some(info) => ints_of(info, node, "steps")?,
            None => vec![1; starts.len()],
        };
        (starts, ends, axes, steps)
    } else {
        let starts = attr_ints(node, "starts")?.unwrap_or_default();
        let ends = attr_ints(node, "ends")?.unwrap_or_default();
        let axes = attr_ints(node, "axes")?.unwrap_or_else(|| (0..starts.len() as i64).collect());
        let n = starts.len();
        (starts, ends, axes, vec![1; n])
    };
    if ends.len() != starts.len() || axes.len() != starts.len() || steps.len() != starts.len() {
        return Err(format!("Slice node {}: starts, ends, axes and steps differ in length", node.name));
    }
    // per dimension: (start, step, count)
    let mut ranges: Vec<(i64, i64, usize)> = shape.iter().map(|&d| (0, 1, d)).collect();
    for i in 0..starts.len() {
        let ax = axis(node, axes[i], shape.len())?;
        let (dim, step) = (shape[ax] as i64, steps[i]);
        if step == 0 {
            return Err(format!("Slice node {}: step 0", node.name));
        }
        let fix = |v: i64, lo: i64, hi: i64| (if v < 0 { v + dim } else { v }).clamp(lo, hi);
        let (s, e) = if step > 0 {
            (fix(starts[i], 0, dim), fix(ends[i], 0, dim))
        } else {
            (fix(starts[i], -1, dim - 1), fix(ends[i], -1, dim - 1))
        };
        let count = if step > 0 { (e - s + step - 1).max(0) / step } else { (s - e - step - 1).max(0) / -step };
        ranges[ax] = (s, step, count as usize);
    }
    let out: Vec<usize> = ranges.iter().map(|r| r.2).collect();
    let (src, dst) = (strides(&shape), strides(&out));
    let idx = (0..out.iter().product::<usize>())
        .map(|flat| {
            (0..out.len()).map(|d| ((ranges[d].0 + ((flat / dst[d]) % out[d]) as i64 * ranges[d].1) as usize) * src[d]).sum::<usize>()
                as u32
        })
        .collect();
    Ok((Op::Gather(idx), vec![out]))
}

/// `Gather` of constant indices along `axis`: an index gather.
pub(super) fn gather(ins: &Inputs<'_>) -> Result<Lowered> {
    let node = ins.node;
    let shape = ins.get(0)?.shape.clone();
    let ax = axis(node, attr_int(node, "axis", 0)?, shape.len())?;
    let ind_info = ins.get(1)?;
    let indices = ints_of(ind_info, node, "indices")?;
    let dim = shape[ax] as i64;
    let indices: Vec<usize> = indices
        .iter()
        .map(|&i| {
            let j = if i < 0 { i + dim } else { i };
            if (0..dim).contains(&j) {
                Ok(j as usize)
            } else {
                Err(format!("Gather node {}: index {i} out of range for {dim}", node.name))
            }
        })
        .collect::<Result<_>>()?;
    let (outer, inner): (usize, usize) = (shape[..ax].iter().product(), shape[ax + 1..].iter().product());
    let mut out = shape[..ax].to_vec();
    out.extend(&ind_info.shape);
    out.extend(&shape[ax + 1..]);
    let mut idx = Vec::with_capacity(outer * indices.len() * inner);
    for o in 0..outer {
        for &i in &indices {
            idx.extend((0..inner).map(|x| ((o * shape[ax] + i) * inner + x) as u32));
        }
    }
    Ok((Op::Gather(idx), vec![out]))
}

/// The values of a float constant.
fn f32s(info: &Info) -> Option<Vec<f32>> {
    match &info.konst {
        Some(TensorValues::F32(v)) => Some(v.clone()),
        _ => None,
    }
}

/// `Gemm`: `alpha · A' · B' + beta · C` (`'` per `transA`/`transB`), a constant or runtime B, a
/// constant C folded into the bias.
pub(super) fn gemm(ins: &Inputs<'_>) -> Result<Lowered> {
    let node = ins.node;
    let (a_info, b_info) = (ins.get(0)?, ins.get(1)?);
    let (ta, tb) = (attr_int(node, "transA", 0)? != 0, attr_int(node, "transB", 0)? != 0);
    let (alpha, beta) = (attr_float(node, "alpha", 1.0)?, attr_float(node, "beta", 1.0)?);
    let (sa, sb) = (&a_info.shape, &b_info.shape);
    if sa.len() != 2 || sb.len() != 2 {
        return Err(format!("Gemm node {}: operands {sa:?} and {sb:?} are not matrices", node.name));
    }
    let (m, k) = if ta { (sa[1], sa[0]) } else { (sa[0], sa[1]) };
    let (kb, n) = if tb { (sb[1], sb[0]) } else { (sb[0], sb[1]) };
    if k != kb {
        return Err(format!("Gemm node {}: inner sizes {k} and {kb} differ ({sa:?}, {sb:?})", node.name));
    }
    let b_index: Vec<u32> = (0..k * n).map(|i| (if tb { (i % n) * k + i / n } else { i }) as u32).collect();
    let b_index: Vec<u32> = kernels::panel_order(k, n).iter().map(|i| i.map_or(PAD, |i| b_index[i])).collect();
    let b = match f32s(b_info) {
        Some(v) => Operand::Packed(b_index.iter().map(|&i| if i == PAD { 0.0 } else { alpha * v[i as usize] }).collect()),
        None if alpha == 1.0 => Operand::Runtime(b_index),
        None => return Err(format!("Gemm node {}: alpha {alpha} with a computed B is not supported", node.name)),
    };
    let a_gather = ta.then(|| (0..m * k).map(|i| ((i % k) * m + i / k) as u32).collect());
    let bias = match ins.optional(2) {
        None => None,
        Some(ci) => {
            let v = f32s(ci).ok_or_else(|| format!("Gemm node {}: a computed C is not supported", node.name))?;
            if broadcast_shape(&ci.shape, &[m, n]).as_deref() != Some(&[m, n][..]) {
                return Err(format!("Gemm node {}: C of shape {:?} does not broadcast to [{m}, {n}]", node.name, ci.shape));
            }
            // one row when C broadcasts over the rows (a bias), else all of (m, n)
            let rows = if ci.shape.len() < 2 || ci.shape[0] == 1 { 1 } else { m };
            Some(broadcast_index(&ci.shape, &[rows, n]).iter().map(|&i| beta * v[i as usize]).collect())
        }
    };
    Ok((Op::MatMul { m, k, n, a_gather, b, bias, slices: vec![(0, 0, 0)] }, vec![vec![m, n]]))
}

/// `MatMul` with numpy semantics: batch dimensions broadcast, 1-D operands promoted; each batch
/// slice of B packed on its own.
pub(super) fn matmul(ins: &Inputs<'_>) -> Result<Lowered> {
    let node = ins.node;
    let (a_info, b_info) = (ins.get(0)?, ins.get(1)?);
    let (mut sa, mut sb) = (a_info.shape.clone(), b_info.shape.clone());
    if sa.is_empty() || sb.is_empty() {
        return Err(format!("MatMul node {}: scalar operand", node.name));
    }
    let (a_vec, b_vec) = (sa.len() == 1, sb.len() == 1);
    if a_vec {
        sa.insert(0, 1);
    }
    if b_vec {
        sb.push(1);
    }
    let (m, k, kb, n) = (sa[sa.len() - 2], sa[sa.len() - 1], sb[sb.len() - 2], sb[sb.len() - 1]);
    if k != kb {
        return Err(format!("MatMul node {}: inner sizes {k} and {kb} differ ({:?}, {:?})", node.name, a_info.shape, b_info.shape));
    }
    let (ba, bb) = (&sa[..sa.len() - 2], &sb[..sb.len() - 2]);
    let batch =
        broadcast_shape(ba, bb).ok_or_else(|| format!("MatMul node {}: batch dimensions {ba:?} and {bb:?} do not broadcast", node.name))?;
    let (ia, ib) = (broadcast_index(ba, &batch), broadcast_index(bb, &batch));
    let slices = ia
        .iter()
        .zip(&ib)
        .enumerate()
        .map(|(s, (&x, &y))| (x as usize * m * k, y as usize * kernels::packed_len(k, n), s * m * n))
        .collect();
    // each batch slice of B packed on its own, at the same offsets
    let slice_order = kernels::panel_order(k, n);
    let order: Vec<u32> = (0..b_info.numel() / (k * n).max(1))
        .flat_map(|s| slice_order.iter().map(move |i| i.map_or(PAD, |i| (s * k * n + i) as u32)))
        .collect();
    let b = match f32s(b_info) {
        Some(v) => Operand::Packed(order.iter().map(|&i| if i == PAD { 0.0 } else { v[i as usize] }).collect()),
        None => Operand::Runtime(order),
    };
    let mut out = batch.clone();
    if !a_vec {
        out.push(m);
    }
    if !b_vec {
        out.push(n);
    }
    Ok((Op::MatMul { m, k, n, a_gather: None, b, bias: None, slices }, vec![out]))
}
