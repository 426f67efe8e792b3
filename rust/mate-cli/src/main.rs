//! `mate-rt`: the Rust-side command line. Options are parsed by clap into a validated command,
//! `run` does the work, and errors become one message on stderr and exit code 2.
//!
//! Today it lists tasks and renders random play to a GIF; the ONNX runtime will add `eval`,
//! `embed` and trained-team rendering on the same episode loop.

use anyhow::{bail, Context, Result};
use clap::{Parser, Subcommand};
use mate_envs::{Frame, Registry, Rng, TaskEnv};
use std::path::PathBuf;
use std::process::ExitCode;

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

#[derive(Debug, Subcommand)]
enum Command {
    /// List the registered tasks.
    Tasks,
    /// Write a GIF (and optionally the text frames) of one episode of random play.
    Render {
        /// Task id (see `mate-rt tasks`).
        #[arg(long, default_value = "rware-tiny-2ag")]
        task: String,
        /// Maximum steps (stops earlier at the episode's end).
        #[arg(long, default_value_t = 100)]
        steps: u32,
        /// Seed of the env and of the random policy.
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
}

fn run(cli: Cli) -> Result<()> {
    let mut reg = Registry::builtin();
    for f in &cli.tasks_files {
        reg.load_task_file(f)?;
    }
    match cli.command {
        Command::Tasks => {
            println!("{:28} {:>6} {:>5} {:>4} {:>5} {:>8}", "id", "agents", "obs", "acts", "limit", "variants");
            for t in reg.tasks() {
                let d = t.dims;
                println!("{:28} {:>6} {:>5} {:>4} {:>5} {:>8}", t.id, d.n_agents, d.obs_dim, d.n_actions, d.episode_limit, t.variants.len());
            }
        }
        Command::Render { task, steps, seed, variant, out, delay, text } => {
            if steps == 0 {
                bail!("--steps must be at least 1");
            }
            let spec = reg.get(&task)?;
            let d = spec.dims;
            let mut env = TaskEnv::new(spec, Rng::new(seed))?;
            env.set_fixed_variant(variant)?;
            env.reset()?;
            let mut policy = Rng::for_stream(seed, u64::MAX);
            let mut frames: Vec<Frame> = vec![env.render_rgb()?];
            let mut rewards = vec![0.0; d.n_agents];
            let mut actions = vec![0i64; d.n_agents];
            for _ in 0..steps {
                actions.iter_mut().for_each(|a| *a = policy.below(d.n_actions) as i64);
                let status = env.step(&actions, &mut rewards)?;
                frames.push(env.render_rgb()?);
                if status.done() {
                    break;
                }
            }
            if let Some(dir) = out.parent().filter(|p| !p.as_os_str().is_empty()) {
                std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
            }
            mate_envs::render::write_gif(&out, &frames, delay)?;
            if text {
                println!("{}", env.render_text()?);
            }
            let returns: Vec<String> = env.episode_returns().iter().map(|r| format!("{r:.3}")).collect();
            println!(
                "wrote {}: {} steps of random play on {task} (variant {}), returns [{}]",
                out.display(),
                env.episode_length(),
                spec_label(&env),
                returns.join(", ")
            );
        }
    }
    Ok(())
}

fn spec_label(env: &TaskEnv) -> String {
    env.task().variants[env.variant()].label.clone()
}

fn main() -> ExitCode {
    match run(Cli::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("mate-rt: error: {e:#}");
            ExitCode::from(2)
        }
    }
}
