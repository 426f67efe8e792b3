//! Reading ONNX model files: the protobuf types compiled from the vendored schema
//! (`proto/onnx.proto`, by `prost-build` in `build.rs`), size-capped reads of regular files, and
//! the checks both backends make before a model is handed to them: the declared opset against
//! the manifest, the model's own description (`metadata_props`, written by `mate export`)
//! against the manifest, and no NaN among the weights.
//!
//! Decoding is `prost`'s: every length is checked, strings must be UTF-8, nesting is limited,
//! and a truncated or corrupt file is an error naming the message and field, never a panic.

use crate::error::{Result, RuntimeError};
use prost::Message;
use std::io::Read;
use std::path::Path;

/// The types of `onnx.proto` (package `onnx`), generated at build time.
#[allow(missing_docs, clippy::all, clippy::pedantic, dead_code)]
pub(crate) mod pb {
    include!(concat!(env!("OUT_DIR"), "/onnx.rs"));
}

/// `TensorProto.DataType` codes the runtime reads.
pub(crate) const FLOAT: i32 = 1;
pub(crate) const INT64: i32 = 7;

/// The default (`ai.onnx`) operator-set versions this runtime accepts, in the manifest and in
/// every model: what the native backend implements (ONNX Runtime reads them all).
pub const SUPPORTED_OPSETS: std::ops::RangeInclusive<i64> = 7..=21;

/// Largest model file read (bytes). Exported models are a few hundred KiB; the cap keeps a
/// hostile file (a link to `/dev/zero`, a huge sparse file) from being read into memory.
pub const MAX_MODEL_BYTES: u64 = 256 << 20;

/// The `metadata_props` keys `mate export` writes into every model (see `models/README.md`).
pub mod keys {
    /// Always `mate-team-bundle`.
    pub const FORMAT: &str = "mate.format";
    /// The contract version (`format_version` of the manifest).
    pub const FORMAT_VERSION: &str = "mate.format_version";
    /// Task id the team was trained on.
    pub const TASK: &str = "mate.task";
    /// Task-embedding variant (`none`, `ind-mate`, ...).
    pub const VARIANT: &str = "mate.variant";
    /// `policy`, `encoder`, `joint_encoder` or `mixer`.
    pub const ROLE: &str = "mate.role";
    /// Agent index (policies and per-agent encoders only).
    pub const AGENT: &str = "mate.agent";
    /// SHA-256 of the bundle's manifest without the models' hashes ([`crate::Bundle::manifest_sha256`]).
    pub const MANIFEST_SHA256: &str = "mate.manifest_sha256";
}

/// Read a whole file that must be a regular file of at most `limit` bytes.
///
/// The type is checked before opening (a FIFO would block `open`, a device could be endless),
/// opened without blocking where the platform allows, checked again on the open handle (the
/// path may have been swapped), and at most `limit + 1` bytes are read.
pub(crate) fn read_capped(path: &Path, limit: u64, what: &str) -> Result<Vec<u8>> {
    let io = |source: std::io::Error| RuntimeError::Io { path: path.to_path_buf(), source };
    let refuse = |message: String| RuntimeError::Io { path: path.to_path_buf(), source: std::io::Error::other(message) };
    let meta = std::fs::metadata(path).map_err(io)?;
    if !meta.is_file() {
        return Err(refuse(format!("the {what} must be a regular file, this is {}", file_kind(&meta))));
    }
    if meta.len() > limit {
        return Err(refuse(format!("the {what} is {} bytes, more than the limit of {limit}", meta.len())));
    }
    let mut options = std::fs::OpenOptions::new();
    options.read(true);
    #[cfg(unix)]
    {
        use std::os::unix::fs::OpenOptionsExt;
        options.custom_flags(libc::O_NONBLOCK);
    }
    let file = options.open(path).map_err(io)?;
    let meta = file.metadata().map_err(io)?;
    if !meta.is_file() {
        return Err(refuse(format!("the {what} must be a regular file, this is {}", file_kind(&meta))));
    }
    let mut bytes = Vec::with_capacity(meta.len().min(limit) as usize);
    file.take(limit + 1).read_to_end(&mut bytes).map_err(io)?;
    if bytes.len() as u64 > limit {
        return Err(refuse(format!("the {what} is larger than the limit of {limit} bytes")));
    }
    Ok(bytes)
}

