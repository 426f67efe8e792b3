//! `mate-rt render`: a GIF of one episode, of random play or of a trained team (`--bundle`).

use super::{check_count, open_team_task, selection, MAX_RENDER_STEPS};
use crate::cli::RenderArgs;
use crate::output;
use anyhow::{Context, Result};
use mate_envs::{Frame, Registry, Rng, TaskEnv};
use mate_runtime::{Backend, Team};
use std::io::Write;

pub fn run(reg: &Registry, args: RenderArgs) -> Result<()> {
    let RenderArgs { task, bundle, greedy, backend, steps, seed, variant, out, delay, text } = args;
    let backend = Backend::from(backend);
    check_count("--steps", steps as usize, MAX_RENDER_STEPS as usize)?;
    let inputs: Vec<&std::path::Path> = bundle.iter().map(|b| b.as_path()).collect();
    output::check_destination(&out, &inputs)?;
    let (mut team, spec, who) = match &bundle {
        Some(dir) => {
            let (b, spec) = open_team_task(reg, dir, task.as_deref())?;
            let who = format!("the {} team {}", b.manifest().variant, dir.display());
            (Some(Team::load_with(&b, 1, selection(greedy, seed), backend)?), spec, who)
        }
        None => (None, reg.get(task.as_deref().unwrap_or("rware-tiny-2ag"))?, "random play".to_string()),
    };
    let d = spec.dims;
    let mut env = TaskEnv::new(spec.clone(), Rng::new(seed))?;
    env.set_fixed_variant(variant)?;
    env.reset()?;
    let mut policy = Rng::for_stream(seed, u64::MAX);
    let mut frames: Vec<Frame> = vec![env.render_rgb()?];
    let mut rewards = vec![0.0; d.n_agents];
    let mut rewards_f32 = vec![0f32; d.n_agents];
    let mut actions = vec![0i64; d.n_agents];
    let mut obs = vec![0f32; d.n_agents * d.obs_dim];
    for _ in 0..steps {
        match team.as_mut() {
            Some(team) => {
                env.write_obs(&mut obs)?;
                team.act(&obs, &mut actions)?;
            }
            None => actions.iter_mut().for_each(|a| *a = policy.below(d.n_actions) as i64),
        }
        let status = env.step(&actions, &mut rewards)?;
        if let Some(team) = team.as_mut() {
            rewards_f32.iter_mut().zip(&rewards).for_each(|(o, r)| *o = *r as f32);
            team.observe(&obs, &actions, &rewards_f32, &[status.done()])?;
        }
        frames.push(env.render_rgb()?);
        if status.done() {
            break;
        }
    }
    let mut file = output::AtomicFile::create(&out, &inputs)?;
    output::write_gif(file.writer(), &frames, delay).with_context(|| format!("cannot write {}", out.display()))?;
    file.commit()?;
    if text {
        writeln!(std::io::stdout(), "{}", env.render_text()?)?;
    }
    let returns: Vec<String> = env.episode_returns().iter().map(|r| format!("{r:.3}")).collect();
    let label = env.task().variants[env.variant()].label.clone();
    writeln!(
        std::io::stdout(),
        "wrote {}: {} steps of {who} on {} (variant {label}), returns [{}]",
        out.display(),
        env.episode_length(),
        spec.id,
        returns.join(", ")
    )?;
    Ok(())
}
