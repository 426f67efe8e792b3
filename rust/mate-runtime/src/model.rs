//! One ONNX model of a bundle: an `ort` session whose inputs and outputs were checked against
//! the manifest entry, run on caller-owned `f32` buffers.

use crate::error::{Result, RuntimeError};
use crate::manifest::{Bundle, Dim, ModelEntry, TensorSpec};
use crate::ortlib;
use ort::session::builder::GraphOptimizationLevel;
use ort::session::{Session, SessionInputValue};
use ort::value::{TensorElementType, TensorRef, ValueType};
use std::borrow::Cow;
use std::path::{Path, PathBuf};

/// A loaded, contract-checked model.
#[derive(Debug)]
pub(crate) struct Model {
    path: PathBuf,
    session: Session,
    inputs: Vec<TensorSpec>,
    outputs: Vec<TensorSpec>,
}

fn outlet_shape(dtype: &ValueType) -> Option<(TensorElementType, Vec<i64>)> {
    match dtype {
        ValueType::Tensor { ty, shape, .. } => Some((*ty, shape.to_vec())),
        _ => None,
    }
}

fn spec_dims(spec: &TensorSpec) -> Vec<i64> {
    spec.shape.iter().map(|d| if let Dim::Fixed(n) = d { *n } else { -1 }).collect()
}

fn check_outlets(path: &Path, kind: &str, got: &[ort::value::Outlet], want: &[TensorSpec]) -> Result<()> {
    let contract = |message: String| Err(RuntimeError::Contract { path: path.to_path_buf(), message });
    let names: Vec<&str> = got.iter().map(|o| o.name()).collect();
    let want_names: Vec<&str> = want.iter().map(|s| s.name.as_str()).collect();
    if names != want_names {
        return contract(format!("{kind}s are [{}], the manifest says [{}]", names.join(", "), want_names.join(", ")));
    }
    for (outlet, spec) in got.iter().zip(want) {
        let Some((ty, dims)) = outlet_shape(outlet.dtype()) else {
            return contract(format!("{kind} {} is not a tensor", spec.name));
        };
        if ty != TensorElementType::Float32 {
            return contract(format!("{kind} {} has element type {ty:?}, the manifest says float32", spec.name));
        }
        let want_dims = spec_dims(spec);
        if dims != want_dims {
            let show =
                |d: &[i64]| d.iter().map(|x| if *x < 0 { "batch".to_string() } else { x.to_string() }).collect::<Vec<_>>().join(", ");
            return contract(format!("{kind} {} has shape [{}], the manifest says [{}]", spec.name, show(&dims), show(&want_dims)));
        }
    }
    Ok(())
}

impl Model {
    /// Build the session for `entry` (single-threaded: small models, many calls) and check it.
    pub(crate) fn load(bundle: &Bundle, entry: &ModelEntry) -> Result<Model> {
        let path = bundle.file(entry);
        let env = ortlib::environment()?;
        let model_err = |message: String| RuntimeError::Model { path: path.clone(), message };
        let builder = Session::builder(env)
            .map_err(|e| model_err(e.to_string()))?
            .with_optimization_level(GraphOptimizationLevel::Level3)
            .map_err(|e| model_err(e.to_string()))?
            .with_intra_threads(1)
            .map_err(|e| model_err(e.to_string()))?
            .with_inter_threads(1)
            .map_err(|e| model_err(e.to_string()))?
            .with_intra_op_spinning(false)
            .map_err(|e| model_err(e.to_string()));
        let mut builder = builder?;
        let session = builder.commit_from_file(&path).map_err(|e| model_err(e.to_string()))?;
        check_outlets(&path, "input", session.inputs(), &entry.inputs)?;
        check_outlets(&path, "output", session.outputs(), &entry.outputs)?;
        Ok(Model { path, session, inputs: entry.inputs.clone(), outputs: entry.outputs.clone() })
    }

    /// The model file.
    pub(crate) fn path(&self) -> &Path {
        &self.path
    }

    fn shape(spec: &TensorSpec, batch: usize) -> Vec<usize> {
        spec.shape.iter().map(|d| if let Dim::Fixed(n) = d { *n as usize } else { batch }).collect()
    }

    /// Run on `inputs` (in the contract's order, each `batch × row` values) and copy the outputs
    /// into `outputs` (same order). Lengths are checked; a mismatch is an error, not a panic.
    pub(crate) fn run(&mut self, batch: usize, inputs: &[&[f32]], outputs: &mut [&mut [f32]]) -> Result<()> {
        let fail = |message: String| RuntimeError::Inference { path: self.path.clone(), message };
        if inputs.len() != self.inputs.len() || outputs.len() != self.outputs.len() {
            return Err(fail(format!(
                "called with {} inputs and {} outputs, the model has {} and {}",
                inputs.len(),
                outputs.len(),
                self.inputs.len(),
                self.outputs.len()
            )));
        }
        let mut feeds: Vec<(Cow<'_, str>, SessionInputValue<'_>)> = Vec::with_capacity(inputs.len());
        for (spec, data) in self.inputs.iter().zip(inputs) {
            let shape = Self::shape(spec, batch);
            let len: usize = shape.iter().product();
            if data.len() != len {
                return Err(RuntimeError::input(
                    format!("{} input {}", self.path.display(), spec.name),
                    format!("{len} values {shape:?}"),
                    format!("{} values", data.len()),
                ));
            }
            let tensor = TensorRef::from_array_view((shape, *data)).map_err(|e| fail(e.to_string()))?;
            feeds.push((Cow::Borrowed(spec.name.as_str()), tensor.into()));
        }
        let path = self.path.clone();
        let fail = |message: String| RuntimeError::Inference { path: path.clone(), message };
        let result = self.session.run(feeds).map_err(|e| fail(e.to_string()))?;
        for (i, (spec, dst)) in self.outputs.iter().zip(outputs.iter_mut()).enumerate() {
            let (_, data) = result[i].try_extract_tensor::<f32>().map_err(|e| fail(e.to_string()))?;
            if data.len() != dst.len() {
                return Err(fail(format!("output {} has {} values, expected {}", spec.name, data.len(), dst.len())));
            }
            dst.copy_from_slice(data);
        }
        Ok(())
    }
}
