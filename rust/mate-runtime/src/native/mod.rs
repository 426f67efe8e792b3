//! The native backend: runs a bundle's ONNX models without ONNX Runtime.
//!
//! The models of a team are small (a GRU policy is ~120k multiply-adds per agent-step), so at
//! batch 1 ONNX Runtime's fixed costs (about 1.5 µs per run and 0.3 µs per node, plus its
//! general-purpose kernels) are most of an agent-step. This backend takes the graph of the decoded
//! ONNX file ([`crate::onnx`], `prost` types of the vendored schema; [`proto`] converts them and
//! checks every tensor), compiles the graph for one batch size ([`plan`], each operator's shape
//! inference and lowering in [`ops`]) and runs it with blocked, SIMD kernels ([`kernels`]) on
//! buffers allocated at load. It needs no shared library, so a deployed binary can run a team
//! with no ONNX Runtime installed.
//!
//! It is checked like the ONNX Runtime backend (inputs and outputs against the manifest, by the
//! same [`crate::check`]) and against it (every output within 1e-5 over recurrent rollouts,
//! `tests/fixture.rs`). Results are
//! deterministic on one machine; they differ from ONNX Runtime's in the last bits of `f32`
//! rounding (a different summation order and polynomial `exp`).

pub(crate) mod kernels;
pub use kernels::{kernels_name, KERNELS_ENV};
mod ops;
mod plan;
mod proto;

use crate::check::{check_signature, Declared, ElemType};
use crate::error::{Result, RuntimeError};
use crate::manifest::{Dim, ModelEntry, TensorSpec};
use crate::onnx;
use plan::Plan;
use std::path::{Path, PathBuf};

/// A model compiled by the native backend for `batch` rows.
#[derive(Debug)]
pub(crate) struct NativeModel {
    path: PathBuf,
    batch: usize,
    plan: Plan,
    input_specs: Vec<(TensorSpec, usize)>,
    output_lens: Vec<usize>,
}

impl NativeModel {
    /// Compile the decoded model of `path` for `batch` rows and check it against the manifest `entry`.
    pub(crate) fn load(path: &Path, model: &onnx::pb::ModelProto, entry: &ModelEntry, batch: usize) -> Result<NativeModel> {
        let model_err = |message: String| RuntimeError::Model { path: path.to_path_buf(), message };
        let proto = proto::from_onnx(model).map_err(|e| model_err(e.to_string()))?;
        let contract = |message: String| RuntimeError::Contract { path: path.to_path_buf(), message };
        let (inputs, outputs) = declared(&proto);
        check_signature(path, "input", &inputs, &entry.inputs)?;
        check_signature(path, "output", &outputs, &entry.outputs)?;
        let plan = Plan::build(&proto, batch).map_err(|e| model_err(format!("native backend: {e}")))?;
        let rows =
            |spec: &TensorSpec| spec.shape.iter().map(|d| if let Dim::Fixed(n) = d { *n as usize } else { batch }).product::<usize>();
        let mut input_specs = Vec::new();
        for (spec, (id, _)) in entry.inputs.iter().zip(&plan.inputs) {
            let len = rows(spec);
            if plan.len_of(*id) != len {
                return Err(contract(format!(
                    "input {} holds {} values at batch {batch}, the manifest says {len}",
                    spec.name,
                    plan.len_of(*id)
                )));
            }
            input_specs.push((spec.clone(), len));
        }
        let mut output_lens = Vec::new();
        for (spec, (id, _)) in entry.outputs.iter().zip(&plan.outputs) {
            let len = rows(spec);
            if plan.len_of(*id) != len {
                return Err(contract(format!(
                    "output {} has {} values at batch {batch}, the manifest says {len}",
                    spec.name,
                    plan.len_of(*id)
                )));
            }
            output_lens.push(len);
        }
        Ok(NativeModel { path: path.to_path_buf(), batch, plan, input_specs, output_lens })
    }

    /// The name of graph input `i`.
    pub(crate) fn input_name(&self, i: usize) -> Option<String> {
        self.input_specs.get(i).map(|(spec, _)| spec.name.clone())
    }

    /// The name of graph output `i`.
    pub(crate) fn output_name(&self, i: usize) -> Option<String> {
        self.plan.outputs.get(i).map(|(_, name)| name.clone())
    }

    /// The model file.
    pub(crate) fn path(&self) -> &Path {
        &self.path
    }

    /// Run on `inputs` (contract order, `batch × row` values each) into `outputs`.
    pub(crate) fn run(&mut self, inputs: &[&[f32]], outputs: &mut [&mut [f32]]) -> Result<()> {
        if inputs.len() != self.input_specs.len() || outputs.len() != self.output_lens.len() {
            return Err(RuntimeError::Inference {
                path: self.path.clone(),
                message: format!(
                    "called with {} inputs and {} outputs, the model has {} and {}",
                    inputs.len(),
                    outputs.len(),
                    self.input_specs.len(),
                    self.output_lens.len()
                ),
            });
        }
        for (i, ((spec, len), data)) in self.input_specs.iter().zip(inputs).enumerate() {
            if data.len() != *len {
                return Err(RuntimeError::input(
                    format!("{} input {}", self.path.display(), spec.name),
                    format!("{len} values ({} rows)", self.batch),
                    format!("{} values", data.len()),
                ));
            }
            self.plan.set_input(i, data);
        }
        for (spec_len, dst) in self.output_lens.iter().zip(outputs.iter()) {
            if dst.len() != *spec_len {
                return Err(RuntimeError::Inference {
                    path: self.path.clone(),
                    message: format!("an output has {spec_len} values, the caller's buffer {}", dst.len()),
                });
            }
        }
        self.plan.execute();
        for (i, dst) in outputs.iter_mut().enumerate() {
            dst.copy_from_slice(self.plan.output(i));
        }
        Ok(())
    }
}

/// The graph's declared inputs (initializers excluded) and outputs, as [`check_signature`]
/// compares them with the manifest.
fn declared(model: &proto::ModelProto) -> (Vec<Declared>, Vec<Declared>) {
    let g = &model.graph;
    let initializers: std::collections::HashSet<&str> = g.initializers.iter().map(|t| t.name.as_str()).collect();
    let declare = |v: &proto::ValueInfo| Declared {
        name: v.name.clone(),
        elem: match v.elem_type {
            proto::FLOAT => ElemType::Float32,
            // 0: the type is not a tensor (or not declared)
            0 => ElemType::NotTensor,
            other => ElemType::Other(other.to_string()),
        },
        dims: v
            .shape
            .iter()
            .flatten()
            .map(|d| match d {
                proto::DimProto::Value(n) => Some(*n),
                _ => None,
            })
            .collect(),
    };
    (g.inputs.iter().filter(|v| !initializers.contains(v.name.as_str())).map(declare).collect(), g.outputs.iter().map(declare).collect())
}
