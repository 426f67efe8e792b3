//! Task env (STUB).
/// Stub.
#[derive(Debug)]
pub struct TaskEnv {}
