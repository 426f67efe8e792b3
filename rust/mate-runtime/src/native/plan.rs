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

use super::kernels;
use super::ops::{self, broadcast_index, Broadcast, Info, Op, Operand, PAD};
use super::proto::{DimProto, ModelProto, NodeProto, TensorValues};
use std::collections::HashMap;

/// A message for the caller to wrap with the model's path.
pub(crate) type PlanError = String;
type Result<T> = std::result::Result<T, PlanError>;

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

fn gather_values(values: &TensorValues, idx: &[u32]) -> TensorValues {
    match values {
        TensorValues::F32(v) => TensorValues::F32(idx.iter().map(|&i| v[i as usize]).collect()),
        TensorValues::I64(v) => TensorValues::I64(idx.iter().map(|&i| v[i as usize]).collect()),
    }
}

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
        let op = node.op_type.as_str();
        let (compiled, out_shapes) = {
            let ins = ops::Inputs { node, infos: ins.iter().map(|id| id.map(|id| &self.infos[id])).collect() };
            match op {
                // constants are values, not steps
                "Constant" => return self.define(node, vec![ops::constant(node)?]),
                "Shape" => {
                    let value = ops::shape(&ins)?;
                    return self.define(node, vec![value]);
                }
                "Identity" => ops::identity(&ins)?,
                "Relu" | "Sigmoid" | "Tanh" | "Exp" | "Neg" | "Abs" | "Sqrt" => ops::unary(&ins)?,
                "Add" | "Sub" | "Mul" | "Div" => ops::binary(&ins)?,
                "Softmax" => ops::softmax(&ins, self.opset)?,
                "Concat" => ops::concat(&ins)?,
                "Split" => ops::split(&ins)?,
                "Reshape" => ops::reshape(&ins)?,
                "Flatten" => ops::flatten(&ins)?,
                "Squeeze" | "Unsqueeze" => ops::squeeze(&ins)?,
                "Transpose" => ops::transpose(&ins)?,
                "Slice" => ops::slice(&ins, self.opset)?,
                "Gather" => ops::gather(&ins)?,
                "Gemm" => ops::gemm(&ins)?,
                "MatMul" => ops::matmul(&ins)?,
                other => {
                    return Err(format!(
                        "operator {other} (node {}) is not supported by the native backend; use the onnxruntime backend",
                        node.name
                    ))
                }
            }
        };
        if out_shapes.len() != node.outputs.len() {
            return Err(format!("{op} node {} has {} outputs, expected {}", node.name, node.outputs.len(), out_shapes.len()));
        }
        if matches!(compiled, Op::Copy) {
            let input = &self.infos[self.required(node, 0)?];
            if out_shapes[0].iter().product::<usize>() != input.numel() {
                return Err(format!(
                    "{op} node {}: output shape {:?} does not hold the input's {:?}",
                    node.name, out_shapes[0], input.shape
                ));
            }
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
    use super::super::proto::{AttrValue, Attribute, GraphProto, TensorProto, ValueInfo};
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
