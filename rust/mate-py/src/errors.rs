//! Rust error -> Python exception.
//!
//! The classes are declared once, in `python/mate/errors.py` (so each can subclass both
//! `MateError` and the builtin that fits it, e.g. `KeyError` for an unknown task), and imported
//! once into the binding with `import_exception!`: pyo3 caches each class object the first time it
//! is used, so no raise looks a class up by name. [`check_classes`] runs at module import and fails
//! the import if `mate.errors` lacks a class, so a missing class can never surface later as a panic
//! or a silent fallback to a builtin.

use mate_envs::EnvError;
use pyo3::prelude::*;
use pyo3::types::PyType;
use pyo3::PyTypeInfo;

pyo3::import_exception!(mate.errors, UnknownTaskError);
pyo3::import_exception!(mate.errors, InvalidActionError);
pyo3::import_exception!(mate.errors, BufferError);
pyo3::import_exception!(mate.errors, TaskFileError);
pyo3::import_exception!(mate.errors, LayoutError);
pyo3::import_exception!(mate.errors, ConfigError);
pyo3::import_exception!(mate.errors, StateError);
pyo3::import_exception!(mate.errors, LifecycleError);
pyo3::import_exception!(mate.errors, MateIOError);

/// The class names this module imports from `mate.errors`.
const CLASSES: [&str; 9] = [
    "UnknownTaskError",
    "InvalidActionError",
    "BufferError",
    "TaskFileError",
    "LayoutError",
    "ConfigError",
    "StateError",
    "LifecycleError",
    "MateIOError",
];

/// Import `mate.errors` and check that every class the binding raises is there and is an
/// exception class; then resolve (and so cache) each imported class. Called from the module's
/// init so that a mismatch is an `ImportError` at `import mate._core`.
pub fn check_classes(py: Python<'_>) -> PyResult<()> {
    let module = py.import("mate.errors")?;
    for name in CLASSES {
        let obj = module.getattr(name).map_err(|_| {
            pyo3::exceptions::PyImportError::new_err(format!(
                "mate.errors has no class {name}; the package and its compiled module disagree"
            ))
        })?;
        let is_exception = obj.downcast::<PyType>().map(|t| t.is_subclass_of::<pyo3::exceptions::PyException>()).unwrap_or(Ok(false))?;
        if !is_exception {
            return Err(pyo3::exceptions::PyImportError::new_err(format!("mate.errors.{name} is not an exception class")));
        }
    }
    // Every name is present and an exception class, so resolving the cached types cannot fail.
    let _ = (
        UnknownTaskError::type_object(py),
        InvalidActionError::type_object(py),
        BufferError::type_object(py),
        TaskFileError::type_object(py),
        LayoutError::type_object(py),
        ConfigError::type_object(py),
        StateError::type_object(py),
        LifecycleError::type_object(py),
        MateIOError::type_object(py),
    );
    Ok(())
}

/// Convert an environment error into the matching Python exception; layout errors also carry
/// `line` and `column` attributes.
pub fn to_py(e: EnvError) -> PyErr {
    let msg = e.to_string();
    match e {
        EnvError::UnknownTask { .. } => UnknownTaskError::new_err(msg),
        EnvError::InvalidAction { .. } | EnvError::ActionShape { .. } => InvalidActionError::new_err(msg),
        EnvError::BufferShape { .. } => BufferError::new_err(msg),
        EnvError::Layout { line, column, .. } => Python::attach(|py| {
            let err = LayoutError::new_err(msg);
            let v = err.value(py);
            // Setting an attribute on a fresh exception instance cannot fail in practice; if it
            // did, the error with its message is still the right one to raise.
            let _ = v.setattr("line", line);
            let _ = v.setattr("column", column);
            err
        }),
        EnvError::TaskFile { .. } => TaskFileError::new_err(msg),
        EnvError::Config { .. } => ConfigError::new_err(msg),
        EnvError::State { .. } => StateError::new_err(msg),
        EnvError::Lifecycle(_) => LifecycleError::new_err(msg),
        EnvError::Io { .. } => MateIOError::new_err(msg),
    }
}

/// `Result` to `PyResult`.
pub trait IntoPy<T> {
    /// Map the error with [`to_py`].
    fn py(self) -> PyResult<T>;
}

impl<T> IntoPy<T> for Result<T, EnvError> {
    fn py(self) -> PyResult<T> {
        self.map_err(to_py)
    }
}
