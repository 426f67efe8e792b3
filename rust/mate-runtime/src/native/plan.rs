//! Turning an ONNX graph into a fixed execution plan for one batch size, and running it.
//!
//! With the batch fixed, every shape in these graphs is known at load: the plan is built by
//! walking the nodes once, inferring each output's shape, folding every node whose inputs are all
//! constants (initializers, `Constant`, `Shape` and the integer arithmetic on shapes), and
//! compiling the rest into steps on preallocated `f32` buffers. Constant matrix operands are
//! packed once, row-major `(k, n)`, for [`kernels::gemm_acc`]; layout-only operators (`Reshape`,
//! `Flatten`, `Squeeze`, `Unsqueeze`, `Identity`) become copies; `Slice`, `Transpose` and `Gather`
//! become index gathers. A run then allocates nothing.
//!
//! The operator set is what `mate export` emits (both its 2-D `Gemm` graphs and its older 3-D
//! `MatMul` graphs) plus the common element-wise operators; anything else is refused at load
//! with the operator's name, so a model either runs exactly or not at all.

use super::kernels::{self, Unary};
use super::proto::{AttrValue, Attribute, DimProto, ModelProto, NodeProto, TensorValues};
use std::collections::HashMap;

/// A message for the caller to wrap with the model's path.
pub(crate) type PlanError = String;
type Result<T> = std::result::Result<T, PlanError>;

/// What is known of a value at load.
#[derive(Debug, Clone)]
struct Info {
    shape: Vec<usize>,
    konst: Option<TensorValues>,
}

