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

#[cfg(all(test, feature = "ort"))]
mod tests {
    //! Regression tests of hostile model files: graphs `onnx.checker` rejects, non-finite or
    //! external weights, opsets and self-descriptions that disagree with the manifest. Each edits a real fixture
    //! model with the `prost` types, re-hashes it, and loads it with both backends.
    use super::*;
    use crate::bundle::sha256_hex;
    use crate::contract::keys;
    use crate::onnx;
    use crate::team::{ActionSelection, Team};
    use prost::Message;
    use std::path::PathBuf;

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

    /// Rewrite `file` of the bundle in `dir` through `f` and record its new hash (in the
    /// manifest of a version-1 bundle, in `SHA256SUMS` of a version-2 one).
    fn edit_model(dir: &Path, file: &str, f: impl FnOnce(&mut onnx::pb::ModelProto)) {
        let path = dir.join(file);
        let mut model = onnx::decode(&std::fs::read(&path).unwrap()).unwrap();
        f(&mut model);
        let bytes = model.encode_to_vec();
        std::fs::write(&path, &bytes).unwrap();
        if dir.join("SHA256SUMS").exists() {
            write_sums(dir);
            return;
        }
        let digest = sha256_hex(&bytes);
        edit_manifest(dir, |v| {
            for m in v["models"].as_array_mut().unwrap() {
                if m["file"] == file {
                    m["sha256"] = digest.clone().into();
                }
            }
        });
    }

    /// `SHA256SUMS` of the model files of the bundle in `dir`.
    fn write_sums(dir: &Path) {
        let v: serde_json::Value = serde_json::from_slice(&std::fs::read(dir.join("manifest.json")).unwrap()).unwrap();
        let mut files: Vec<String> = v["models"].as_array().unwrap().iter().map(|m| m["file"].as_str().unwrap().to_string()).collect();
        files.sort();
        let lines: String = files.iter().map(|f| format!("{}  {f}\n", sha256_hex(&std::fs::read(dir.join(f)).unwrap()))).collect();
        std::fs::write(dir.join("SHA256SUMS"), lines).unwrap();
    }

