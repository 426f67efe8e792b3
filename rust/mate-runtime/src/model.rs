//! One ONNX model of a bundle, loaded by one of two backends and run on caller-owned `f32`
//! buffers: an `ort` session ([`Backend::OnnxRuntime`], the default) or the crate's own
//! interpreter ([`Backend::Native`], see `native/`). Both check the model's inputs and outputs
//! against the manifest entry at load.
//!
//! The ONNX Runtime backend:
//! At acting sizes (batch 1, a few hundred floats per tensor) a call costs microseconds, so
//! everything that can be done once is done at load: each model is built for one batch size, its
//! input tensors are allocated once by ONNX Runtime, and its outputs are allocated once and
//! handed to every run as preallocated outputs (`RunOptions` with an `OutputSelector`). A call
//! copies the caller's values into the input tensors, runs (ONNX Runtime writes straight into the
//! output tensors), and copies the outputs back: no tensor or output is created per call.
//! (`IoBinding` would do the same, but `ort` then queries and rebuilds every output value after
//! each run: about 1.5 µs more per call, as much as running a one-node graph.)

use crate::error::{Result, RuntimeError};
use crate::manifest::{sha256_hex, Bundle, Dim, ModelEntry, TensorSpec};
use crate::native::NativeModel;
use crate::{onnx, ortlib};
use ort::session::builder::GraphOptimizationLevel;
use ort::session::{HasSelectedOutputs, OutputSelector, RunOptions, Session, SessionInputValue, SessionOutputs};
use ort::value::{Tensor, TensorElementType, ValueType};
use std::path::{Path, PathBuf};

/// Which engine runs a bundle's models.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Backend {
    /// ONNX Runtime through `ort` (the library found as described in the crate docs).
    #[default]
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
    Ort(OrtModel),
    Native(NativeModel),
}

impl Model {
    /// Load `entry` of `bundle` for `batch` rows with `backend`.
    ///
    /// The file is read once (a regular file, size-capped), must still match the manifest's
    /// SHA-256, and passes [`check_file`]; both backends then build from those same bytes.
    pub(crate) fn load(bundle: &Bundle, entry: &ModelEntry, batch: usize, backend: Backend) -> Result<Model> {
        let (path, bytes, proto) = read_checked(bundle, entry)?;
        match backend {
            Backend::OnnxRuntime => OrtModel::load(path, &bytes, entry, batch).map(Model::Ort),
            Backend::Native => NativeModel::load(&path, &proto, entry, batch).map(Model::Native),
        }
    }

    /// The model file.
    pub(crate) fn path(&self) -> &Path {
        match self {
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
            Model::Ort(m) => m.inputs.get(i).map(|s| s.spec.name.clone()),
            Model::Native(m) => m.input_name(i),
        }
        .unwrap_or_else(|| i.to_string())
    }

