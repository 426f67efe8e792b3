//! The episode loop shared by `eval`, `embed` and `bench`: a team acting in a vector env, one
//! call per step for all envs, collecting the first episode of every env (as Python's
//! `mate.maa2c.evaluate` does, so the two agree on the same seeds).

use anyhow::{Context, Result};
use indicatif::{ProgressBar, ProgressStyle};
use mate_envs::vector::{EpisodeRecord, StepBuffers};
use mate_envs::{AutoReset, TaskSpec, VecEnv};
use mate_runtime::Team;
use std::sync::Arc;

/// What a step callback sees, after the team acted and before the env stepped.
pub struct StepView<'a> {
    /// Observations the team acted on  # (E, N, D).
    pub obs: &'a [f32],
    /// Actions it chose  # (E, N).
    pub actions: &'a [i64],
    /// Step index inside each env's current episode  # (E,).
    pub episode_step: &'a [u32],
    /// Variant index of each env's current episode  # (E,).
    pub variants: &'a [usize],
    /// Whether each env is still in its first episode (the one that counts)  # (E,).
    pub counting: &'a [bool],
}

/// A progress bar on stderr (hidden when stderr is not a terminal).
pub fn progress(len: u64, what: &str) -> ProgressBar {
    let bar = ProgressBar::new(len);
    if let Ok(style) = ProgressStyle::with_template("{msg} [{bar:30}] {pos}/{len} ({elapsed})") {
        bar.set_style(style.progress_chars("=> "));
    }
    bar.set_message(what.to_string());
    bar
}

/// Run `episodes` envs of `task` (seeded with `seed`, stream `i` for env `i`) until each has
/// finished its first episode; returns those episodes in env order.
pub fn first_episodes(
    team: &mut Team,
    task: &Arc<TaskSpec>,
    episodes: usize,
    seed: u64,
    bar: &ProgressBar,
    mut on_step: impl FnMut(&mut Team, &StepView<'_>) -> Result<()>,
) -> Result<Vec<EpisodeRecord>> {
    let d = task.dims;
    let (e, n, row) = (episodes, d.n_agents, d.n_agents * d.obs_dim);
    let mut env = VecEnv::new(task.clone(), e, seed, AutoReset::SameStep)?;
    let mut obs = vec![0f32; e * row];
    let mut next_obs = vec![0f32; e * row];
    let mut final_obs = vec![0f32; e * row];
    let mut rewards = vec![0f32; e * n];
    let (mut term, mut trunc, mut done) = (vec![false; e], vec![false; e], vec![false; e]);
    let mut actions = vec![0i64; e * n];
    let mut episode_step = vec![0u32; e];
    let mut finished: Vec<Option<EpisodeRecord>> = vec![None; e];
    env.reset(Some(seed), &mut obs)?;
    team.reset();
    let max_steps = 10 * d.episode_limit as usize + 10;
    for _ in 0..max_steps {
        let variants = env.variants();
        team.act(&obs, &mut actions).context("team.act")?;
        let counting: Vec<bool> = finished.iter().map(Option::is_none).collect();
        on_step(team, &StepView { obs: &obs, actions: &actions, episode_step: &episode_step, variants: &variants, counting: &counting })?;
        env.step(
            &actions,
            StepBuffers {
                obs: &mut next_obs,
                rewards: &mut rewards,
                terminated: &mut term,
                truncated: &mut trunc,
                final_obs: &mut final_obs,
            },
        )?;
        for i in 0..e {
            done[i] = term[i] || trunc[i];
            episode_step[i] = if done[i] { 0 } else { episode_step[i] + 1 };
        }
        team.observe(&obs, &actions, &rewards, &done).context("team.observe")?;
        std::mem::swap(&mut obs, &mut next_obs);
        for ep in env.pop_episodes() {
            let slot = &mut finished[ep.env];
            if slot.is_none() {
                *slot = Some(ep);
                bar.inc(1);
            }
        }
        if finished.iter().all(Option::is_some) {
            break;
        }
    }
    bar.finish_and_clear();
    let missing = finished.iter().filter(|f| f.is_none()).count();
    if missing > 0 {
        anyhow::bail!("{missing} of {e} episodes did not finish within {max_steps} steps");
    }
    Ok(finished.into_iter().flatten().collect())
}
