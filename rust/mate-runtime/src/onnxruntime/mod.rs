//! The ONNX Runtime backend ([`crate::Backend::OnnxRuntime`], cargo feature `ort`, on by
//! default): one `ort` session per model, and finding and loading the ONNX Runtime library
//! ([`library`]).
//!
//! At acting sizes (batch 1, a few hundred floats per tensor) a call costs microseconds, so
//! everything that can be done once is done at load: each model is built for one batch size, its
//! input tensors are allocated once by ONNX Runtime, and its outputs are allocated once and
//! handed to every run as preallocated outputs (`RunOptions` with an `OutputSelector`). A call
//! copies the caller's values into the input tensors, runs (ONNX Runtime writes straight into the
//! output tensors), and copies the outputs back: no tensor or output is created per call.
//! (`IoBinding` would do the same, but `ort` then queries and rebuilds every output value after
//! each run: about 1.5 µs more per call, as much as running a one-node graph.)

pub(crate) mod library;

use crate::check::{check_signature, Declared, ElemType};
use crate::error::{Result, RuntimeError};
use crate::manifest::{Dim, ModelEntry, TensorSpec};
use ort::session::builder::GraphOptimizationLevel;
use ort::session::{HasSelectedOutputs, OutputSelector, RunOptions, Session, SessionInputValue, SessionOutputs};
use ort::value::{Tensor, TensorElementType, ValueType};
use std::path::{Path, PathBuf};

/// An `ort` session with its tensors allocated for `batch` rows.
pub(crate) struct OrtModel {
    path: PathBuf,
    batch: usize,
    session: Session,
    /// Selects every output, in the contract's order, each preallocated.
    run_options: RunOptions<HasSelectedOutputs>,
    inputs: Vec<Slot>,
    outputs: Vec<Slot>,
}

impl std::fmt::Debug for OrtModel {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("OrtModel")
            .field("path", &self.path)
            .field("batch", &self.batch)
            .field("inputs", &self.inputs.iter().map(|s| s.spec.name.as_str()).collect::<Vec<_>>())
            .field("outputs", &self.outputs.iter().map(|s| s.spec.name.as_str()).collect::<Vec<_>>())
            .finish_non_exhaustive()
    }
}

/// One input tensor, or one output's contract and size.
#[derive(Debug)]
struct Slot {
    spec: TensorSpec,
    len: usize,
    /// Owned for inputs; outputs live in `run_options`.
    tensor: Option<Tensor<f32>>,
}

/// A session's inputs or outputs as [`check_signature`] compares them (a negative dimension is
/// ONNX Runtime's symbolic one).
fn declared(outlets: &[ort::value::Outlet]) -> Vec<Declared> {
    outlets
        .iter()
        .map(|o| {
            let (elem, dims) = match o.dtype() {
                ValueType::Tensor { ty, shape, .. } => (
                    if *ty == TensorElementType::Float32 { ElemType::Float32 } else { ElemType::Other(format!("{ty:?}")) },
                    shape.iter().map(|&d| (d >= 0).then_some(d)).collect(),
                ),
                _ => (ElemType::NotTensor, Vec::new()),
            };
            Declared { name: o.name().to_string(), elem, dims }
        })
        .collect()
}

impl OrtModel {
    /// Build the session for `entry`, check it against the contract, and bind its tensors for
    /// `batch` rows.
    ///
    /// Session settings: one thread, no spinning, sequential execution (small models, many calls:
    /// a thread pool would only add wake-ups), every graph optimisation.
    pub(crate) fn load(path: PathBuf, bytes: &[u8], entry: &ModelEntry, batch: usize) -> Result<OrtModel> {
        let env = library::environment()?;
        let session = Self::session(env, &path, bytes)?;
        check_signature(&path, "input", &declared(session.inputs()), &entry.inputs)?;
        check_signature(&path, "output", &declared(session.outputs()), &entry.outputs)?;

        let fail = |message: String| RuntimeError::Model { path: path.clone(), message };
        let tensor = |spec: &TensorSpec| -> Result<(usize, Tensor<f32>)> {
            let shape: Vec<usize> = spec.shape.iter().map(|d| if let Dim::Fixed(n) = d { *n as usize } else { batch }).collect();
            let len = shape.iter().product();
            let mut tensor = Tensor::<f32>::new(session.allocator(), shape).map_err(|e| fail(e.to_string()))?;
            // ONNX Runtime hands out uninitialised memory
            tensor.try_extract_tensor_mut::<f32>().map_err(|e| fail(e.to_string()))?.1.fill(0.0);
            Ok((len, tensor))
        };
        let mut inputs = Vec::with_capacity(entry.inputs.len());
        for spec in &entry.inputs {
            let (len, t) = tensor(spec)?;
            inputs.push(Slot { spec: spec.clone(), len, tensor: Some(t) });
        }
        let mut selector = OutputSelector::no_default();
        let mut outputs = Vec::with_capacity(entry.outputs.len());
        for spec in &entry.outputs {
            let (len, t) = tensor(spec)?;
            selector = selector.with(spec.name.as_str()).preallocate(spec.name.as_str(), t);
            outputs.push(Slot { spec: spec.clone(), len, tensor: None });
        }
        let run_options = RunOptions::new().map_err(|e| fail(e.to_string()))?.with_outputs(selector);
        Ok(OrtModel { path, batch, session, run_options, inputs, outputs })
    }

