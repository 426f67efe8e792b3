//! `mate-rt`: the Rust-side command line. Options are parsed by clap into a command, `run` does
//! the work, and errors become one message on stderr and exit code 2 (never a panic).
//!
//! `tasks` and `render` work on the environments alone; `eval`, `embed`, `render --bundle`,
//! `inspect` and `bench` run a trained team bundle (`mate export`) through `mate-runtime`.

mod embed_parquet;
mod output;
mod play;
mod stats;

use anyhow::{bail, Context, Result};
use clap::{Parser, Subcommand, ValueEnum};
use mate_envs::{Frame, Registry, Rng, TaskEnv, TaskSpec};
use mate_runtime::{ActionSelection, Backend, Bundle, Team};
use serde_json::json;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::sync::Arc;
use std::time::Instant;

/// MATE-RL runtime tools.
#[derive(Debug, Parser)]
#[command(name = "mate-rt", version, about)]
struct Cli {
    /// Register the tasks of a .toml/.json task file first (repeatable).
    #[arg(long = "tasks-file", global = true)]
    tasks_files: Vec<PathBuf>,
    #[command(subcommand)]
    command: Command,
}

/// Options shared by the commands that play episodes with a team.
#[derive(Debug, clap::Args)]
struct PlayArgs {
    /// Team bundle folder (written by `mate export`).
    bundle: PathBuf,
    /// Task id (default: the task the team was trained on).
    #[arg(long)]
    task: Option<String>,
    /// Episodes (one env instance each, run in one batch).
    #[arg(long, default_value_t = 8)]
    episodes: usize,
    /// Seed of the envs (stream i for env i) and of the action sampling.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Greedy actions (argmax of the logits) instead of sampling.
    #[arg(long)]
    greedy: bool,
    /// Inference engine.
    #[arg(long, value_enum, default_value_t = BackendArg::Ort)]
    backend: BackendArg,
}

/// `--backend`: which engine runs the bundle's models.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
enum BackendArg {
    /// ONNX Runtime (the shared library of the onnxruntime wheel, or ORT_DYLIB_PATH).
    Ort,
    /// mate-runtime's own interpreter: no ONNX Runtime needed, lowest latency; agrees with ONNX Runtime within 1e-5.
    Native,
}

