//! Vector env (STUB).
/// Stub.
#[derive(Debug)]
pub struct VecEnv {}
/// Stub.
#[derive(Debug)]
pub enum AutoReset {}