    fn session(env: &ort::environment::Environment, path: &Path, bytes: &[u8]) -> Result<Session> {
        let model_err = |message: String| RuntimeError::Model { path: path.to_path_buf(), message };
        let builder = Session::builder(env)
            .map_err(|e| model_err(e.to_string()))?
            .with_optimization_level(GraphOptimizationLevel::All)
            .map_err(|e| model_err(e.to_string()))?
            .with_intra_threads(1)
            .map_err(|e| model_err(e.to_string()))?
            .with_inter_threads(1)
            .map_err(|e| model_err(e.to_string()))?
            .with_parallel_execution(false)
            .map_err(|e| model_err(e.to_string()))?
            .with_intra_op_spinning(false)
            .map_err(|e| model_err(e.to_string()))?
            .with_inter_op_spinning(false)
            .map_err(|e| model_err(e.to_string()));
        builder?.commit_from_memory(bytes).map_err(|e| model_err(e.to_string()))
    }

    pub(crate) fn path(&self) -> &Path {
        &self.path
    }

    /// The name of graph input `i`.
    pub(crate) fn input_name(&self, i: usize) -> Option<String> {
        self.inputs.get(i).map(|s| s.spec.name.clone())
    }

    /// The name of graph output `i`.
    pub(crate) fn output_name(&self, i: usize) -> Option<String> {
        self.outputs.get(i).map(|s| s.spec.name.clone())
    }

    pub(crate) fn run(&mut self, inputs: &[&[f32]], outputs: &mut [&mut [f32]]) -> Result<()> {
        let path = &self.path;
        let fail = |message: String| RuntimeError::Inference { path: path.clone(), message };
        if inputs.len() != self.inputs.len() || outputs.len() != self.outputs.len() {
            return Err(fail(format!(
                "called with {} inputs and {} outputs, the model has {} and {}",
                inputs.len(),
                outputs.len(),
                self.inputs.len(),
                self.outputs.len()
            )));
        }
        for (slot, data) in self.inputs.iter_mut().zip(inputs) {
            if data.len() != slot.len {
                return Err(RuntimeError::input(
                    format!("{} input {}", path.display(), slot.spec.name),
                    format!("{} values ({} rows)", slot.len, self.batch),
                    format!("{} values", data.len()),
                ));
            }
            if let Some(t) = slot.tensor.as_mut() {
                t.try_extract_tensor_mut::<f32>().map_err(|e| fail(e.to_string()))?.1.copy_from_slice(data);
            }
        }
        for (slot, dst) in self.outputs.iter().zip(outputs.iter()) {
            if dst.len() != slot.len {
                return Err(fail(format!("output {} has {} values, the caller's buffer {}", slot.spec.name, slot.len, dst.len())));
            }
        }
        let feed = |i: usize| -> Result<SessionInputValue<'_>> {
            match self.inputs.get(i).and_then(|s| s.tensor.as_ref()) {
                Some(t) => Ok(t.into()),
                None => Err(fail(format!("input {i} has no tensor"))),
            }
        };
        // A fixed-size array per arity: no `Vec` of feeds per call (contract models have 1-4 inputs).
        let result: ort::Result<SessionOutputs<'_>> = match self.inputs.len() {
            1 => self.session.run_with_options([feed(0)?], &self.run_options),
            2 => self.session.run_with_options([feed(0)?, feed(1)?], &self.run_options),
            3 => self.session.run_with_options([feed(0)?, feed(1)?, feed(2)?], &self.run_options),
            4 => self.session.run_with_options([feed(0)?, feed(1)?, feed(2)?, feed(3)?], &self.run_options),
            n => {
                let feeds = (0..n).map(feed).collect::<Result<Vec<_>>>()?;
                self.session.run_with_options(feeds.as_slice(), &self.run_options)
            }
        };
        let result = result.map_err(|e| fail(e.to_string()))?;
        if result.len() != outputs.len() {
            return Err(fail(format!("returned {} outputs, the model has {}", result.len(), outputs.len())));
        }
        for (i, dst) in outputs.iter_mut().enumerate() {
            dst.copy_from_slice(result[i].try_extract_tensor::<f32>().map_err(|e| fail(e.to_string()))?.1);
        }
        Ok(())
    }
}