impl From<BackendArg> for Backend {
    fn from(b: BackendArg) -> Backend {
        match b {
            BackendArg::Ort => Backend::OnnxRuntime,
            BackendArg::Native => Backend::Native,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
enum EmbedFormat {
    Csv,
    Jsonl,
    /// Apache Parquet: the CSV's columns, typed (INT64 ids, FLOAT values), zstd-compressed.
    Parquet,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// List the registered tasks.
    Tasks,
    /// Write a GIF of one episode: random play, or a trained team with --bundle.
    Render {
        /// Task id (default rware-tiny-2ag, or the bundle's task).
        #[arg(long)]
        task: Option<String>,
        /// A team bundle to play with instead of random actions.
        #[arg(long)]
        bundle: Option<PathBuf>,
        /// Greedy team actions (with --bundle).
        #[arg(long)]
        greedy: bool,
        /// Inference engine (with --bundle).
        #[arg(long, value_enum, default_value_t = BackendArg::Ort)]
        backend: BackendArg,
        /// Maximum steps (stops earlier at the episode's end).
        #[arg(long, default_value_t = 100)]
        steps: u32,
        /// Seed of the env and of the policy.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Pin one variant (layout) instead of drawing one.
        #[arg(long)]
        variant: Option<usize>,
        /// Output GIF path.
        #[arg(long, default_value = "out/random.gif")]
        out: PathBuf,
        /// Hundredths of a second per frame.
        #[arg(long, default_value_t = 8)]
        delay: u16,
        /// Also print the text rendering of the last frame.
        #[arg(long)]
        text: bool,
    },
    /// Evaluate a team: returns of N episodes with mean, IQM and a bootstrap 95% CI.
    Eval {
        #[command(flatten)]
        play: PlayArgs,
        /// Print JSON (per-episode returns included) instead of text.
        #[arg(long)]
        json: bool,
    },
    /// Write every agent's task embedding at every step (and Mix-MATE mixing weights).
    Embed {
        #[command(flatten)]
        play: PlayArgs,
        /// Output file.
        #[arg(long)]
        out: PathBuf,
        /// Output format (default: from the extension, .jsonl, .parquet or else CSV).
        #[arg(long, value_enum)]
        format: Option<EmbedFormat>,
    },
    /// Show a bundle's manifest and check it: hashes, contract, and (unless --no-load) the models.
    Inspect {
        /// Team bundle folder.
        bundle: PathBuf,
        /// Check the manifest and hashes (and show what each model file says of itself) only; do not load the models.
        #[arg(long)]
        no_load: bool,
        /// Load the models with this engine only (default: both; the native check may report an
        /// unsupported operator without failing).
        #[arg(long, value_enum)]
        backend: Option<BackendArg>,
        /// Print JSON.
        #[arg(long)]
        json: bool,
    },
    /// Inference latency (batch 1) and throughput (batched) of a team on real observations.
    Bench {
        /// Team bundle folder.
        bundle: PathBuf,
        /// Task id (default: the bundle's task).
        #[arg(long)]
        task: Option<String>,
        /// Timed steps per measurement.
        #[arg(long, default_value_t = 2000)]
        steps: usize,
        /// Envs of the batched measurement.
        #[arg(long, default_value_t = 64)]
        batch: usize,
        /// Seed.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Inference engine.
        #[arg(long, value_enum, default_value_t = BackendArg::Ort)]
        backend: BackendArg,
        /// Print JSON.
        #[arg(long)]
        json: bool,
    },
}

fn open_team_task(reg: &Registry, bundle_dir: &Path, task: Option<&str>) -> Result<(Bundle, Arc<TaskSpec>)> {
    let bundle = Bundle::open(bundle_dir)?;
    let task_id = task.unwrap_or(&bundle.manifest().task).to_string();
    let spec = reg.get(&task_id)?;
    let d = spec.dims;
    bundle.check_fits(&format!("task {task_id}"), d.n_agents, d.obs_dim, d.n_actions)?;
    Ok((bundle, spec))
}

fn selection(greedy: bool, seed: u64) -> ActionSelection {
    if greedy {
        ActionSelection::Greedy
    } else {
        ActionSelection::Sample { seed }
    }
}

/// The most episodes (envs in one batch) `eval` and `embed` run, and the most envs of `bench --batch`.
const MAX_EPISODES: usize = mate_runtime::MAX_BATCH;
/// The most steps of `render` (every frame is kept in memory until the GIF is written).
const MAX_RENDER_STEPS: u32 = 10_000;
/// The most timed steps of `bench`.
const MAX_BENCH_STEPS: usize = 1_000_000;

fn check_count(flag: &str, n: usize, max: usize) -> Result<()> {
    if n == 0 || n > max {
        bail!("{flag} must be between 1 and {max}, got {n}");
    }
    Ok(())
}

fn check_episodes(n: usize) -> Result<()> {
    check_count("--episodes", n, MAX_EPISODES)
}

fn cmd_eval(reg: &Registry, p: PlayArgs, as_json: bool) -> Result<()> {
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

fn cmd_embed(reg: &Registry, p: PlayArgs, out: PathBuf, format: Option<EmbedFormat>) -> Result<()> {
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
    output::check_destination(&out)?;
    let mut team = Team::load_with(&bundle, p.episodes, selection(p.greedy, p.seed), p.backend.into())?;
    let mut file = output::AtomicFile::create(&out)?;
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

#[allow(clippy::too_many_arguments)]
fn cmd_render(
    reg: &Registry,
    task: Option<String>,
    bundle: Option<PathBuf>,
    greedy: bool,
    backend: Backend,
    steps: u32,
    seed: u64,
    variant: Option<usize>,
    out: PathBuf,
    delay: u16,
    text: bool,
) -> Result<()> {
    check_count("--steps", steps as usize, MAX_RENDER_STEPS as usize)?;
    output::check_destination(&out)?;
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
    let mut file = output::AtomicFile::create(&out)?;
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

fn cmd_inspect(dir: PathBuf, no_load: bool, backend: Option<BackendArg>, as_json: bool) -> Result<()> {
    let bundle = Bundle::open(&dir)?;
    let wants = |b: BackendArg| !no_load && backend.is_none_or(|x| x == b);
    let loaded = if wants(BackendArg::Ort) {
        Team::load_with(&bundle, 2, ActionSelection::Greedy, Backend::OnnxRuntime)?;
        Some(mate_runtime::loaded_library().map(|p| p.display().to_string()).unwrap_or_default())
    } else {
        None
    };
    // Only an explicit `--backend native` makes a native failure an error: an operator outside
    // its set does not make the bundle invalid.
    let native = if !wants(BackendArg::Native) {
        None
    } else {
        match Team::load_with(&bundle, 2, ActionSelection::Greedy, Backend::Native) {
            Ok(_) => Some("ok".to_string()),
            Err(e) if backend.is_none() => Some(format!("not supported: {e}")),
            Err(e) => return Err(e.into()),
        }
    };
    let m = bundle.manifest();
    // what each file says of itself (checked against the manifest on the way); with --no-load a
    // file that cannot be decoded is reported, not fatal: only the hashes are checked then
    let infos: Vec<std::result::Result<mate_runtime::ModelInfo, String>> =
        m.models.iter().map(|e| bundle.model_info(e).map_err(|err| err.to_string())).collect();
    if as_json {
        let models = if loaded.is_some() || native.as_deref() == Some("ok") { "ok" } else { "not loaded" };
        let described: Vec<_> = m
            .models
            .iter()
            .zip(&infos)
            .map(|(e, i)| {
                let i = match i {
                    Ok(i) => i,
                    Err(err) => return json!({"file": e.file, "error": err}),
                };
                let docs = |v: &[(String, String)]| v.iter().map(|(n, d)| json!({"name": n, "doc": d})).collect::<Vec<_>>();
                json!({
                    "file": e.file, "doc": i.doc, "graph_doc": i.graph_doc, "producer": i.producer, "ir_version": i.ir_version,
                    "opset": i.opset, "inputs": docs(&i.inputs), "outputs": docs(&i.outputs),
                    "metadata": i.metadata.iter().map(|(k, v)| (k.clone(), json!(v))).collect::<serde_json::Map<String, serde_json::Value>>(),
                })
            })
            .collect();
        let out = json!({"bundle": dir, "format_version": m.format_version, "manifest": m, "manifest_sha256": bundle.manifest_sha256(),
            "manifest_sha256_of": bundle.manifest_sha256_of(), "files": described,
            "checks": {"manifest": "ok", "sha256": "ok", "models": models, "native": native}, "onnxruntime": loaded});
        writeln!(std::io::stdout(), "{}", serde_json::to_string_pretty(&out)?)?;
        return Ok(());
    }
    writeln!(std::io::stdout(), "bundle {}: {} team (algorithm {}) for {}", dir.display(), m.variant, m.algorithm, m.task)?;
    writeln!(
        std::io::stdout(),
        "  agents {}, obs {}, actions {}, actor hidden {}, encoder hidden {}, latent {}, embedding {}, opset {}",
        m.n_agents,
        m.obs_dim,
        m.n_actions,
        m.actor_hidden,
        m.encoder_hidden,
        m.latent_dim,
        m.embedding_dim,
        m.opset
    )?;
    writeln!(
        std::io::stdout(),
        "  {}; encoder state {:?}, embedding after an episode ends {:?}",
        if m.decentralised {
            "decentralised: every agent runs on its own observation, action and reward"
        } else {
            "NOT decentralised: one team-level encoder reads every agent's transition"
        },
        m.runtime.encoder_state,
        m.runtime.embedding_after_done
    )?;
    let p = &m.provenance;
    writeln!(std::io::stdout(), "  provenance: run {}, step {}, profile {}", p["run"], p["step"], p["profile"])?;
    let hashes = if m.format_version == 1 { "legacy: model hashes in the manifest" } else { "model hashes in SHA256SUMS" };
    writeln!(std::io::stdout(), "  format {} version {} ({hashes})", m.format, m.format_version)?;
    writeln!(std::io::stdout(), "  manifest sha256 ({}) {}", bundle.manifest_sha256_of(), bundle.manifest_sha256())?;
    for (e, info) in m.models.iter().zip(&infos) {
        let who = e.agent.map(|a| format!(" agent {a}")).unwrap_or_default();
        writeln!(
            std::io::stdout(),
            "  {:<16} {:?}{who}: ({}) -> ({})  sha256 {}",
            e.file,
            e.role,
            mate_runtime::describe(&e.inputs),
            mate_runtime::describe(&e.outputs),
            bundle.sha256(e).get(..16).unwrap_or_default()
        )?;
        describe_model(info)?;
    }
    match (&loaded, &native) {
        (Some(lib), _) => {
            writeln!(std::io::stdout(), "checks: manifest ok, sha256 ok, every model loads and matches the manifest (ONNX Runtime {lib})")?
        }
        (None, Some(n)) if n == "ok" => {
            writeln!(std::io::stdout(), "checks: manifest ok, sha256 ok, every model loads and matches the manifest (native backend)")?
        }
        _ => writeln!(std::io::stdout(), "checks: manifest ok, sha256 ok (models not loaded: --no-load)")?,
    }
    if let (Some(n), Some(_)) = (&native, &loaded) {
        writeln!(std::io::stdout(), "native backend: {n}")?;
    }
    Ok(())
}

/// The doc strings and metadata a model file carries, indented under its manifest line.
fn describe_model(info: &std::result::Result<mate_runtime::ModelInfo, String>) -> Result<()> {
    let mut out = std::io::stdout();
    let info = match info {
        Ok(info) => info,
        Err(e) => {
            writeln!(out, "      cannot read its description: {e}")?;
            return Ok(());
        }
    };
    if info.metadata.is_empty() && info.graph_doc.is_empty() {
        writeln!(out, "      (no description in the file: exported before models described themselves)")?;
        return Ok(());
    }
    if !info.graph_doc.is_empty() {
        writeln!(out, "      {}", info.graph_doc)?;
    }
    for (kind, tensors) in [("in", &info.inputs), ("out", &info.outputs)] {
        for (name, doc) in tensors.iter().filter(|(_, d)| !d.is_empty()) {
            writeln!(out, "      {kind:>3} {name}: {doc}")?;
        }
    }
    if !info.metadata.is_empty() {
        let pairs: Vec<String> = info.metadata.iter().map(|(k, v)| format!("{k}={v}")).collect();
        writeln!(out, "      metadata: {}", pairs.join(", "))?;
    }
    writeln!(out, "      producer {}, IR {}, opset {}", info.producer, info.ir_version, info.opset)?;
    Ok(())
}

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

#[allow(clippy::too_many_arguments)]
fn cmd_bench(
    reg: &Registry,
    dir: PathBuf,
    task: Option<String>,
    steps: usize,
    batch: usize,
    seed: u64,
    backend: Backend,
    as_json: bool,
) -> Result<()> {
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

fn run(cli: Cli) -> Result<()> {
    let mut reg = Registry::builtin();
    for f in &cli.tasks_files {
        reg.load_task_file(f)?;
    }
    match cli.command {
        Command::Tasks => {
            writeln!(std::io::stdout(), "{:28} {:>6} {:>5} {:>4} {:>5} {:>8}", "id", "agents", "obs", "acts", "limit", "variants")?;
            for t in reg.tasks() {
                let d = t.dims;
                writeln!(
                    std::io::stdout(),
                    "{:28} {:>6} {:>5} {:>4} {:>5} {:>8}",
                    t.id,
                    d.n_agents,
                    d.obs_dim,
                    d.n_actions,
                    d.episode_limit,
                    t.variants.len()
                )?;
            }
            Ok(())
        }
        Command::Render { task, bundle, greedy, backend, steps, seed, variant, out, delay, text } => {
            cmd_render(&reg, task, bundle, greedy, backend.into(), steps, seed, variant, out, delay, text)
        }
        Command::Eval { play, json } => cmd_eval(&reg, play, json),
        Command::Embed { play, out, format } => cmd_embed(&reg, play, out, format),
        Command::Inspect { bundle, no_load, backend, json } => cmd_inspect(bundle, no_load, backend, json),
        Command::Bench { bundle, task, steps, batch, seed, backend, json } => {
            cmd_bench(&reg, bundle, task, steps, batch, seed, backend.into(), json)
        }
    }
}

fn main() -> ExitCode {
    let result = run(Cli::parse()).and_then(|()| std::io::stdout().flush().context("cannot write to standard output"));
    match result {
        Ok(()) => ExitCode::SUCCESS,
        // the reader went away (`mate-rt tasks | head -1`): nothing left to say to anyone
        Err(e) if output::is_broken_pipe(&e) => ExitCode::SUCCESS,
        Err(e) => {
            // one line; if even stderr is gone, the exit code is all that is left
            let _ = writeln!(std::io::stderr(), "mate-rt: error: {e:#}");
            ExitCode::from(2)
        }
    }
}
