//! One ONNX model of a bundle, loaded by one of two backends and run on caller-owned `f32`
//! buffers: an `ort` session ([`Backend::OnnxRuntime`], see `onnxruntime/`, cargo feature `ort`)
//! or the crate's own interpreter ([`Backend::Native`], see `native/`). Both build from the same
//! checked bytes ([`Bundle`]'s read: hash, opset, weights in the file and finite, self-description) and both check
//! the model's inputs and outputs against the manifest entry at load ([`crate::check`]).

use crate::bundle::Bundle;
use crate::error::{Result, RuntimeError};
use crate::manifest::ModelEntry;
use crate::native::NativeModel;
#[cfg(feature = "ort")]
use crate::onnxruntime::OrtModel;
use std::path::Path;

/// Which engine runs a bundle's models.
///
/// Both variants exist in every build; without the `ort` cargo feature, loading with
/// [`Backend::OnnxRuntime`] is an [`RuntimeError::OrtNotFound`] error and the default is
/// [`Backend::Native`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Backend {
    /// ONNX Runtime through `ort` (the library found as described in the crate docs).
    OnnxRuntime,
    /// The crate's own interpreter for the operators `mate export` emits: no shared library,
    /// several times lower latency at small batches; outputs agree with ONNX Runtime within 1e-5.
    Native,
}

impl Backend {
    /// Every backend, for listings.
    pub const ALL: [Backend; 2] = [Backend::OnnxRuntime, Backend::Native];

    /// The name used on the command line (`ort`, `native`).
    pub fn name(self) -> &'static str {
        match self {
            Backend::OnnxRuntime => "ort",
            Backend::Native => "native",
        }
    }
}

impl Default for Backend {
    /// ONNX Runtime when the crate is built with it (feature `ort`), else the native backend.
    fn default() -> Backend {
        if cfg!(feature = "ort") {
            Backend::OnnxRuntime
        } else {
            Backend::Native
        }
    }
}

impl std::fmt::Display for Backend {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for Backend {
    type Err = RuntimeError;
    fn from_str(s: &str) -> Result<Backend> {
        match s {
            "ort" | "onnxruntime" => Ok(Backend::OnnxRuntime),
            "native" => Ok(Backend::Native),
            other => Err(RuntimeError::input("backend", "one of: ort, native", format!("{other:?}"))),
        }
    }
}

/// A loaded, contract-checked model.
#[derive(Debug)]
pub(crate) enum Model {
    #[cfg(feature = "ort")]
    Ort(OrtModel),
    Native(NativeModel),
}

impl Model {
    /// Load `entry` of `bundle` for `batch` rows with `backend`.
    ///
    /// The file is read once more (a regular file, size-capped), must still match its recorded
    /// SHA-256, and passes [`crate::check::check_file`]; both backends then build from those same bytes.
    pub(crate) fn load(bundle: &Bundle, entry: &ModelEntry, batch: usize, backend: Backend) -> Result<Model> {
        let model = bundle.read_model(entry)?;
        match backend {
            #[cfg(feature = "ort")]
            Backend::OnnxRuntime => OrtModel::load(model.path, &model.bytes, entry, batch).map(Model::Ort),
            #[cfg(not(feature = "ort"))]
            Backend::OnnxRuntime => {
                let _ = model.bytes;
                Err(RuntimeError::OrtNotFound("this build of mate-runtime has no ONNX Runtime backend (cargo feature `ort` off)".into()))
            }
            Backend::Native => NativeModel::load(&model.path, &model.proto, entry, batch).map(Model::Native),
        }
    }

    /// The model file.
    pub(crate) fn path(&self) -> &Path {
        match self {
            #[cfg(feature = "ort")]
            Model::Ort(m) => m.path(),
            Model::Native(m) => m.path(),
        }
    }

    /// Run on `inputs` (in the contract's order, each `batch × row` values) and copy the outputs
    /// into `outputs` (same order). Lengths are checked; a mismatch is an error, not a panic.
    ///
    /// A NaN in an output is an error naming the output (a damaged model or a NaN fed in),
    /// never a value passed on: NaN logits would make argmax and sampling meaningless.
    pub(crate) fn run(&mut self, inputs: &[&[f32]], outputs: &mut [&mut [f32]]) -> Result<()> {
        // a NaN fed in can vanish inside the graph (ONNX Runtime's `Relu` maps it to 0), so it is
        // refused at the door rather than hoped to show up in an output
        for (i, data) in inputs.iter().enumerate().filter(|(_, d)| has_nan(d)) {
            if let Some(at) = data.iter().position(|v| v.is_nan()) {
                return Err(RuntimeError::input(
                    format!("{} input {}", self.path().display(), self.input_name(i)),
                    "no NaN",
                    format!("NaN at element {at}"),
                ));
            }
        }
        match self {
            #[cfg(feature = "ort")]
            Model::Ort(m) => m.run(inputs, outputs)?,
            Model::Native(m) => m.run(inputs, outputs)?,
        }
        for (i, out) in outputs.iter().enumerate().filter(|(_, o)| has_nan(o)) {
            if let Some(at) = out.iter().position(|v| v.is_nan()) {
                let name = self.output_name(i);
                return Err(RuntimeError::Inference {
                    path: self.path().to_path_buf(),
                    message: format!("output {name} holds NaN (element {at}); the inputs or the weights are not finite"),
                });
            }
        }
        Ok(())
    }

    fn input_name(&self, i: usize) -> String {
        match self {
            #[cfg(feature = "ort")]
            Model::Ort(m) => m.input_name(i),
            Model::Native(m) => m.input_name(i),
        }
        .unwrap_or_else(|| i.to_string())
    }

    fn output_name(&self, i: usize) -> String {
        match self {
            #[cfg(feature = "ort")]
            Model::Ort(m) => m.output_name(i),
            Model::Native(m) => m.output_name(i),
        }
        .unwrap_or_else(|| i.to_string())
    }
}

/// Whether `x` holds a NaN: a branch-free pass the compiler vectorises (every call scans each
/// input and output, a few hundred floats, in well under 0.1 µs).
#[inline]
fn has_nan(x: &[f32]) -> bool {
    x.chunks(16).fold(false, |any, c| any | c.iter().fold(false, |a, v| a | v.is_nan()))
}