    fn output_name(&self, i: usize) -> String {
        match self {
            Model::Ort(m) => m.outputs.get(i).map(|s| s.spec.name.clone()),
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

/// Read a model file of `bundle` (a regular file, size-capped), check that it still has the
/// manifest's SHA-256, decode it and pass [`check_file`]: the path, the bytes and the decoded model.
pub(crate) fn read_checked(bundle: &Bundle, entry: &ModelEntry) -> Result<(PathBuf, Vec<u8>, onnx::pb::ModelProto)> {
    let path = bundle.file(entry);
    let bytes = onnx::read_capped(&path, onnx::MAX_MODEL_BYTES, "model file")?;
    let actual = sha256_hex(&bytes);
    if actual != entry.sha256.to_ascii_lowercase() {
        return Err(RuntimeError::HashMismatch { path, expected: entry.sha256.clone(), actual });
    }
    let proto = onnx::decode(&bytes).map_err(|message| RuntimeError::Model { path: path.clone(), message })?;
    check_file(bundle, entry, &path, &proto)?;
    Ok((path, bytes, proto))
}

/// Checks made on every model file before either backend builds it: the default-domain opset
/// it imports is the manifest's `opset`, no constant tensor holds a NaN, and, when the file
/// describes itself (`metadata_props` of `mate export`, see `models/README.md`), that
/// description is the manifest's: task, variant, role, agent, contract version and manifest
/// hash. Files exported before models described themselves carry no `mate.*` keys and pass.
fn check_file(bundle: &Bundle, entry: &ModelEntry, path: &Path, proto: &onnx::pb::ModelProto) -> Result<()> {
    let m = bundle.manifest();
    let model_err = |message: String| RuntimeError::Model { path: path.to_path_buf(), message };
    let contract = |message: String| RuntimeError::Contract { path: path.to_path_buf(), message };
    match onnx::default_opset(proto).map_err(model_err)? {
        None => return Err(model_err("the model imports no default-domain opset".into())),
        Some(v) if v != i64::from(m.opset) => return Err(contract(format!("the model imports opset {v}, the manifest says {}", m.opset))),
        Some(_) => {}
    }
    onnx::check_no_nan(proto).map_err(model_err)?;
    let info = onnx::ModelInfo::of(proto);
    if !info.metadata.iter().any(|(k, _)| k.starts_with("mate.")) {
        return Ok(());
    }
    let role = serde_json::to_value(entry.role).ok().and_then(|v| v.as_str().map(str::to_string)).unwrap_or_default();
    let want: [(&str, Option<String>); 7] = [
        (onnx::keys::FORMAT, Some(crate::manifest::BUNDLE_FORMAT.to_string())),
        (onnx::keys::FORMAT_VERSION, Some(m.format_version.to_string())),
        (onnx::keys::TASK, Some(m.task.clone())),
        (onnx::keys::VARIANT, Some(m.variant.to_string())),
        (onnx::keys::ROLE, Some(role)),
        (onnx::keys::AGENT, entry.agent.map(|a| a.to_string())),
        (onnx::keys::MANIFEST_SHA256, Some(bundle.manifest_sha256().to_string())),
    ];
    for (key, expected) in want {
        let got = info.get(key);
        if got != expected.as_deref() {
            let show = |v: Option<&str>| v.map_or("absent".to_string(), |v| format!("{v:?}"));
            return Err(contract(format!(
                "metadata {key} is {}, the manifest gives {} (a model of another bundle?)",
                show(got),
                show(expected.as_deref())
            )));
        }
    }
    Ok(())
}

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

impl OrtModel {
    /// Build the session for `entry`, check it against the contract, and bind its tensors for
    /// `batch` rows.
    ///
    /// Session settings: one thread, no spinning, sequential execution (small models, many calls:
    /// a thread pool would only add wake-ups), every graph optimisation.
    fn load(path: PathBuf, bytes: &[u8], entry: &ModelEntry, batch: usize) -> Result<OrtModel> {
        let env = ortlib::environment()?;
        let session = Self::session(env, &path, bytes)?;
        check_outlets(&path, "input", session.inputs(), &entry.inputs)?;
        check_outlets(&path, "output", session.outputs(), &entry.outputs)?;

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

    fn path(&self) -> &Path {
        &self.path
    }

    fn run(&mut self, inputs: &[&[f32]], outputs: &mut [&mut [f32]]) -> Result<()> {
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

#[cfg(test)]
mod tests {
    //! Regression tests of hostile model files: graphs `onnx.checker` rejects, NaN weights,
    //! opsets and self-descriptions that disagree with the manifest. Each edits a real fixture
    //! model with the `prost` types, re-hashes it, and loads it with both backends.
    use super::*;
    use crate::team::{ActionSelection, Team};
    use prost::Message;

    fn fixture(name: &str) -> PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../../tests/fixtures/tiny_bundle").join(name)
    }

    fn copy_fixture(name: &str) -> tempfile::TempDir {
        let dir = tempfile::tempdir().unwrap();
        for entry in std::fs::read_dir(fixture(name)).unwrap() {
            let p = entry.unwrap().path();
            std::fs::copy(&p, dir.path().join(p.file_name().unwrap())).unwrap();
        }
        dir
    }

    fn edit_manifest(dir: &Path, f: impl FnOnce(&mut serde_json::Value)) {
        let path = dir.join("manifest.json");
        let mut v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
        f(&mut v);
        std::fs::write(&path, serde_json::to_string_pretty(&v).unwrap()).unwrap();
    }

    /// Rewrite `file` of the bundle in `dir` through `f` and record its new hash.
    fn edit_model(dir: &Path, file: &str, f: impl FnOnce(&mut onnx::pb::ModelProto)) {
        let path = dir.join(file);
        let mut model = onnx::decode(&std::fs::read(&path).unwrap()).unwrap();
        f(&mut model);
        let bytes = model.encode_to_vec();
        std::fs::write(&path, &bytes).unwrap();
        let digest = sha256_hex(&bytes);
        edit_manifest(dir, |v| {
            for m in v["models"].as_array_mut().unwrap() {
                if m["file"] == file {
                    m["sha256"] = digest.clone().into();
                }
            }
        });
    }

    /// The load error of each backend.
    fn load_errors(dir: &Path) -> Vec<RuntimeError> {
        let bundle = Bundle::open(dir).unwrap();
        Backend::ALL.iter().map(|&b| Team::load_with(&bundle, 2, ActionSelection::Greedy, b).expect_err("must not load")).collect()
    }

    fn graph(m: &mut onnx::pb::ModelProto) -> &mut onnx::pb::GraphProto {
        m.graph.as_mut().unwrap()
    }

    #[test]
    fn a_tensor_defined_twice_is_refused_by_both_backends() {
        // An extra node redefining the output of an earlier node that later nodes read: the
        // native backend used to let the second definition win silently.
        let dir = copy_fixture("mix");
        edit_model(dir.path(), "policy_0.onnx", |m| {
            let g = graph(m);
            let first = g.node.iter().find(|n| n.op_type() == "MatMul" || n.op_type() == "Gemm").unwrap().clone();
            let mut twin = onnx::pb::NodeProto {
                op_type: Some("Relu".into()),
                name: Some("twin".into()),
                input: vec![first.output[0].clone()],
                output: first.output.clone(),
                ..Default::default()
            };
            twin.domain = Some(String::new());
            let at = g.node.iter().position(|n| n.name == first.name).unwrap() + 1;
            g.node.insert(at, twin);
        });
        for err in load_errors(dir.path()) {
            let msg = err.to_string();
            assert!(msg.contains("policy_0.onnx"), "{msg}");
            if matches!(err, RuntimeError::Model { .. }) && msg.contains("native backend") {
                assert!(msg.contains("defined twice"), "{msg}");
            }
        }
    }

    #[test]
    fn nodes_out_of_topological_order_are_refused() {
        let dir = copy_fixture("mix");
        edit_model(dir.path(), "policy_0.onnx", |m| graph(m).node.reverse());
        let bundle = Bundle::open(dir.path()).unwrap();
        let err = Team::load_with(&bundle, 1, ActionSelection::Greedy, Backend::Native).unwrap_err().to_string();
        assert!(err.contains("no earlier node or initializer defines"), "{err}");
    }

    #[test]
    fn nan_weights_are_refused_by_both_backends() {
        let dir = copy_fixture("mix");
        edit_model(dir.path(), "encoder_1.onnx", |m| {
            let t = graph(m).initializer.iter_mut().find(|t| t.data_type() == onnx::FLOAT && t.dims.len() >= 2).unwrap();
            match &mut t.raw_data {
                Some(raw) => raw[..4].copy_from_slice(&f32::NAN.to_le_bytes()),
                None => t.float_data[0] = f32::NAN,
            }
        });
        for err in load_errors(dir.path()) {
            assert!(matches!(err, RuntimeError::Model { .. }), "{err}");
            assert!(err.to_string().contains("encoder_1.onnx") && err.to_string().contains("holds NaN (element 0)"), "{err}");
        }
    }

    #[test]
    fn nan_inputs_and_outputs_are_errors_not_actions() {
        let bundle = Bundle::open(fixture("mix")).unwrap();
        let m = bundle.manifest().clone();
        let mut obs = vec![0.5f32; m.n_agents * m.obs_dim];
        let mut actions = vec![0i64; m.n_agents];
        for backend in Backend::ALL {
            let mut team = Team::load_with(&bundle, 1, ActionSelection::Greedy, backend).unwrap();
            obs[m.obs_dim + 3] = f32::NAN;
            let err = team.act(&obs, &mut actions).unwrap_err();
            assert!(matches!(err, RuntimeError::Input { .. }), "{backend}: {err}");
            assert!(err.to_string().contains("policy_1.onnx input obs: expected no NaN, got NaN at element 3"), "{backend}: {err}");
            obs[m.obs_dim + 3] = 0.5;
            let mut rewards = vec![0.0f32; m.n_agents];
            rewards[1] = f32::NAN;
            let err = team.observe(&obs, &actions, &rewards, &[false]).unwrap_err();
            assert!(err.to_string().contains("encoder_1.onnx input reward"), "{backend}: {err}");
        }
        // infinite weights (allowed: they are not NaN) of opposite signs in the logits layer make
        // NaN logits from finite inputs: an error naming the output, not an argmax over NaN
        let dir = copy_fixture("mix");
        edit_model(dir.path(), "policy_0.onnx", |model| {
            let g = graph(model);
            let head = g.node.iter().rev().find(|n| matches!(n.op_type(), "MatMul" | "Gemm")).unwrap().input[1].clone();
            let t = g.initializer.iter_mut().find(|t| t.name() == head).unwrap();
            let n = t.dims.iter().product::<i64>() as usize;
            let inf: Vec<f32> = (0..n).map(|i| if i % 2 == 0 { f32::INFINITY } else { f32::NEG_INFINITY }).collect();
            t.raw_data = Some(inf.iter().flat_map(|v| v.to_le_bytes()).collect());
            t.float_data.clear();
        });
        let bundle = Bundle::open(dir.path()).unwrap();
        for backend in Backend::ALL {
            let mut team = Team::load_with(&bundle, 1, ActionSelection::Greedy, backend).unwrap();
            let err = team.act(&obs, &mut actions).unwrap_err();
            assert!(matches!(err, RuntimeError::Inference { .. }), "{backend}: {err}");
            assert!(err.to_string().contains("policy_0.onnx: inference failed: output logits holds NaN"), "{backend}: {err}");
        }
    }

    #[test]
    fn the_declared_opset_must_be_the_manifests() {
        let dir = copy_fixture("cen");
        edit_manifest(dir.path(), |v| v["opset"] = 16.into());
        for err in load_errors(dir.path()) {
            assert!(matches!(err, RuntimeError::Contract { .. }), "{err}");
            assert!(err.to_string().contains("imports opset 17, the manifest says 16"), "{err}");
        }
        let dir = copy_fixture("cen");
        edit_model(dir.path(), "encoder.onnx", |m| m.opset_import.retain(|o| !matches!(o.domain(), "" | "ai.onnx")));
        for err in load_errors(dir.path()) {
            assert!(err.to_string().contains("imports no default-domain opset"), "{err}");
        }
    }

    /// The `metadata_props` `mate export` writes, for `file` of the bundle in `dir`.
    fn describe(dir: &Path, file: &str, edit: impl Fn(&mut Vec<(String, String)>)) {
        let bundle = Bundle::open(dir).unwrap();
        let m = bundle.manifest().clone();
        let entry = m.models.iter().find(|e| e.file == file).unwrap().clone();
        let role = serde_json::to_value(entry.role).unwrap().as_str().unwrap().to_string();
        let mut props = vec![
            (onnx::keys::FORMAT.to_string(), "mate-team-bundle".to_string()),
            (onnx::keys::FORMAT_VERSION.into(), m.format_version.to_string()),
            (onnx::keys::TASK.into(), m.task.clone()),
            (onnx::keys::VARIANT.into(), m.variant.to_string()),
            (onnx::keys::ROLE.into(), role),
            (onnx::keys::MANIFEST_SHA256.into(), bundle.manifest_sha256().to_string()),
        ];
        if let Some(a) = entry.agent {
            props.push((onnx::keys::AGENT.into(), a.to_string()));
        }
        edit(&mut props);
        // the manifest hash does not cover the models' hashes, so re-hashing keeps it valid
        edit_model(dir, file, |model| {
            model.metadata_props =
                props.iter().map(|(k, v)| onnx::pb::StringStringEntryProto { key: Some(k.clone()), value: Some(v.clone()) }).collect();
        });
    }

    #[test]
    fn a_self_description_must_match_the_manifest() {
        let dir = copy_fixture("mix");
        describe(dir.path(), "policy_1.onnx", |_| {});
        describe(dir.path(), "mixer.onnx", |_| {});
        let bundle = Bundle::open(dir.path()).unwrap();
        for backend in Backend::ALL {
            Team::load_with(&bundle, 1, ActionSelection::Greedy, backend).unwrap();
        }
        let info = bundle.model_info(bundle.manifest().models.iter().find(|e| e.file == "policy_1.onnx").unwrap()).unwrap();
        assert_eq!(info.get(onnx::keys::AGENT), Some("1"));
        assert_eq!(info.get(onnx::keys::MANIFEST_SHA256), Some(bundle.manifest_sha256()));

        let cases: [(&str, &str, Option<&str>); 4] = [
            (onnx::keys::TASK, "metadata mate.task is \"lbf-8x8-2p-2f\"", Some("lbf-8x8-2p-2f")),
            (onnx::keys::AGENT, "metadata mate.agent is \"0\"", Some("0")),
            (onnx::keys::MANIFEST_SHA256, "metadata mate.manifest_sha256 is \"0000", Some("0000")),
            (onnx::keys::ROLE, "metadata mate.role is absent", None),
        ];
        for (key, needle, value) in cases {
            let dir = copy_fixture("mix");
            describe(dir.path(), "policy_1.onnx", |props| {
                props.retain(|(k, _)| k != key);
                if let Some(v) = value {
                    props.push((key.to_string(), v.to_string()));
                }
            });
            for err in load_errors(dir.path()) {
                assert!(matches!(err, RuntimeError::Contract { .. }), "{key}: {err}");
                assert!(err.to_string().contains("policy_1.onnx") && err.to_string().contains(needle), "{key}: {err}");
            }
        }
        // a model of another manifest: everything matches but the hash (here: another seed)
        let dir = copy_fixture("mix");
        describe(dir.path(), "policy_0.onnx", |_| {});
        edit_manifest(dir.path(), |v| v["provenance"]["seed_note"] = "another run".into());
        for err in load_errors(dir.path()) {
            assert!(err.to_string().contains("mate.manifest_sha256"), "{err}");
        }
    }

    #[test]
    fn batch_sizes_are_capped_before_allocation() {
        let bundle = Bundle::open(fixture("ind")).unwrap();
        for backend in Backend::ALL {
            let err = Team::load_with(&bundle, crate::team::MAX_BATCH + 1, ActionSelection::Greedy, backend).unwrap_err();
            assert!(matches!(err, RuntimeError::Input { .. }) && err.to_string().contains("1 to 65536"), "{err}");
        }
    }
}
