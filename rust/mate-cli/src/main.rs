//! `mate-rt`: the Rust-side command line. Options are parsed by clap into a command
//! ([`cli`]), its module under [`commands`] does the work, and errors become one message on
//! stderr and exit code 2 (never a panic).
//!
//! `tasks` and `render` work on the environments alone; `eval`, `embed`, `render --bundle`,
//! `inspect` and `bench` run a trained team bundle (`mate export`) through `mate-runtime`.

mod cli;
mod commands;
mod embed_parquet;
mod output;
mod play;
mod stats;

use anyhow::{Context, Result};
use clap::Parser;
use cli::{Cli, Command};
use mate_envs::Registry;
use std::io::Write;
use std::process::ExitCode;

/// The registry (built-in tasks plus `--tasks-file`s), then the subcommand.
fn run(cli: Cli) -> Result<()> {
    let mut reg = Registry::builtin();
    for f in &cli.tasks_files {
        reg.load_task_file(f)?;
    }
    match cli.command {
        Command::Tasks => commands::tasks::run(&reg),
        Command::Render(args) => commands::render::run(&reg, args),
        Command::Eval(args) => commands::eval::run(&reg, args),
        Command::Embed(args) => commands::embed::run(&reg, args),
        Command::Inspect(args) => commands::inspect::run(args),
        Command::Bench(args) => commands::bench::run(&reg, args),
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