fn file_kind(meta: &std::fs::Metadata) -> &'static str {
    let t = meta.file_type();
    #[cfg(unix)]
    {
        use std::os::unix::fs::FileTypeExt;
        if t.is_fifo() {
            return "a FIFO";
        }
        if t.is_char_device() || t.is_block_device() {
            return "a device";
        }
        if t.is_socket() {
            return "a socket";
        }
    }
    if t.is_dir() {
        "a folder"
    } else {
        "not a regular file"
    }
}

/// Decode a serialised `ModelProto`; the message says what is wrong, for the caller to wrap
/// with the file's path.
pub(crate) fn decode(bytes: &[u8]) -> std::result::Result<pb::ModelProto, String> {
    let model = pb::ModelProto::decode(bytes).map_err(|e| format!("not an ONNX model ({e})"))?;
    if model.graph.is_none() {
        return Err("ModelProto has no graph (not an ONNX model?)".into());
    }
    Ok(model)
}

/// The version of the default-domain opset the model imports (`None`: it imports none). Two
/// imports of the default domain are an error, as in `onnx.checker`.
pub(crate) fn default_opset(model: &pb::ModelProto) -> std::result::Result<Option<i64>, String> {
    let mut found = None;
    for o in &model.opset_import {
        if matches!(o.domain(), "" | "ai.onnx") {
            if found.is_some() {
                return Err("the model imports the default opset twice".into());
            }
            found = Some(o.version());
        }
    }
    Ok(found)
}

/// The index of the first NaN of a float tensor, if any (tensors of other types: `None`).
pub(crate) fn first_nan(t: &pb::TensorProto) -> Option<usize> {
    if t.data_type() != FLOAT {
        return None;
    }
    match &t.raw_data {
        Some(raw) => raw.chunks_exact(4).position(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]).is_nan()),
        None => t.float_data.iter().position(|v| v.is_nan()),
    }
}

/// Every constant tensor of the main graph: initializers and `Constant` node values.
fn constants(g: &pb::GraphProto) -> impl Iterator<Item = &pb::TensorProto> {
    let attrs = g.node.iter().filter(|n| n.op_type() == "Constant").flat_map(|n| n.attribute.iter().filter_map(|a| a.t.as_ref()));
    g.initializer.iter().chain(attrs)
}

/// An error naming the first constant tensor of the graph that holds a NaN.
pub(crate) fn check_no_nan(model: &pb::ModelProto) -> std::result::Result<(), String> {
    let Some(g) = &model.graph else { return Ok(()) };
    for t in constants(g) {
        if let Some(i) = first_nan(t) {
            let name = if t.name().is_empty() { "a constant tensor".to_string() } else { format!("tensor {}", t.name()) };
            return Err(format!("{name} holds NaN (element {i}); the weights are damaged"));
        }
    }
    Ok(())
}

/// A model file's own description: what `mate export` writes into it and `mate-rt inspect` shows.
#[derive(Debug, Clone, Default, PartialEq, Eq, serde::Serialize)]
pub struct ModelInfo {
    /// `ModelProto.doc_string`.
    pub doc: String,
    /// `GraphProto.doc_string`.
    pub graph_doc: String,
    /// `producer_name producer_version`.
    pub producer: String,
    /// ONNX IR version.
    pub ir_version: i64,
    /// Default-domain opset, 0 if none is imported.
    pub opset: i64,
    /// Graph inputs (initializers excluded) and their doc strings, in order.
    pub inputs: Vec<(String, String)>,
    /// Graph outputs and their doc strings, in order.
    pub outputs: Vec<(String, String)>,
    /// `metadata_props`, in file order.
    pub metadata: Vec<(String, String)>,
}

