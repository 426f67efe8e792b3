//! One module per `mate-rt` subcommand, each a `run` from its parsed arguments (`crate::cli`) to
//! its output on stdout, and what they share: opening a bundle for a task, the action selection,
//! and the caps on counts that would otherwise be allocated unchecked.

pub mod bench;
pub mod embed;
pub mod eval;
pub mod inspect;
pub mod render;
pub mod tasks;

use anyhow::{bail, Result};
use mate_envs::{Registry, TaskSpec};
use mate_runtime::{ActionSelection, Bundle};
use std::path::Path;
use std::sync::Arc;

/// The most episodes (envs in one batch) `eval` and `embed` run, and the most envs of `bench --batch`.
pub const MAX_EPISODES: usize = mate_runtime::MAX_BATCH;
/// The most steps of `render` (every frame is kept in memory until the GIF is written).
pub const MAX_RENDER_STEPS: u32 = 10_000;
/// The most timed steps of `bench`.
pub const MAX_BENCH_STEPS: usize = 1_000_000;

/// Open the bundle and the task it plays (`task`, or the one it was trained on), and check that
/// the team fits the task. A bundle of a custom task carries its definition (`task_definition`),
/// registered here unless the same task is registered already (a `--tasks-file` with it).
pub fn open_team_task(reg: &Registry, bundle_dir: &Path, task: Option<&str>) -> Result<(Bundle, Arc<TaskSpec>)> {
    let bundle = Bundle::open(bundle_dir)?;
    let mut with_own;
    let reg = match &bundle.manifest().task_definition {
        Some(definition) => {
            with_own = reg.clone();
            let source = format!("the task_definition of {}", bundle_dir.join("manifest.json").display());
            let id = with_own.add_definition(&definition.to_string(), &source)?;
            if id != bundle.manifest().task {
                bail!("{source} defines task {id:?}, but the team was trained on {:?}", bundle.manifest().task);
            }
            &with_own
        }
        None => reg,
    };
    let task_id = task.unwrap_or(&bundle.manifest().task).to_string();
    let spec = reg.get(&task_id)?;
    let d = spec.dims;
    bundle.check_fits(&format!("task {task_id}"), d.n_agents, d.obs_dim, d.n_actions)?;
    Ok((bundle, spec))
}

/// `--greedy`, or sampling seeded by `--seed`.
pub fn selection(greedy: bool, seed: u64) -> ActionSelection {
    if greedy {
        ActionSelection::Greedy
    } else {
        ActionSelection::Sample { seed }
    }
}

/// `flag`'s value `n` must be in `1..=max`.
pub fn check_count(flag: &str, n: usize, max: usize) -> Result<()> {
    if n == 0 || n > max {
        bail!("{flag} must be between 1 and {max}, got {n}");
    }
    Ok(())
}

/// `--episodes` of `eval` and `embed`.
pub fn check_episodes(n: usize) -> Result<()> {
    check_count("--episodes", n, MAX_EPISODES)
}
