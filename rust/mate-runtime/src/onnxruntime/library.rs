//! Finding and loading the ONNX Runtime shared library.
//!
//! `ort` is built with `load-dynamic`: nothing is downloaded or linked at build time. The library
//! is the one shipped in the `onnxruntime` Python wheel (`onnxruntime/capi/libonnxruntime.so.*`),
//! which the project's virtual environment already holds, or any file named by `ORT_DYLIB_PATH`.

use crate::error::{Result, RuntimeError};
use ort::environment::Environment;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

/// Environment variable naming the ONNX Runtime shared library explicitly.
pub const ORT_DYLIB_ENV: &str = "ORT_DYLIB_PATH";

static ENVIRONMENT: OnceLock<std::result::Result<(PathBuf, Environment), LoadFailure>> = OnceLock::new();

fn is_ort_library(name: &str) -> bool {
    (name.starts_with("libonnxruntime.so") || (name.starts_with("libonnxruntime") && name.ends_with(".dylib")) || name == "onnxruntime.dll")
        && !name.contains("providers")
}

/// `onnxruntime/capi/` folders of the Python environments at or above `start`:
/// `.venv/lib/python3.*/site-packages/...` (Unix) and `.venv/Lib/site-packages/...` (Windows).
fn capi_dirs_above(start: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    for dir in start.ancestors() {
        for venv in [dir.join(".venv"), dir.to_path_buf()] {
            out.extend(capi_dirs_in_venv(&venv));
        }
    }
    out
}

fn capi_dirs_in_venv(venv: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    for lib in ["lib", "lib64"] {
        if let Ok(entries) = std::fs::read_dir(venv.join(lib)) {
            let mut pythons: Vec<PathBuf> = entries
                .flatten()
                .map(|e| e.path())
                .filter(|p| p.file_name().is_some_and(|n| n.to_string_lossy().starts_with("python")))
                .collect();
            pythons.sort();
            out.extend(pythons.into_iter().map(|p| p.join("site-packages/onnxruntime/capi")));
        }
    }
    out.push(venv.join("Lib/site-packages/onnxruntime/capi"));
    out
}

fn library_in(dir: &Path) -> Option<PathBuf> {
    let mut libs: Vec<PathBuf> = std::fs::read_dir(dir)
        .ok()?
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.file_name().is_some_and(|n| is_ort_library(&n.to_string_lossy())))
        .collect();
    libs.sort();
    libs.pop()
}

/// Where the ONNX Runtime library is: `ORT_DYLIB_PATH` if set, else the `onnxruntime` wheel of
/// `$VIRTUAL_ENV`, or of a `.venv` at or above the current directory or the executable.
pub fn find_library() -> Result<PathBuf> {
    if let Some(path) = std::env::var_os(ORT_DYLIB_ENV).filter(|p| !p.is_empty()) {
        let path = PathBuf::from(path);
        if path.is_file() {
            return Ok(path);
        }
        return Err(RuntimeError::OrtNotFound(format!("{ORT_DYLIB_ENV}={} is not a file", path.display())));
    }
    let mut dirs = Vec::new();
    if let Some(venv) = std::env::var_os("VIRTUAL_ENV") {
        dirs.extend(capi_dirs_in_venv(Path::new(&venv)));
    }
    if let Ok(cwd) = std::env::current_dir() {
        dirs.extend(capi_dirs_above(&cwd));
    }
    if let Some(exe_dir) = std::env::current_exe().ok().as_deref().and_then(Path::parent) {
        dirs.extend(capi_dirs_above(exe_dir));
    }
    for dir in &dirs {
        if let Some(lib) = library_in(dir) {
            return Ok(lib);
        }
    }
    Err(RuntimeError::OrtNotFound(format!(
        "{ORT_DYLIB_ENV} is not set and no .venv with the onnxruntime wheel was found at or above the current directory or the executable; \
         install it (`.venv/bin/pip install -r requirements/export.txt`) or set {ORT_DYLIB_ENV} to libonnxruntime.so"
    )))
}

/// Why loading failed, kept so that every later call reports the same error.
#[derive(Debug, Clone)]
enum LoadFailure {
    NotFound(String),
    Load { path: PathBuf, message: String },
}

fn load() -> std::result::Result<(PathBuf, Environment), LoadFailure> {
    let path = find_library().map_err(|e| match e {
        RuntimeError::OrtNotFound(m) => LoadFailure::NotFound(m),
        other => LoadFailure::NotFound(other.to_string()),
    })?;
    let fail = |message: String| LoadFailure::Load { path: path.clone(), message };
    let builder = ort::init_from(&path).map_err(|e| fail(e.to_string()))?;
    let env = builder.with_name("mate-runtime").with_telemetry(false).build().map_err(|e| fail(e.to_string()))?;
    Ok((path, env))
}

/// The process-wide ONNX Runtime environment, loading the library on first use.
pub(crate) fn environment() -> Result<&'static Environment> {
    match ENVIRONMENT.get_or_init(load) {
        Ok((_, env)) => Ok(env),
        Err(LoadFailure::NotFound(m)) => Err(RuntimeError::OrtNotFound(m.clone())),
        Err(LoadFailure::Load { path, message }) => Err(RuntimeError::OrtLoad { path: path.clone(), message: message.clone() }),
    }
}

/// The library file that was loaded, once a model was loaded with ONNX Runtime.
pub fn loaded_library() -> Option<&'static Path> {
    ENVIRONMENT.get().and_then(|r| r.as_ref().ok()).map(|(p, _)| p.as_path())
}
