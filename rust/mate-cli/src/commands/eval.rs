//! `mate-rt eval`: a team's returns over N episodes (one env each, in one batch), with mean, IQM
//! and a bootstrap 95% CI, as text or JSON.

use super::{check_episodes, open_team_task, selection};
use crate::cli::EvalArgs;
use crate::{play, stats};
use anyhow::Result;
use mate_envs::Registry;
use mate_runtime::{Backend, Team};
use serde_json::json;
use std::io::Write;
use std::time::Instant;

pub fn run(reg: &Registry, args: EvalArgs) -> Result<()> {
    let (p, as_json) = (args.play, args.json);
    check_episodes(p.episodes)?;
    let (bundle, spec) = open_team_task(reg, &p.bundle, p.task.as_deref())?;
    let mut team = Team::load_with(&bundle, p.episodes, selection(p.greedy, p.seed), p.backend.into())?;
    let bar = play::progress(p.episodes as u64, "episodes");
    let start = Instant::now();
    let eps = play::first_episodes(&mut team, &spec, p.episodes, p.seed, &bar, |_, _| Ok(()))?;
    let wall = start.elapsed().as_secs_f64();
    let returns: Vec<f64> = eps.iter().map(|e| e.agent_returns.iter().sum()).collect();
    let lengths: Vec<u32> = eps.iter().map(|e| e.length).collect();
    let (mean, iqm) = (stats::mean(&returns), stats::iqm(&returns));
    let (lo, hi) = stats::bootstrap_ci(&returns, 0.95, 10_000, p.seed);
    let m = bundle.manifest();
    if as_json {
        let out = json!({
            "bundle": p.bundle, "task": spec.id, "variant": m.variant.to_string(), "episodes": returns.len(), "seed": p.seed,
            "greedy": p.greedy, "backend": Backend::from(p.backend).name(), "mean": mean, "iqm": iqm, "ci95": [lo, hi], "returns": returns, "lengths": lengths,
            "agent_returns": eps.iter().map(|e| e.agent_returns.clone()).collect::<Vec<_>>(),
            "variants": eps.iter().map(|e| e.variant).collect::<Vec<_>>(), "wall_s": wall,
        });
        writeln!(std::io::stdout(), "{}", serde_json::to_string_pretty(&out)?)?;
    } else {
        let mode = if p.greedy { "greedy" } else { "sampled" };
        writeln!(
            std::io::stdout(),
            "{} team ({}) on {}: {} episodes, seed {}, {mode} actions",
            m.variant,
            p.bundle.display(),
            spec.id,
            returns.len(),
            p.seed
        )?;
        writeln!(
            std::io::stdout(),
            "  return mean {mean:.4}  IQM {iqm:.4}  95% CI [{lo:.4}, {hi:.4}]  mean length {:.1}",
            lengths.iter().map(|&l| f64::from(l)).sum::<f64>() / lengths.len() as f64
        )?;
        let shown: Vec<String> = returns.iter().take(16).map(|r| format!("{r:.3}")).collect();
        writeln!(std::io::stdout(), "  returns [{}{}]", shown.join(", "), if returns.len() > 16 { ", ..." } else { "" })?;
    }
    Ok(())
}
