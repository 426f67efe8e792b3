//! `mate-rt embed`: every agent's task embedding at every step of N episodes (and Mix-MATE's
//! mixing weights), as CSV, JSON lines or Parquet, written atomically.

use super::{check_episodes, open_team_task, selection};
use crate::cli::{EmbedArgs, EmbedFormat};
use crate::{embed_parquet, output, play};
use anyhow::{bail, Context, Result};
use mate_envs::Registry;
use mate_runtime::Team;
use serde_json::json;
use std::io::Write;

pub fn run(reg: &Registry, args: EmbedArgs) -> Result<()> {
    let EmbedArgs { play: p, out, format } = args;
    check_episodes(p.episodes)?;
    let (bundle, spec) = open_team_task(reg, &p.bundle, p.task.as_deref())?;
    let m = bundle.manifest().clone();
    if m.embedding_dim == 0 {
        bail!("bundle {} is a {} team without task embeddings; nothing to embed", p.bundle.display(), m.variant);
    }
    let format = format.unwrap_or(match out.extension().and_then(|e| e.to_str()) {
        Some("jsonl") => EmbedFormat::Jsonl,
        Some("parquet") => EmbedFormat::Parquet,
        _ => EmbedFormat::Csv,
    });
    output::check_destination(&out, &[&p.bundle])?;
    let mut team = Team::load_with(&bundle, p.episodes, selection(p.greedy, p.seed), p.backend.into())?;
    let mut file = output::AtomicFile::create(&out, &[&p.bundle])?;
    let w = file.writer();
    let (n, l, e) = (m.n_agents, m.latent_dim, m.embedding_dim);
    let mix = team.has_mixer();
    if let EmbedFormat::Csv = format {
        let mut cols: Vec<String> = ["episode", "step", "agent", "variant", "action"].iter().map(|s| s.to_string()).collect();
        cols.extend((0..l).map(|j| format!("mu_{j}")));
        cols.extend((0..l).map(|j| format!("logvar_{j}")));
        if mix {
            cols.push("mixing_weight".into());
        }
        writeln!(w, "{}", cols.join(","))?;
    }
    let mut table = embed_parquet::Columns::new(l, mix);
    let mut emb = vec![0f32; p.episodes * n * e];
    let mut weights = vec![0f32; p.episodes * n];
    let mut rows = 0usize;
    let bar = play::progress(p.episodes as u64, "episodes");
    play::first_episodes(&mut team, &spec, p.episodes, p.seed, &bar, |team, v| {
        team.embeddings(&mut emb)?;
        if mix {
            team.mixing_weights(v.obs, &mut weights)?;
        }
        for env in (0..v.counting.len()).filter(|&i| v.counting[i]) {
            for agent in 0..n {
                let x = &emb[(env * n + agent) * e..(env * n + agent + 1) * e];
                let (step, variant, action) = (v.episode_step[env], v.variants[env], v.actions[env * n + agent]);
                match format {
                    EmbedFormat::Csv => {
                        let mut line = format!("{env},{step},{agent},{variant},{action}");
                        for val in x {
                            line.push_str(&format!(",{val}"));
                        }
                        if mix {
                            line.push_str(&format!(",{}", weights[env * n + agent]));
                        }
                        writeln!(w, "{line}")?;
                    }
                    EmbedFormat::Jsonl => {
                        let mut rec = json!({"episode": env, "step": step, "agent": agent, "variant": variant, "action": action, "mu": &x[..l], "logvar": &x[l..]});
                        if mix {
                            rec["mixing_weight"] = json!(weights[env * n + agent]);
                        }
                        writeln!(w, "{rec}")?;
                    }
                    EmbedFormat::Parquet => {
                        let weight = if mix { Some(weights[env * n + agent]) } else { None };
                        table.push([env as i64, i64::from(step), agent as i64, variant as i64, action], x, weight);
                    }
                }
                rows += 1;
            }
        }
        Ok(())
    })?;
    if format == EmbedFormat::Parquet {
        table.write(&mut *w).with_context(|| format!("cannot write {}", out.display()))?;
    }
    file.commit()?;
    writeln!(
        std::io::stdout(),
        "wrote {}: {rows} rows ({} episodes × steps × {n} agents) of {} embeddings on {}",
        out.display(),
        p.episodes,
        m.variant,
        spec.id
    )?;
    Ok(())
}