impl Info {
    fn numel(&self) -> usize {
        self.shape.iter().product()
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum BinOp {
    Add,
    Sub,
    Mul,
    Div,
}

impl BinOp {
    #[inline(always)]
    fn f32(self, a: f32, b: f32) -> f32 {
        match self {
            BinOp::Add => a + b,
            BinOp::Sub => a - b,
            BinOp::Mul => a * b,
            BinOp::Div => a / b,
        }
    }
    fn i64(self, a: i64, b: i64) -> Result<i64> {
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
enum Broadcast {
    Same,
    /// `b` repeats every `len` elements (a trailing-dimension row or a scalar).
    RowB(usize),
    RowA(usize),
    /// Explicit source indices for each output element.
    Index(Vec<u32>, Vec<u32>),
}

/// One compiled operator. Inputs and outputs are value ids (see [`Plan`]).
#[derive(Debug, Clone)]
enum Op {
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
const PAD: u32 = u32::MAX;

/// A matrix operand of `MatMul`/`Gemm`.
#[derive(Debug, Clone)]
enum Operand {
    /// Packed once at load, `(k, n)` per batch slice.
    Packed(Vec<f32>),
    /// Gathered from the runtime input into `(k, n)` per run.
    Runtime(Vec<u32>),
}

#[derive(Debug, Clone)]
struct Step {
    op: Op,
    inputs: Vec<usize>,
    outputs: Vec<usize>,
}

/// The compiled graph: every value's buffer, the steps, and the graph inputs and outputs.
#[derive(Debug)]
pub(crate) struct Plan {
    values: Vec<Vec<f32>>,
    steps: Vec<Step>,
    /// Graph inputs (in graph order): value id and name.
    pub(crate) inputs: Vec<(usize, String)>,
    pub(crate) outputs: Vec<(usize, String)>,
    /// Scratch for gathered matrix operands.
    scratch_a: Vec<f32>,
    scratch_b: Vec<f32>,
    taken: Vec<Vec<f32>>,
}

fn attr<'a>(node: &'a NodeProto, name: &str) -> Option<&'a AttrValue> {
    node.attributes.iter().find(|a: &&Attribute| a.name == name).map(|a| &a.value)
}

fn attr_int(node: &NodeProto, name: &str, default: i64) -> Result<i64> {
    match attr(node, name) {
        None => Ok(default),
        Some(AttrValue::Int(v)) => Ok(*v),
        Some(other) => Err(format!("{} attribute {name} is {other:?}, expected an integer", node.op_type)),
    }
}

fn attr_float(node: &NodeProto, name: &str, default: f32) -> Result<f32> {
    match attr(node, name) {
        None => Ok(default),
        Some(AttrValue::Float(v)) => Ok(*v),
        Some(other) => Err(format!("{} attribute {name} is {other:?}, expected a float", node.op_type)),
    }
}

fn attr_ints(node: &NodeProto, name: &str) -> Result<Option<Vec<i64>>> {
    match attr(node, name) {
        None => Ok(None),
        Some(AttrValue::Ints(v)) => Ok(Some(v.clone())),
        Some(AttrValue::Int(v)) => Ok(Some(vec![*v])),
        Some(other) => Err(format!("{} attribute {name} is {other:?}, expected integers", node.op_type)),
    }
}

/// An axis in `[-rank, rank)` as an index.
fn axis(node: &NodeProto, a: i64, rank: usize) -> Result<usize> {
    let r = rank as i64;
    if a < -r || a >= r {
        return Err(format!("{} axis {a} is out of range for rank {rank}", node.op_type));
    }
    Ok(if a < 0 { (a + r) as usize } else { a as usize })
}

fn strides(shape: &[usize]) -> Vec<usize> {
    let mut s = vec![1; shape.len()];
    for i in (0..shape.len().saturating_sub(1)).rev() {
        s[i] = s[i + 1] * shape[i + 1];
    }
    s
}

/// Numpy broadcasting of two shapes.
fn broadcast_shape(a: &[usize], b: &[usize]) -> Option<Vec<usize>> {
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
fn broadcast_index(shape: &[usize], out_shape: &[usize]) -> Vec<u32> {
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
fn is_row(small: &[usize], out: &[usize]) -> bool {
    let n: usize = small.iter().product();
    let trailing = small.iter().skip_while(|&&d| d == 1).copied().collect::<Vec<_>>();
    n == 1 || (trailing.len() <= out.len() && out[out.len() - trailing.len()..] == trailing[..])
}

fn gather_values(values: &TensorValues, idx: &[u32]) -> TensorValues {
    match values {
        TensorValues::F32(v) => TensorValues::F32(idx.iter().map(|&i| v[i as usize]).collect()),
        TensorValues::I64(v) => TensorValues::I64(idx.iter().map(|&i| v[i as usize]).collect()),
    }
}

fn ints_of(info: &Info, node: &NodeProto, what: &str) -> Result<Vec<i64>> {
    match &info.konst {
        Some(TensorValues::I64(v)) => Ok(v.clone()),
        Some(TensorValues::F32(_)) => Err(format!("{} input {what} must be int64", node.op_type)),
        None => Err(format!("{} input {what} must be a constant (it is computed at run time, which is not supported)", node.op_type)),
    }
}

/// Values one tensor may hold (index tables are `u32`; 2^28 floats are 1 GiB).
const MAX_VALUES: usize = 1 << 28;

struct Builder {
    opset: i64,
    total: usize,
    ids: HashMap<String, usize>,
    infos: Vec<Info>,
    steps: Vec<Step>,
}

impl Builder {
    fn add(&mut self, name: &str, info: Info) -> Result<usize> {
        // a corrupt or hostile shape must be an error, not an allocation failure
        let numel = info.shape.iter().try_fold(1usize, |acc, &d| acc.checked_mul(d)).filter(|&n| n <= MAX_VALUES);
        if numel.is_none() {
            return Err(format!(
                "tensor {name} of shape {:?} is larger than the native backend's limit of {MAX_VALUES} values",
                info.shape
            ));
        }
        self.total = self.total.saturating_add(numel.unwrap_or(0));
        if self.total > 4 * MAX_VALUES {
            return Err(format!("the graph needs more than {} values at this batch size", 4 * MAX_VALUES));
        }
        // one definition per tensor name, as `onnx.checker` requires: a second definition
        // would silently shadow the first for every later reader
        if self.ids.contains_key(name) {
            return Err(format!("tensor {name} is defined twice (each graph input, initializer and node output needs its own name)"));
        }
        let id = self.infos.len();
        self.infos.push(info);
        if !name.is_empty() {
            // an empty output name is an unused optional output
            self.ids.insert(name.to_string(), id);
        }
        Ok(id)
    }

    fn input(&self, node: &NodeProto, i: usize) -> Result<Option<usize>> {
        match node.inputs.get(i) {
            None => Ok(None),
            Some(name) if name.is_empty() => Ok(None),
            Some(name) => match self.ids.get(name) {
                Some(&id) => Ok(Some(id)),
                None => Err(format!("{} node {} reads {name}, which no earlier node or initializer defines", node.op_type, node.name)),
            },
        }
    }

    fn required(&self, node: &NodeProto, i: usize) -> Result<usize> {
        self.input(node, i)?.ok_or_else(|| format!("{} node {} lacks its input {i}", node.op_type, node.name))
    }

    fn node(&mut self, node: &NodeProto) -> Result<()> {
        if !(node.domain.is_empty() || node.domain == "ai.onnx") {
            return Err(format!("operator {}::{} of a custom domain is not supported", node.domain, node.op_type));
        }
        let ins: Vec<Option<usize>> = (0..node.inputs.len()).map(|i| self.input(node, i)).collect::<Result<_>>()?;
        let info = |i: usize| -> Result<&Info> {
            ins.get(i)
                .copied()
                .flatten()
                .map(|id| &self.infos[id])
                .ok_or_else(|| format!("{} node {} lacks its input {i}", node.op_type, node.name))
        };
        let op = node.op_type.as_str();
        // (op, output shapes); constants are produced directly
        let (compiled, out_shapes): (Op, Vec<Vec<usize>>) = match op {
            "Constant" => {
                let t = match (
                    attr(node, "value"),
                    attr(node, "value_float"),
                    attr(node, "value_int"),
                    attr(node, "value_ints"),
                    attr(node, "value_floats"),
                ) {
                    (Some(AttrValue::Tensor(t)), ..) => {
                        Info { shape: t.dims.iter().map(|&d| d as usize).collect(), konst: Some(t.values.clone()) }
                    }
                    (_, Some(AttrValue::Float(v)), ..) => Info { shape: vec![], konst: Some(TensorValues::F32(vec![*v])) },
                    (_, _, Some(AttrValue::Int(v)), ..) => Info { shape: vec![], konst: Some(TensorValues::I64(vec![*v])) },
                    (_, _, _, Some(AttrValue::Ints(v)), _) => Info { shape: vec![v.len()], konst: Some(TensorValues::I64(v.clone())) },
                    (_, _, _, _, Some(AttrValue::Floats(v))) => Info { shape: vec![v.len()], konst: Some(TensorValues::F32(v.clone())) },
                    _ => return Err(format!("Constant node {} has no supported value attribute", node.name)),
                };
                return self.define(node, vec![t]);
            }
            "Shape" => {
                let shape = &info(0)?.shape;
                let r = shape.len() as i64;
                let clampi = |v: i64| if v < 0 { (v + r).max(0) } else { v.min(r) } as usize;
                let (s, e) = (clampi(attr_int(node, "start", 0)?), clampi(attr_int(node, "end", r)?));
                let dims: Vec<i64> = shape[s..e.max(s)].iter().map(|&d| d as i64).collect();
                return self.define(node, vec![Info { shape: vec![dims.len()], konst: Some(TensorValues::I64(dims)) }]);
            }
            "Identity" => (Op::Copy, vec![info(0)?.shape.clone()]),
            "Relu" | "Sigmoid" | "Tanh" | "Exp" | "Neg" | "Abs" | "Sqrt" => {
                let kind = match op {
                    "Relu" => Unary::Relu,
                    "Sigmoid" => Unary::Sigmoid,
                    "Tanh" => Unary::Tanh,
                    "Exp" => Unary::Exp,
                    "Neg" => Unary::Neg,
                    "Abs" => Unary::Abs,
                    _ => Unary::Sqrt,
                };
                (Op::Unary(kind), vec![info(0)?.shape.clone()])
            }
            "Add" | "Sub" | "Mul" | "Div" => {
                let bin = match op {
                    "Add" => BinOp::Add,
                    "Sub" => BinOp::Sub,
                    "Mul" => BinOp::Mul,
                    _ => BinOp::Div,
                };
                let (a, b) = (&info(0)?.shape, &info(1)?.shape);
                let out =
                    broadcast_shape(a, b).ok_or_else(|| format!("{op} node {}: shapes {a:?} and {b:?} do not broadcast", node.name))?;
                let plan = if a == b {
                    Broadcast::Same
                } else if *a == out && is_row(b, &out) {
                    Broadcast::RowB(b.iter().product())
                } else if *b == out && is_row(a, &out) {
                    Broadcast::RowA(a.iter().product())
                } else {
                    Broadcast::Index(broadcast_index(a, &out), broadcast_index(b, &out))
                };
                (Op::Binary(bin, plan), vec![out])
            }
            "Softmax" => {
                let shape = info(0)?.shape.clone();
                let default = if self.opset >= 13 { -1 } else { 1 };
                let ax = axis(node, attr_int(node, "axis", default)?, shape.len())?;
                let outer: usize = shape[..ax].iter().product();
                let (len, inner) =
                    if self.opset >= 13 { (shape[ax], shape[ax + 1..].iter().product()) } else { (shape[ax..].iter().product(), 1) };
                (Op::Softmax { outer, len, inner }, vec![shape])
            }
            "Concat" => {
                let first = info(0)?.shape.clone();
                let ax = axis(node, attr_int(node, "axis", 0)?, first.len())?;
                let mut out = first.clone();
                out[ax] = 0;
                let mut chunks = Vec::new();
                for i in 0..ins.len() {
                    let s = &info(i)?.shape;
                    if s.len() != first.len() || s.iter().enumerate().any(|(d, &v)| d != ax && v != first[d]) {
                        return Err(format!("Concat node {}: input shapes {first:?} and {s:?} differ off axis {ax}", node.name));
                    }
                    out[ax] += s[ax];
                    chunks.push(s[ax..].iter().product());
                }
                (Op::Concat { outer: first[..ax].iter().product(), chunks }, vec![out])
            }
            "Split" => {
                let shape = info(0)?.shape.clone();
                let ax = axis(node, attr_int(node, "axis", 0)?, shape.len())?;
                let k = node.outputs.len();
                let sizes: Vec<i64> = match (self.input(node, 1)?, attr_ints(node, "split")?) {
                    (Some(id), _) => ints_of(&self.infos[id], node, "split")?,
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
                (Op::Split { outer: shape[..ax].iter().product(), chunks: sizes.iter().map(|&s| s as usize * inner).collect() }, outs)
            }
            "Reshape" => {
                let src = info(0)?;
                let target = ints_of(info(1)?, node, "shape")?;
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
                (Op::Copy, vec![out])
            }
            "Flatten" => {
                let shape = &info(0)?.shape;
                let a = attr_int(node, "axis", 1)?;
                let ax = if a == shape.len() as i64 { shape.len() } else { axis(node, a, shape.len())? };
                (Op::Copy, vec![vec![shape[..ax].iter().product(), shape[ax..].iter().product()]])
            }
            "Squeeze" | "Unsqueeze" => {
                let shape = info(0)?.shape.clone();
                let axes = match (self.input(node, 1)?, attr_ints(node, "axes")?) {
                    (Some(id), _) => Some(ints_of(&self.infos[id], node, "axes")?),
                    (None, a) => a,
                };
                let out = if op == "Squeeze" {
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
                (Op::Copy, vec![out])
            }
            "Transpose" => {
                let shape = info(0)?.shape.clone();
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
                (Op::Gather(idx), vec![out])
            }
            "Slice" => {
                let shape = info(0)?.shape.clone();
                let (starts, ends, axes, steps) = if self.opset >= 10 {
                    let starts = ints_of(info(1)?, node, "starts")?;
                    let ends = ints_of(info(2)?, node, "ends")?;
                    let axes = match self.input(node, 3)? {
                        Some(id) => ints_of(&self.infos[id], node, "axes")?,
                        None => (0..starts.len() as i64).collect(),
                    };
                    let steps = match self.input(node, 4)? {
                        Some(id) => ints_of(&self.infos[id], node, "steps")?,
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
                        (0..out.len())
                            .map(|d| ((ranges[d].0 + ((flat / dst[d]) % out[d]) as i64 * ranges[d].1) as usize) * src[d])
                            .sum::<usize>() as u32
                    })
                    .collect();
                (Op::Gather(idx), vec![out])
            }
            "Gather" => {
                let shape = info(0)?.shape.clone();
                let ax = axis(node, attr_int(node, "axis", 0)?, shape.len())?;
                let ind_info = info(1)?;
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
                (Op::Gather(idx), vec![out])
            }
            "MatMul" | "Gemm" => self.matmul(node, &ins)?,
            other => {
                return Err(format!(
                    "operator {other} (node {}) is not supported by the native backend; use the onnxruntime backend",
                    node.name
                ))
            }
        };
        if out_shapes.len() != node.outputs.len() {
            return Err(format!("{op} node {} has {} outputs, expected {}", node.name, node.outputs.len(), out_shapes.len()));
        }
        if matches!(compiled, Op::Copy) && out_shapes[0].iter().product::<usize>() != info(0)?.numel() {
            return Err(format!(
                "{op} node {}: output shape {:?} does not hold the input's {:?}",
                node.name,
                out_shapes[0],
                info(0)?.shape
            ));
        }
        let inputs: Vec<usize> = ins.iter().flatten().copied().collect();
        let all_const = inputs.iter().all(|&id| self.infos[id].konst.is_some());
        if all_const {
            let outs = self.fold(&compiled, node, &ins, &out_shapes)?;
            let infos = out_shapes.into_iter().zip(outs).map(|(shape, v)| Info { shape, konst: Some(v) }).collect();
            return self.define(node, infos);
        }
        // shape-only operands (Reshape's shape, Split's sizes, ...) are not runtime inputs
        let data_inputs: Vec<usize> = match (&compiled, op) {
            (_, "Reshape" | "Squeeze" | "Unsqueeze" | "Split" | "Slice" | "Gather") => vec![ins[0].unwrap_or_default()],
            (Op::MatMul { .. }, _) => self.matmul_runtime_inputs(node)?,
            _ => inputs,
        };
        for &id in &data_inputs {
            if matches!(self.infos[id].konst, Some(TensorValues::I64(_))) {
                return Err(format!("{op} node {} computes on integers at run time, which is not supported", node.name));
            }
        }
        let infos: Vec<Info> = out_shapes.into_iter().map(|shape| Info { shape, konst: None }).collect();
        let first = self.infos.len();
        self.define(node, infos)?;
        self.steps.push(Step { op: compiled, inputs: data_inputs, outputs: (first..first + node.outputs.len()).collect() });
        Ok(())
    }

    fn define(&mut self, node: &NodeProto, infos: Vec<Info>) -> Result<()> {
        if infos.len() != node.outputs.len() {
            return Err(format!("{} node {} has {} outputs, expected {}", node.op_type, node.name, node.outputs.len(), infos.len()));
        }
        for (name, info) in node.outputs.iter().zip(infos) {
            self.add(name, info)?;
        }
        Ok(())
    }

    /// The runtime inputs of a compiled `MatMul`/`Gemm`: `a`, then `b` unless packed, then `c`
    /// never (folded into the bias).
    fn matmul_runtime_inputs(&self, node: &NodeProto) -> Result<Vec<usize>> {
        let a = self.required(node, 0)?;
        let b = self.required(node, 1)?;
        Ok(if self.infos[b].konst.is_some() { vec![a] } else { vec![a, b] })
    }

    fn matmul(&self, node: &NodeProto, ins: &[Option<usize>]) -> Result<(Op, Vec<Vec<usize>>)> {
        let gemm = node.op_type == "Gemm";
        let a_info = &self.infos[self.required(node, 0)?];
        let b_info = &self.infos[self.required(node, 1)?];
        let f32s = |i: &Info| match &i.konst {
            Some(TensorValues::F32(v)) => Some(v.clone()),
            _ => None,
        };
        if gemm {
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
            let bias = match ins.get(2).copied().flatten() {
                None => None,
                Some(c) => {
                    let ci = &self.infos[c];
                    let v = f32s(ci).ok_or_else(|| format!("Gemm node {}: a computed C is not supported", node.name))?;
                    if broadcast_shape(&ci.shape, &[m, n]).as_deref() != Some(&[m, n][..]) {
                        return Err(format!("Gemm node {}: C of shape {:?} does not broadcast to [{m}, {n}]", node.name, ci.shape));
                    }
                    // one row when C broadcasts over the rows (a bias), else all of (m, n)
                    let rows = if ci.shape.len() < 2 || ci.shape[0] == 1 { 1 } else { m };
                    Some(broadcast_index(&ci.shape, &[rows, n]).iter().map(|&i| beta * v[i as usize]).collect())
                }
            };
            return Ok((Op::MatMul { m, k, n, a_gather, b, bias, slices: vec![(0, 0, 0)] }, vec![vec![m, n]]));
        }
        // MatMul: numpy semantics, batch dimensions broadcast, 1-D operands promoted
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
        let batch = broadcast_shape(ba, bb)
            .ok_or_else(|| format!("MatMul node {}: batch dimensions {ba:?} and {bb:?} do not broadcast", node.name))?;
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

    /// Evaluate a node whose inputs are all constants.
    fn fold(&self, op: &Op, node: &NodeProto, ins: &[Option<usize>], out_shapes: &[Vec<usize>]) -> Result<Vec<TensorValues>> {
        let konst = |i: usize| ins.get(i).copied().flatten().and_then(|id| self.infos[id].konst.as_ref());
        let Some(first) = konst(0) else {
            return Err(format!("{} node {} has no input", node.op_type, node.name));
        };
        match (op, first) {
            (Op::Copy, v) => Ok(vec![v.clone()]),
            (Op::Gather(idx), v) => Ok(vec![gather_values(v, idx)]),
            (Op::Binary(bin, _), TensorValues::I64(a)) => {
                let Some(TensorValues::I64(b)) = konst(1) else {
                    return Err(format!("{} node {}: mixed integer and float operands", node.op_type, node.name));
                };
                let (sa, sb) = (&self.infos[ins[0].unwrap_or_default()].shape, &self.infos[ins[1].unwrap_or_default()].shape);
                let (ia, ib) = (broadcast_index(sa, &out_shapes[0]), broadcast_index(sb, &out_shapes[0]));
                let v = ia.iter().zip(&ib).map(|(&x, &y)| bin.i64(a[x as usize], b[y as usize])).collect::<Result<_>>()?;
                Ok(vec![TensorValues::I64(v)])
            }
            (Op::Concat { outer, chunks }, TensorValues::I64(_)) => {
                let mut out = Vec::new();
                for o in 0..*outer {
                    for (i, &c) in chunks.iter().enumerate() {
                        match konst(i) {
                            Some(TensorValues::I64(v)) => out.extend_from_slice(&v[o * c..(o + 1) * c]),
                            _ => return Err(format!("Concat node {}: mixed integer and float inputs", node.name)),
                        }
                    }
                }
                Ok(vec![TensorValues::I64(out)])
            }
            (_, TensorValues::I64(_)) => Err(format!("{} node {} on integers is not supported", node.op_type, node.name)),
            (_, TensorValues::F32(_)) => {
                // float constants: run the compiled step once on them
                let mut values: Vec<Vec<f32>> = Vec::new();
                let mut inputs = Vec::new();
                for &id in ins.iter().flatten() {
                    match &self.infos[id].konst {
                        Some(TensorValues::F32(v)) => {
                            inputs.push(values.len());
                            values.push(v.clone());
                        }
                        _ if matches!(op, Op::Split { .. }) => {}
                        _ => return Err(format!("{} node {}: mixed integer and float inputs", node.op_type, node.name)),
                    }
                }
                let inputs = if matches!(op, Op::MatMul { b: Operand::Packed(_), .. }) { vec![inputs[0]] } else { inputs };
                let outputs: Vec<usize> = (0..out_shapes.len()).map(|i| values.len() + i).collect();
                values.extend(out_shapes.iter().map(|s| vec![0.0; s.iter().product()]));
                let step = Step { op: op.clone(), inputs, outputs: outputs.clone() };
                let mut plan = Plan {
                    values,
                    steps: vec![step],
                    inputs: vec![],
                    outputs: vec![],
                    scratch_a: vec![],
                    scratch_b: vec![],
                    taken: vec![],
                };
                plan.execute();
                Ok(outputs.iter().map(|&o| TensorValues::F32(std::mem::take(&mut plan.values[o]))).collect())
            }
        }
    }
}

/// Declared input shape with the batch parameter bound.
fn bind_shape(dims: &[DimProto], batch: usize, name: &str) -> Result<Vec<usize>> {
    dims.iter()
        .map(|d| match d {
            DimProto::Value(v) if *v >= 0 => Ok(*v as usize),
            DimProto::Param(_) => Ok(batch),
            _ => Err(format!("input {name} has an undeclared dimension; the native backend needs every size but the batch")),
        })
        .collect()
}

impl Plan {
    /// Compile `model` for inputs whose symbolic dimensions are `batch`.
    pub(crate) fn build(model: &ModelProto, batch: usize) -> Result<Plan> {
        let opset = model.opset.ok_or("the model imports no default-domain opset")?;
        let r = crate::contract::contract().opsets.readable_range();
        if !r.contains(&opset) {
            return Err(format!("opset {opset} is outside the supported range {}..={}", r.start(), r.end()));
        }
        let g = &model.graph;
        let mut b = Builder { opset, total: 0, ids: HashMap::new(), infos: Vec::new(), steps: Vec::new() };
        for t in &g.initializers {
            let shape = t.dims.iter().map(|&d| d as usize).collect();
            b.add(&t.name, Info { shape, konst: Some(t.values.clone()) })?;
        }
        let mut inputs = Vec::new();
        let initializers: std::collections::HashSet<&str> = g.initializers.iter().map(|t| t.name.as_str()).collect();
        for vi in &g.inputs {
            if initializers.contains(vi.name.as_str()) {
                continue; // an initializer listed as an input (IR < 4)
            }
            if vi.elem_type != super::proto::FLOAT {
                return Err(format!("input {} has element type {}, expected float32", vi.name, vi.elem_type));
            }
            let dims = vi.shape.as_ref().ok_or_else(|| format!("input {} has no declared shape", vi.name))?;
            let shape = bind_shape(dims, batch, &vi.name)?;
            let id = b.add(&vi.name, Info { shape, konst: None })?;
            inputs.push((id, vi.name.clone()));
        }
        for node in &g.nodes {
            b.node(node).map_err(|e| if e.contains(&node.op_type) { e } else { format!("{} node {}: {e}", node.op_type, node.name) })?;
        }
        let values: Vec<Vec<f32>> = b
            .infos
            .iter()
            .map(|i| match &i.konst {
                Some(TensorValues::F32(v)) => v.clone(),
                Some(TensorValues::I64(_)) => Vec::new(),
                None => vec![0.0; i.numel()],
            })
            .collect();
        let mut outputs = Vec::new();
        for vi in &g.outputs {
            let id = *b.ids.get(&vi.name).ok_or_else(|| format!("output {} is not computed by the graph", vi.name))?;
            if matches!(b.infos[id].konst, Some(TensorValues::I64(_))) {
                return Err(format!("output {} is an integer tensor", vi.name));
            }
            outputs.push((id, vi.name.clone()));
        }
        let max_b = b.steps.iter().filter_map(|s| match &s.op {
            Op::MatMul { k, n, b: Operand::Runtime(_), .. } => Some(kernels::packed_len(*k, *n)),
            _ => None,
        });
        let max_a = b.steps.iter().filter_map(|s| match &s.op {
            Op::MatMul { m, k, a_gather: Some(_), .. } => Some(m * k),
            _ => None,
        });
        let (sa, sb) = (max_a.max().unwrap_or(0), max_b.max().unwrap_or(0));
        Ok(Plan { values, steps: b.steps, inputs, outputs, scratch_a: vec![0.0; sa], scratch_b: vec![0.0; sb], taken: Vec::new() })
    }

    /// Shape-checked in the caller; the number of values each graph input and output holds.
    pub(crate) fn len_of(&self, id: usize) -> usize {
        self.values[id].len()
    }

    /// Copy `data` into graph input `i`.
    pub(crate) fn set_input(&mut self, i: usize, data: &[f32]) {
        let id = self.inputs[i].0;
        self.values[id].copy_from_slice(data);
    }

    /// Graph output `i` after [`Plan::execute`].
    pub(crate) fn output(&self, i: usize) -> &[f32] {
        &self.values[self.outputs[i].0]
    }

    /// Run every step.
    pub(crate) fn execute(&mut self) {
        for s in 0..self.steps.len() {
            let step = &self.steps[s];
            self.taken.clear();
            for &o in &step.outputs {
                self.taken.push(std::mem::take(&mut self.values[o]));
            }
            run_step(step, &self.values, &mut self.taken, &mut self.scratch_a, &mut self.scratch_b);
            for (&o, v) in step.outputs.iter().zip(self.taken.drain(..)) {
                self.values[o] = v;
            }
        }
    }
}

fn run_step(step: &Step, values: &[Vec<f32>], outs: &mut [Vec<f32>], scratch_a: &mut [f32], scratch_b: &mut [f32]) {
    let input = |i: usize| values[step.inputs[i]].as_slice();
    match &step.op {
        Op::Copy => outs[0].copy_from_slice(input(0)),
        Op::Gather(idx) => {
            let x = input(0);
            for (o, &i) in outs[0].iter_mut().zip(idx) {
                *o = x[i as usize];
            }
        }
        Op::Unary(kind) => kernels::unary(*kind, input(0), &mut outs[0]),
        Op::Binary(bin, plan) => {
            let (a, b, out) = (input(0), input(1), &mut outs[0]);
            let bin = *bin;
            match plan {
                Broadcast::Same => out.iter_mut().zip(a.iter().zip(b)).for_each(|(o, (&x, &y))| *o = bin.f32(x, y)),
                Broadcast::RowB(1) => {
                    let y = b[0];
                    out.iter_mut().zip(a).for_each(|(o, &x)| *o = bin.f32(x, y));
                }
                Broadcast::RowA(1) => {
                    let x = a[0];
                    out.iter_mut().zip(b).for_each(|(o, &y)| *o = bin.f32(x, y));
                }
                Broadcast::RowB(len) => {
                    for (orow, arow) in out.chunks_exact_mut(*len).zip(a.chunks_exact(*len)) {
                        orow.iter_mut().zip(arow.iter().zip(b)).for_each(|(o, (&x, &y))| *o = bin.f32(x, y));
                    }
                }
                Broadcast::RowA(len) => {
                    for (orow, brow) in out.chunks_exact_mut(*len).zip(b.chunks_exact(*len)) {
                        orow.iter_mut().zip(a.iter().zip(brow)).for_each(|(o, (&x, &y))| *o = bin.f32(x, y));
                    }
                }
                Broadcast::Index(ia, ib) => {
                    for ((o, &i), &j) in out.iter_mut().zip(ia).zip(ib) {
                        *o = bin.f32(a[i as usize], b[j as usize]);
                    }
                }
            }
        }
        Op::Softmax { outer, len, inner } => {
            let (x, out) = (input(0), &mut outs[0]);
            let (len, inner) = (*len, *inner);
            for o in 0..*outer {
                for i in 0..inner {
                    let at = |j: usize| o * len * inner + j * inner + i;
                    let max = (0..len).map(|j| x[at(j)]).fold(f32::NEG_INFINITY, f32::max);
                    let mut total = 0.0f32;
                    for j in 0..len {
                        let e = (x[at(j)] - max).exp();
                        out[at(j)] = e;
                        total += e;
                    }
                    for j in 0..len {
                        out[at(j)] /= total;
                    }
                }
            }
        }
        Op::Concat { outer, chunks } => {
            let out = &mut outs[0];
            let row: usize = chunks.iter().sum();
            for o in 0..*outer {
                let mut at = o * row;
                for (i, &c) in chunks.iter().enumerate() {
                    out[at..at + c].copy_from_slice(&input(i)[o * c..(o + 1) * c]);
                    at += c;
                }
            }
        }
        Op::Split { outer, chunks } => {
            let x = input(0);
            let row: usize = chunks.iter().sum();
            for o in 0..*outer {
                let mut at = o * row;
                for (out, &c) in outs.iter_mut().zip(chunks) {
                    out[o * c..(o + 1) * c].copy_from_slice(&x[at..at + c]);
                    at += c;
                }
            }
        }
        Op::MatMul { m, k, n, a_gather, b, bias, slices } => {
            let (m, k, n) = (*m, *k, *n);
            let mut a = input(0);
            if let Some(idx) = a_gather {
                for (s, &i) in scratch_a.iter_mut().zip(idx) {
                    *s = a[i as usize];
                }
                a = &scratch_a[..m * k];
            }
            let out = &mut outs[0];
            match bias {
                Some(c) if c.len() == out.len() => out.copy_from_slice(c),
                Some(row) => out.chunks_exact_mut(row.len()).for_each(|o| o.copy_from_slice(row)),
                None => out.fill(0.0),
            }
            for &(oa, ob, oo) in slices {
                let len = kernels::packed_len(k, n);
                let bm: &[f32] = match b {
                    Operand::Packed(p) => &p[ob..ob + len],
                    Operand::Runtime(idx) => {
                        let src = input(1);
                        for (s, &i) in scratch_b.iter_mut().zip(&idx[ob..ob + len]) {
                            *s = if i == PAD { 0.0 } else { src[i as usize] };
                        }
                        &scratch_b[..len]
                    }
                };
                kernels::gemm_acc(m, k, n, &a[oa..oa + m * k], bm, &mut out[oo..oo + m * n]);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::super::proto::{GraphProto, TensorProto, ValueInfo};
    use super::*;

    fn node(op: &str, inputs: &[&str], outputs: &[&str], attributes: Vec<Attribute>) -> NodeProto {
        NodeProto {
            op_type: op.into(),
            name: format!("{op}_{}", outputs[0]),
            inputs: inputs.iter().map(|s| s.to_string()).collect(),
            outputs: outputs.iter().map(|s| s.to_string()).collect(),
            attributes,
            domain: String::new(),
        }
    }
    fn int_attr(name: &str, v: i64) -> Attribute {
        Attribute { name: name.into(), value: AttrValue::Int(v) }
    }
    fn f32s(name: &str, dims: &[i64], v: &[f32]) -> TensorProto {
        TensorProto { name: name.into(), dims: dims.to_vec(), values: TensorValues::F32(v.to_vec()) }
    }
    fn i64s(name: &str, v: &[i64]) -> TensorProto {
        TensorProto { name: name.into(), dims: vec![v.len() as i64], values: TensorValues::I64(v.to_vec()) }
    }
    fn io(name: &str, dims: &[DimProto]) -> ValueInfo {
        ValueInfo { name: name.into(), elem_type: super::super::proto::FLOAT, shape: Some(dims.to_vec()) }
    }
    fn model(nodes: Vec<NodeProto>, initializers: Vec<TensorProto>, inputs: Vec<ValueInfo>, outputs: &[&str]) -> ModelProto {
        let outputs = outputs.iter().map(|o| ValueInfo { name: o.to_string(), ..Default::default() }).collect();
        ModelProto { graph: GraphProto { nodes, initializers, inputs, outputs }, opset: Some(17) }
    }
    fn batch_by(n: i64) -> Vec<DimProto> {
        vec![DimProto::Param("batch".into()), DimProto::Value(n)]
    }

    #[test]
    fn operators_compute_what_onnx_defines() {
        // x (B, 3): Gemm with transB and a row bias, softmax, a broadcast sub of a column,
        // transpose, slice with a negative step, gather, split and concat back.
        let w = [1.0, 2.0, 0.0, -1.0, 0.5, 1.0]; // (2, 3), used transposed
        let m = model(
            vec![
                node("Gemm", &["x", "w", "c"], &["g"], vec![int_attr("transB", 1)]),
                node("Softmax", &["g"], &["s"], vec![int_attr("axis", 1)]),
                node("Sub", &["x", "col"], &["d"], vec![]),
                node("Transpose", &["d"], &["t"], vec![]),
                node("Slice", &["x", "starts", "ends", "axes", "steps"], &["r"], vec![]),
                node("Gather", &["x", "idx"], &["gx"], vec![int_attr("axis", 1)]),
                node("Split", &["x", "sizes"], &["x0", "x1"], vec![int_attr("axis", 1)]),
                node("Concat", &["x1", "x0"], &["cc"], vec![int_attr("axis", 1)]),
            ],
            vec![
                f32s("w", &[2, 3], &w),
                f32s("c", &[2], &[0.5, -0.5]),
                f32s("col", &[2, 1], &[1.0, 2.0]),
                i64s("starts", &[-1]),
                i64s("ends", &[-10]),
                i64s("axes", &[1]),
                i64s("steps", &[-2]),
                TensorProto { name: "idx".into(), dims: vec![], values: TensorValues::I64(vec![-1]) },
                i64s("sizes", &[1, 2]),
            ],
            vec![io("x", &batch_by(3))],
            &["g", "s", "t", "r", "gx", "cc"],
        );
        let mut plan = Plan::build(&m, 2).unwrap();
        let x = [1.0, 2.0, 3.0, 4.0, 5.0, 6.0];
        plan.set_input(0, &x);
        plan.execute();
        let g = [1.0 + 4.0 + 0.5, -1.0 + 1.0 + 3.0 - 0.5, 4.0 + 10.0 + 0.5, -4.0 + 2.5 + 6.0 - 0.5];
        let close = |got: &[f32], want: &[f32]| {
            assert_eq!(got.len(), want.len());
            got.iter().zip(want).all(|(a, b)| (a - b).abs() < 1e-5)
        };
        assert!(close(plan.output(0), &g), "{:?}", plan.output(0));
        let e = |a: f32, b: f32| [1.0 / (1.0 + (b - a).exp()), 1.0 / (1.0 + (a - b).exp())];
        let s: Vec<f32> = e(g[0], g[1]).into_iter().chain(e(g[2], g[3])).collect();
        assert!(close(plan.output(1), &s), "{:?}", plan.output(1));
        assert!(close(plan.output(2), &[0.0, 2.0, 1.0, 3.0, 2.0, 4.0]), "{:?}", plan.output(2));
        assert!(close(plan.output(3), &[3.0, 1.0, 6.0, 4.0]), "{:?}", plan.output(3));
        assert!(close(plan.output(4), &[3.0, 6.0]), "{:?}", plan.output(4));
        assert!(close(plan.output(5), &[2.0, 3.0, 1.0, 5.0, 6.0, 4.0]), "{:?}", plan.output(5));
    }

    #[test]
    fn shape_arithmetic_is_folded_and_matmul_broadcasts() {
        // reshape (B, 2, 3) -> (B, 6) through Shape/Gather/Unsqueeze/Concat, then a batched
        // MatMul of (2, B, 3) by (2, 3, 1) from an Unsqueeze/Concat of the input
        let m = model(
            vec![
                node("Shape", &["x"], &["sh"], vec![]),
                node("Gather", &["sh", "zero"], &["b"], vec![int_attr("axis", 0)]),
                node("Unsqueeze", &["b", "axes0"], &["bu"], vec![]),
                node("Concat", &["bu", "six"], &["target"], vec![int_attr("axis", 0)]),
                node("Reshape", &["x", "target"], &["flat"], vec![]),
                node("Transpose", &["x"], &["xt"], vec![Attribute { name: "perm".into(), value: AttrValue::Ints(vec![1, 0, 2]) }]),
                node("MatMul", &["xt", "w"], &["y"], vec![]),
            ],
            vec![
                TensorProto { name: "zero".into(), dims: vec![], values: TensorValues::I64(vec![0]) },
                i64s("axes0", &[0]),
                i64s("six", &[6]),
                f32s("w", &[2, 3, 1], &[1.0, 0.0, 0.0, 0.0, 0.0, 1.0]),
            ],
            vec![io("x", &[DimProto::Param("batch".into()), DimProto::Value(2), DimProto::Value(3)])],
            &["flat", "y"],
        );
        let mut plan = Plan::build(&m, 2).unwrap();
        assert_eq!(plan.steps.len(), 3, "the shape subgraph is folded: {:?}", plan.steps.iter().map(|s| &s.op).collect::<Vec<_>>());
        let x: Vec<f32> = (0..12).map(|v| v as f32).collect();
        plan.set_input(0, &x);
        plan.execute();
        assert_eq!(plan.output(0), &x[..]);
        // y[a, b] = x[b, a, :] · w[a]: a = 0 takes element 0, a = 1 element 2
        assert_eq!(plan.output(1), &[0.0, 6.0, 5.0, 11.0]);
    }

    #[test]
    fn bad_graphs_are_errors_naming_the_problem() {
        let input = || vec![io("x", &batch_by(3))];
        let cases: Vec<(ModelProto, &str)> = vec![
            (model(vec![node("LSTM", &["x"], &["y"], vec![])], vec![], input(), &["y"]), "operator LSTM"),
            (model(vec![node("Relu", &["nope"], &["y"], vec![])], vec![], input(), &["y"]), "reads nope"),
            (model(vec![node("Relu", &["x"], &["y"], vec![])], vec![], input(), &["z"]), "output z is not computed"),
            (model(vec![], vec![], vec![io("x", &batch_by(1 << 40))], &["x"]), "larger than"),
            (
                model(vec![node("MatMul", &["x", "w"], &["y"], vec![])], vec![f32s("w", &[4, 1], &[0.0; 4])], input(), &["y"]),
                "inner sizes 3 and 4",
            ),
            (model(vec![node("Add", &["x", "v"], &["y"], vec![])], vec![f32s("v", &[2], &[0.0; 2])], input(), &["y"]), "do not broadcast"),
            (
                model(vec![node("Split", &["x", "s"], &["a", "b"], vec![int_attr("axis", 1)])], vec![i64s("s", &[1, 1])], input(), &["a"]),
                "do not split",
            ),
            (
                model(vec![node("Relu", &["x"], &["y"], vec![int_attr("axis", 9)])], vec![], vec![io("x", &[DimProto::Unknown])], &["y"]),
                "undeclared",
            ),
        ];
        for (m, needle) in cases {
            let err = Plan::build(&m, 2).unwrap_err();
            assert!(err.contains(needle), "{needle}: {err}");
        }
        let mut no_opset = model(vec![], vec![], input(), &["x"]);
        no_opset.opset = None;
        assert!(Plan::build(&no_opset, 1).unwrap_err().contains("opset"));
    }

    #[test]
    fn mutated_models_give_errors_or_plans_that_run_never_panics() {
        let models: [&[u8]; 2] = [
            include_bytes!("../../../../tests/fixtures/tiny_bundle/mix/policy_0.onnx"),
            include_bytes!("../../../../models/lbf-8x8-2p-2f-mix-mate/encoder_0.onnx"),
        ];
        let mut state = 12345u64;
        let mut next = move || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            state
        };
        let (mut built, mut refused) = (0, 0);
        for bytes in models {
            for trial in 0..400 {
                let mut m = bytes.to_vec();
                for _ in 0..1 + trial % 3 {
                    let at = (next() % m.len() as u64) as usize;
                    m[at] = (next() & 0xff) as u8;
                }
                let outcome = std::panic::catch_unwind(|| match super::super::proto::decode_model(&m) {
                    Err(_) => false,
                    Ok(model) => match Plan::build(&model, 2) {
                        Err(_) => false,
                        Ok(mut plan) => {
                            for i in 0..plan.inputs.len() {
                                let n = plan.len_of(plan.inputs[i].0);
                                plan.set_input(i, &vec![0.5; n]);
                            }
                            plan.execute();
                            true
                        }
                    },
                });
                match outcome {
                    Ok(true) => built += 1,
                    Ok(false) => refused += 1,
                    Err(_) => panic!("trial {trial}: a mutated model panicked the native backend"),
                }
            }
        }
        assert!(built > 0 && refused > 0, "built {built}, refused {refused}");
    }
}