impl ModelInfo {
    pub(crate) fn of(model: &pb::ModelProto) -> ModelInfo {
        let g = model.graph.clone().unwrap_or_default();
        let inits: std::collections::HashSet<&str> = g.initializer.iter().map(|t| t.name()).collect();
        let io = |v: &pb::ValueInfoProto| (v.name().to_string(), v.doc_string().to_string());
        ModelInfo {
            doc: model.doc_string().to_string(),
            graph_doc: g.doc_string().to_string(),
            producer: format!("{} {}", model.producer_name(), model.producer_version()).trim().to_string(),
            ir_version: model.ir_version(),
            opset: default_opset(model).ok().flatten().unwrap_or(0),
            inputs: g.input.iter().filter(|v| !inits.contains(v.name())).map(io).collect(),
            outputs: g.output.iter().map(io).collect(),
            metadata: model.metadata_props.iter().map(|p| (p.key().to_string(), p.value().to_string())).collect(),
        }
    }

    /// The value of metadata key `key`, if present.
    pub fn get(&self, key: &str) -> Option<&str> {
        self.metadata.iter().find(|(k, _)| k == key).map(|(_, v)| v.as_str())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn decode_errors_are_messages_not_panics() {
        assert!(decode(b"not onnx at all").unwrap_err().contains("not an ONNX model"));
        assert!(decode(&[]).unwrap_err().contains("no graph"));
        let bytes = std::fs::read(concat!(env!("CARGO_MANIFEST_DIR"), "/../../tests/fixtures/tiny_bundle/mix/policy_0.onnx")).unwrap();
        let model = decode(&bytes).unwrap();
        assert_eq!(default_opset(&model).unwrap(), Some(17));
        // every truncation is an error or a smaller message, never a panic
        for cut in (0..bytes.len()).step_by(97) {
            let _ = decode(&bytes[..cut]);
        }
        assert!(decode(&bytes[..bytes.len() - 3]).is_err());
        let mut twice = model.clone();
        twice.opset_import.push(pb::OperatorSetIdProto { domain: Some("ai.onnx".into()), version: Some(13) });
        assert!(default_opset(&twice).unwrap_err().contains("twice"));
    }

    #[test]
    fn nan_weights_are_found() {
        let bytes = std::fs::read(concat!(env!("CARGO_MANIFEST_DIR"), "/../../tests/fixtures/tiny_bundle/mix/policy_0.onnx")).unwrap();
        let mut model = decode(&bytes).unwrap();
        assert!(check_no_nan(&model).is_ok());
        let g = model.graph.as_mut().unwrap();
        let t = g.initializer.iter_mut().find(|t| t.data_type() == FLOAT && t.raw_data.as_ref().is_some_and(|r| r.len() >= 8)).unwrap();
        let name = t.name().to_string();
        t.raw_data.as_mut().unwrap()[4..8].copy_from_slice(&f32::NAN.to_le_bytes());
        let err = check_no_nan(&model).unwrap_err();
        assert!(err.contains(&name) && err.contains("element 1"), "{err}");
    }

    #[test]
    fn reads_are_capped_and_regular_files_only() {
        let dir = tempfile::tempdir().unwrap();
        let f = dir.path().join("m.onnx");
        std::fs::write(&f, [1u8; 100]).unwrap();
        assert_eq!(read_capped(&f, 100, "model").unwrap().len(), 100);
        let err = read_capped(&f, 99, "model").unwrap_err().to_string();
        assert!(err.contains("100 bytes, more than the limit of 99"), "{err}");
        let err = read_capped(dir.path(), 99, "model").unwrap_err().to_string();
        assert!(err.contains("a folder"), "{err}");
        #[cfg(unix)]
        {
            let link = dir.path().join("zero.onnx");
            std::os::unix::fs::symlink("/dev/zero", &link).unwrap();
            let err = read_capped(&link, MAX_MODEL_BYTES, "model").unwrap_err().to_string();
            assert!(err.contains("a device"), "{err}");
        }
    }
}