    /// A copy of a fixture rewritten as format version 2.
    fn copy_fixture_v2(name: &str) -> tempfile::TempDir {
        let dir = copy_fixture(name);
        edit_manifest(dir.path(), |v| {
            v["format_version"] = 2.into();
            for m in v["models"].as_array_mut().unwrap() {
                m.as_object_mut().unwrap().remove("sha256");
            }
        });
        write_sums(dir.path());
        dir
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
    fn non_finite_weights_are_refused_by_both_backends() {
        for (value, what) in [(f32::NAN, "NaN"), (f32::INFINITY, "+inf"), (f32::NEG_INFINITY, "-inf")] {
            let dir = copy_fixture("mix");
            edit_model(dir.path(), "encoder_1.onnx", |m| {
                let t = graph(m).initializer.iter_mut().find(|t| t.data_type() == onnx::FLOAT && t.dims.len() >= 2).unwrap();
                match &mut t.raw_data {
                    Some(raw) => raw[..4].copy_from_slice(&value.to_le_bytes()),
                    None => t.float_data[0] = value,
                }
            });
            for err in load_errors(dir.path()) {
                assert!(matches!(err, RuntimeError::Model { .. }), "{err}");
                let msg = err.to_string();
                assert!(msg.contains("encoder_1.onnx") && msg.contains(&format!("holds {what} (element 0)")), "{msg}");
            }
        }
    }

    #[test]
    fn external_data_is_refused_by_both_backends_wherever_it_would_resolve() {
        // One initializer's data moved out to `weights.bin` beside the model: a real external-data
        // model, refused before either backend sees it (ONNX Runtime, given the bytes, would look
        // for the file in the working folder).
        let dir = copy_fixture("mix");
        let mut name = String::new();
        edit_model(dir.path(), "policy_0.onnx", |m| {
            let t = graph(m).initializer.iter_mut().find(|t| t.data_type() == onnx::FLOAT && t.raw_data.is_some()).unwrap();
            let raw = t.raw_data.take().unwrap();
            std::fs::write(dir.path().join("weights.bin"), &raw).unwrap();
            name = t.name().to_string();
            t.data_location = Some(onnx::pb::tensor_proto::DataLocation::External as i32);
            let entry = |k: &str, v: String| onnx::pb::StringStringEntryProto { key: Some(k.into()), value: Some(v) };
            t.external_data =
                vec![entry("location", "weights.bin".into()), entry("offset", "0".into()), entry("length", raw.len().to_string())];
        });
        let bundle = Bundle::open(dir.path()).unwrap();
        let entry = bundle.manifest().models.iter().find(|e| e.file == "policy_0.onnx").unwrap().clone();
        let errors = load_errors(dir.path()).into_iter().chain([bundle.model_info(&entry).unwrap_err()]);
        for err in errors {
            let msg = err.to_string();
            assert!(
                matches!(&err, RuntimeError::ExternalData { tensor, location, .. } if *tensor == format!("tensor {name}") && location == "weights.bin"),
                "{msg}"
            );
            assert!(msg.contains("policy_0.onnx") && msg.contains("save_as_external_data=False"), "{msg}");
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
        // finite weights and finite inputs can still make NaN logits (here sqrt(-exp(x)) after
        // the logits layer): an error naming the output, not an argmax over NaN
        let dir = copy_fixture("mix");
        edit_model(dir.path(), "policy_0.onnx", |model| {
            let g = graph(model);
            let logits = g.output[0].name().to_string();
            let last = g.node.iter_mut().find(|n| n.output.contains(&logits)).unwrap();
            last.output.iter_mut().filter(|o| **o == logits).for_each(|o| *o = "pre_logits".into());
            let unary = |op: &str, input: &str, output: &str| onnx::pb::NodeProto {
                op_type: Some(op.into()),
                name: Some(format!("{op}_nan")),
                domain: Some(String::new()),
                input: vec![input.into()],
                output: vec![output.into()],
                ..Default::default()
            };
            g.node.push(unary("Exp", "pre_logits", "exp_logits"));
            g.node.push(unary("Neg", "exp_logits", "neg_logits"));
            g.node.push(unary("Sqrt", "neg_logits", &logits));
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

    /// The `metadata_props` `mate export` writes, for `file` of the bundle in `dir`, with the
    /// bundle's manifest hash as [`Bundle::manifest_sha256`] gives it.
    fn describe(dir: &Path, file: &str, edit: impl Fn(&mut Vec<(String, String)>)) {
        let bundle = Bundle::open(dir).unwrap();
        let m = bundle.manifest().clone();
        let entry = m.models.iter().find(|e| e.file == file).unwrap().clone();
        let mut props = vec![
            (keys::FORMAT.to_string(), "mate-team-bundle".to_string()),
            (keys::FORMAT_VERSION.into(), m.format_version.to_string()),
            (keys::TASK.into(), m.task.clone()),
            (keys::VARIANT.into(), m.variant.to_string()),
            (keys::ROLE.into(), entry.role.name().to_string()),
            (keys::MANIFEST_SHA256.into(), bundle.manifest_sha256().to_string()),
        ];
        if let Some(a) = entry.agent {
            props.push((keys::AGENT.into(), a.to_string()));
        }
        edit(&mut props);
        // version 2: the hashes live in SHA256SUMS, so the manifest's bytes (and hash) stay;
        // version 1: the manifest's entries change, and the first described model sets the hash
        edit_model(dir, file, |model| {
            model.metadata_props =
                props.iter().map(|(k, v)| onnx::pb::StringStringEntryProto { key: Some(k.clone()), value: Some(v.clone()) }).collect();
        });
    }

    fn set_key(key: &'static str, value: Option<&'static str>) -> impl Fn(&mut Vec<(String, String)>) {
        move |props| {
            props.retain(|(k, _)| k != key);
            if let Some(v) = value {
                props.push((key.to_string(), v.to_string()));
            }
        }
    }

    #[test]
    fn a_self_description_must_match_the_manifest() {
        for v2 in [false, true] {
            let copy = |name: &str| if v2 { copy_fixture_v2(name) } else { copy_fixture(name) };
            let dir = copy("mix");
            describe(dir.path(), "policy_1.onnx", |_| {});
            describe(dir.path(), "mixer.onnx", |_| {});
            let bundle = Bundle::open(dir.path()).unwrap();
            if v2 {
                assert_eq!(bundle.manifest_sha256(), sha256_hex(&std::fs::read(dir.path().join("manifest.json")).unwrap()));
            }
            for backend in Backend::ALL {
                Team::load_with(&bundle, 1, ActionSelection::Greedy, backend).unwrap();
            }
            let info = bundle.model_info(bundle.manifest().models.iter().find(|e| e.file == "policy_1.onnx").unwrap()).unwrap();
            assert_eq!(info.get(keys::AGENT), Some("1"));
            assert_eq!(info.get(keys::FORMAT_VERSION), Some(if v2 { "2" } else { "1" }));
            assert_eq!(info.get(keys::MANIFEST_SHA256), Some(bundle.manifest_sha256()));

            let cases: [(&str, &str, Option<&str>); 4] = [
                (keys::TASK, "metadata mate.task is \"lbf-8x8-2p-2f\"", Some("lbf-8x8-2p-2f")),
                (keys::AGENT, "metadata mate.agent is \"0\"", Some("0")),
                (keys::FORMAT_VERSION, "metadata mate.format_version is \"3\"", Some("3")),
                (keys::ROLE, "metadata mate.role is absent", None),
            ];
            for (key, needle, value) in cases {
                let dir = copy("mix");
                describe(dir.path(), "policy_1.onnx", set_key(key, value));
                for err in load_errors(dir.path()) {
                    assert!(matches!(err, RuntimeError::Contract { .. }), "{key}: {err}");
                    assert!(err.to_string().contains("policy_1.onnx") && err.to_string().contains(needle), "{key}: {err}");
                }
            }
            // two models that disagree on the manifest hash: the later one (in manifest order) is named
            let dir = copy("mix");
            describe(dir.path(), "mixer.onnx", |_| {});
            describe(dir.path(), "policy_1.onnx", set_key(keys::MANIFEST_SHA256, Some("0000")));
            for err in load_errors(dir.path()) {
                let msg = err.to_string();
                let (file, needle) = if v2 {
                    ("policy_1.onnx", "metadata mate.manifest_sha256 is \"0000\", the manifest gives")
                } else {
                    ("mixer.onnx", "the bundle's first self-describing model carries \"0000\"")
                };
                assert!(matches!(err, RuntimeError::Contract { .. }) && msg.contains(file) && msg.contains(needle), "v2 {v2}: {msg}");
            }
        }
        // version 2 only: a model of another manifest (everything matches but the hash; here
        // the provenance differs) is refused. Version 1 cannot tell (the legacy rule).
        let dir = copy_fixture_v2("mix");
        describe(dir.path(), "policy_0.onnx", |_| {});
        edit_manifest(dir.path(), |v| v["provenance"]["seed_note"] = "another run".into());
        for err in load_errors(dir.path()) {
            assert!(err.to_string().contains("mate.manifest_sha256"), "{err}");
        }
        // version 1: a lone self-describing model sets the hash (the legacy rule asks only that
        // the models agree), and the bundle loads
        let dir = copy_fixture("mix");
        describe(dir.path(), "policy_1.onnx", set_key(keys::MANIFEST_SHA256, Some("0000")));
        let bundle = Bundle::open(dir.path()).unwrap();
        assert_eq!((bundle.manifest_sha256(), bundle.manifest_sha256_of().as_str()), ("0000", "without the models' hashes"));
        Team::load_with(&bundle, 1, ActionSelection::Greedy, Backend::Native).unwrap();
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
