//! `mate-rt bench`: a team's inference latency at batch 1 and throughput batched, on real
//! observations of its task (env stepping not timed).

use super::{check_count, open_team_task, MAX_BENCH_STEPS, MAX_EPISODES};
use crate::cli::BenchArgs;
use crate::stats;
use anyhow::Result;
use mate_envs::{Registry, TaskSpec};
use mate_runtime::{ActionSelection, Backend, Bundle, Team};
use serde_json::json;
use std::io::Write;
use std::sync::Arc;
use std::time::Instant;

/// Time `steps` calls of act + observe on real observations of `task`, batch `batch`.
/// Also returns the seconds `Team::load_with` took (read, check, decode and build every model).
fn bench_inference(
    bundle: &Bundle,
    spec: &Arc<TaskSpec>,
    batch: usize,
    steps: usize,
    seed: u64,
    backend: Backend,
) -> Result<(f64, Vec<f64>)> {
    let d = spec.dims;
    let loading = Instant::now();
    let mut team = Team::load_with(bundle, batch, ActionSelection::Sample { seed }, backend)?;
    let load_s = loading.elapsed().as_secs_f64();
    let mut env = mate_envs::VecEnv::new(spec.clone(), batch, seed, mate_envs::AutoReset::SameStep)?;
    let (n, row) = (d.n_agents, d.n_agents * d.obs_dim);
    let mut obs = vec![0f32; batch * row];
    let mut next = vec![0f32; batch * row];
    let mut fin = vec![0f32; batch * row];
    let mut rew = vec![0f32; batch * n];
    let (mut term, mut trunc, mut done) = (vec![false; batch], vec![false; batch], vec![false; batch]);
    let mut actions = vec![0i64; batch * n];
    env.reset(Some(seed), &mut obs)?;
    let warmup = (steps / 10).max(10);
    let mut times = Vec::with_capacity(steps);
    for t in 0..warmup + steps {
        let start = Instant::now();
        team.act(&obs, &mut actions)?;
        let acted = start.elapsed();
        env.step(
            &actions,
            mate_envs::vector::StepBuffers {
                obs: &mut next,
                rewards: &mut rew,
                terminated: &mut term,
                truncated: &mut trunc,
                final_obs: &mut fin,
            },
        )?;
        for i in 0..batch {
            done[i] = term[i] || trunc[i];
        }
        let start = Instant::now();
        team.observe(&obs, &actions, &rew, &done)?;
        let observed = start.elapsed();
        std::mem::swap(&mut obs, &mut next);
        if t >= warmup {
            times.push((acted + observed).as_secs_f64());
        }
    }
    Ok((load_s, times))
}

pub fn run(reg: &Registry, args: BenchArgs) -> Result<()> {
    let BenchArgs { bundle: dir, task, steps, batch, seed, backend, json: as_json } = args;
    let backend = Backend::from(backend);
    check_count("--steps", steps, MAX_BENCH_STEPS)?;
    check_count("--batch", batch, MAX_EPISODES)?;
    let (bundle, spec) = open_team_task(reg, &dir, task.as_deref())?;
    let n = spec.dims.n_agents as f64;
    let (load_s, single) = bench_inference(&bundle, &spec, 1, steps, seed, backend)?;
    let per_agent_us: Vec<f64> = single.iter().map(|t| t * 1e6 / n).collect();
    let (_, batched) = bench_inference(&bundle, &spec, batch, (steps / 4).max(10), seed, backend)?;
    let batched_total: f64 = batched.iter().sum();
    let batched_rate = batched.len() as f64 * batch as f64 * n / batched_total;
    let single_rate = single.len() as f64 * n / single.iter().sum::<f64>();
    let (p50, p90, p99) =
        (stats::percentile(&per_agent_us, 50.0), stats::percentile(&per_agent_us, 90.0), stats::percentile(&per_agent_us, 99.0));
    let m = bundle.manifest();
    if as_json {
        let out = json!({
            "bundle": dir, "task": spec.id, "variant": m.variant.to_string(), "n_agents": m.n_agents, "backend": backend.name(),
            "kernels": if backend == Backend::Native { mate_runtime::native_kernels() } else { "onnxruntime" },
            "load_ms": load_s * 1e3, "models": m.models.len(),
            "batch1": {"steps": single.len(), "per_agent_step_us": {"mean": stats::mean(&per_agent_us), "p50": p50, "p90": p90, "p99": p99}, "agent_steps_per_s": single_rate},
            "batched": {"envs": batch, "steps": batched.len(), "agent_steps_per_s": batched_rate, "per_step_ms": stats::mean(&batched) * 1e3},
        });
        writeln!(std::io::stdout(), "{}", serde_json::to_string_pretty(&out)?)?;
    } else {
        writeln!(
            std::io::stdout(),
            "{} team on {} ({} agents), encoder + policy inference per step with the {backend} backend{} (env stepping not timed)",
            m.variant,
            spec.id,
            m.n_agents,
            if backend == Backend::Native { format!(" ({} kernels)", mate_runtime::native_kernels()) } else { String::new() }
        )?;
        writeln!(std::io::stdout(), "  load: {:.2} ms for {} models (read, checked, decoded, built)", load_s * 1e3, m.models.len())?;
        writeln!(std::io::stdout(), "  batch 1: per agent-step mean {:.2} µs, p50 {p50:.2}, p90 {p90:.2}, p99 {p99:.2} µs ({single_rate:.0} agent-steps/s, {} steps)", stats::mean(&per_agent_us), single.len())?;
        writeln!(
            std::io::stdout(),
            "  batch {batch}: {batched_rate:.0} agent-steps/s ({:.3} ms per step of {batch} envs, {} steps)",
            stats::mean(&batched) * 1e3,
            batched.len()
        )?;
    }
    Ok(())
}
