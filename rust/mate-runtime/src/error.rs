//! The runtime's typed errors. Every variant that concerns a file names it, and every mismatch
//! says what was expected and what was found, so a message alone is enough to fix the bundle.

use std::path::PathBuf;
use thiserror::Error;

/// Anything that can go wrong loading or running a team bundle.
#[derive(Debug, Error)]
pub enum RuntimeError {
    /// No ONNX Runtime shared library was found.
    #[error("cannot find the ONNX Runtime library: {0} (the native backend, `--backend native` / `Backend::Native`, needs none)")]
    OrtNotFound(String),
    /// The ONNX Runtime shared library exists but could not be loaded or initialised.
    #[error("cannot load ONNX Runtime from {path}: {message}")]
    OrtLoad {
        /// The library file.
        path: PathBuf,
        /// What ONNX Runtime or the loader said.
        message: String,
    },
    /// A file of the bundle could not be read.
    #[error("{path}: cannot read: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// A file of the bundle (manifest, checksum file, model) is a symbolic link or resolves
    /// outside the bundle folder: a bundle is the files in its folder, nothing a link points to.
    #[error("{path}: refused: {message}")]
    NotInBundle {
        /// The file, as named in the bundle folder.
        path: PathBuf,
        /// What it is, and what to do.
        message: String,
    },
    /// A model stores a tensor's data in an external file, which neither backend loads: its
    /// `location` would be resolved against whatever folder the loader runs in.
    #[error(
        "{path}: {tensor} keeps its data in the external file {location:?}; external data is never loaded (it would be looked \
         up relative to the working folder): export the model as one self-contained file (`mate export` does; with the onnx \
         package, `onnx.save(model, path, save_as_external_data=False)`)"
    )]
    ExternalData {
        /// The model file.
        path: PathBuf,
        /// `tensor NAME` (or `a constant tensor`).
        tensor: String,
        /// The `location` the tensor names.
        location: String,
    },
    /// The manifest is missing a field, malformed, or inconsistent with the contract.
    #[error("{path}: invalid manifest: {message}")]
    Manifest {
        /// The manifest file.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// A model file's SHA-256 differs from the one recorded for it (in the manifest entry of a
    /// version-1 bundle, in `SHA256SUMS` of a version-2 bundle).
    #[error("{path}: SHA-256 {actual} does not match {recorded_in} {expected}")]
    HashMismatch {
        /// The model file.
        path: PathBuf,
        /// Where the digest was recorded, as a possessive: `the manifest's`, `SHA256SUMS's`.
        recorded_in: String,
        /// The recorded digest.
        expected: String,
        /// The digest of the file on disk.
        actual: String,
    },
    /// The checksum file (`SHA256SUMS`) of a version-2 bundle is malformed, or does not list
    /// exactly the manifest's model files.
    #[error("{}{}: invalid checksum file: {message}", path.display(), line.map(|n| format!(":{n}")).unwrap_or_default())]
    Checksums {
        /// The checksum file.
        path: PathBuf,
        /// The line at fault (1-based), if the fault is on one line.
        line: Option<usize>,
        /// What is wrong.
        message: String,
    },
    /// ONNX Runtime could not load a model file (missing, truncated, not ONNX, ...).
    #[error("{path}: not a loadable ONNX model: {message}")]
    Model {
        /// The model file.
        path: PathBuf,
        /// What ONNX Runtime said.
        message: String,
    },
    /// A model's inputs or outputs disagree with its manifest entry.
    #[error("{path}: the model disagrees with the manifest: {message}")]
    Contract {
        /// The model file.
        path: PathBuf,
        /// The mismatch.
        message: String,
    },
    /// The bundle's sizes do not fit what the caller runs it on (agents, observation, actions).
    #[error("bundle {bundle} does not fit {target}: {message}")]
    DoesNotFit {
        /// The bundle folder.
        bundle: PathBuf,
        /// What it was checked against (a task id, say).
        target: String,
        /// Which size differs.
        message: String,
    },
    /// A buffer passed through the API has the wrong length or holds an invalid value.
    #[error("{what}: expected {expected}, got {got}")]
    Input {
        /// Which argument.
        what: String,
        /// Expected length or range.
        expected: String,
        /// What was passed.
        got: String,
    },
    /// ONNX Runtime failed while running a model.
    #[error("{path}: inference failed: {message}")]
    Inference {
        /// The model file.
        path: PathBuf,
        /// What ONNX Runtime said.
        message: String,
    },
}

/// `Result` with [`RuntimeError`].
pub type Result<T, E = RuntimeError> = std::result::Result<T, E>;

impl RuntimeError {
    pub(crate) fn input(what: impl Into<String>, expected: impl ToString, got: impl ToString) -> Self {
        RuntimeError::Input { what: what.into(), expected: expected.to_string(), got: got.to_string() }
    }
}
