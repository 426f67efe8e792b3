//! Task registry (STUB).
use crate::env::EnvConfig;
/// A task.
#[derive(Debug, Clone)]
pub struct TaskSpec {
    /// Id.
    pub id: String,
    /// Variants.
    pub variants: Vec<EnvConfig>,
}
/// Registry.
#[derive(Debug, Clone, Default)]
pub struct Registry {}
