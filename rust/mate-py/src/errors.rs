//! Rust error -> Python exception. The classes are declared once, in `python/mate/errors.py`
//! (so they can subclass both `MateError` and the matching builtin); this file maps each Rust
//! error kind to its class.

use mate_envs::EnvError;
use pyo3::exceptions::PyRuntimeError;
use pyo3::prelude::*;

/// The name of the `mate.errors` class for an error.
fn class_name(e: &EnvError) -> &'static str {
    match e {
        EnvError::UnknownTask { .. } => "UnknownTaskError",
        EnvError::InvalidAction { .. } | EnvError::ActionShape { .. } => "InvalidActionError",
        EnvError::BufferShape { .. } => "BufferError",
        EnvError::Layout { .. } => "LayoutError",
        EnvError::TaskFile { .. } => "TaskFileError",
        EnvError::Config { .. } => "ConfigError",
        EnvError::State { .. } => "StateError",
        EnvError::Lifecycle(_) => "LifecycleError",
        EnvError::Io { .. } => "MateIOError",
    }
}

/// Build a Python exception of the class `name` from `mate.errors` with `message`.
pub fn py_error(name: &str, message: String) -> PyErr {
    Python::attach(|py| {
        let class = py.import("mate.errors").and_then(|m| m.getattr(name));
        match class {
            Ok(cls) => match cls.call1((message.clone(),)) {
                Ok(inst) => PyErr::from_value(inst),
                Err(e) => e,
            },
            Err(_) => PyRuntimeError::new_err(format!("{name}: {message}")),
        }
    })
}

/// Convert an environment error into the matching Python exception, with layout line/column
/// also available as attributes.
pub fn to_py(e: EnvError) -> PyErr {
    let err = py_error(class_name(&e), e.to_string());
    if let EnvError::Layout { line, column, .. } = &e {
        Python::attach(|py| {
            let v = err.value(py);
            let _ = v.setattr("line", *line);
            let _ = v.setattr("column", *column);
        });
    }
    err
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
