//! The command line as clap sees it: every subcommand, option, default and help text, written
//! once, here. `main.rs` parses it and hands each subcommand's arguments to its module under
//! `commands/`.

use clap::{Parser, Subcommand, ValueEnum};
use mate_runtime::Backend;
use std::path::PathBuf;

/// MATE-RL runtime tools.
#[derive(Debug, Parser)]
#[command(name = "mate-rt", version, about)]
pub struct Cli {
    /// Register the tasks of a .toml/.json task file first (repeatable).
    #[arg(long = "tasks-file", global = true)]
    pub tasks_files: Vec<PathBuf>,
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Debug, Subcommand)]
pub enum Command {
    /// List the registered tasks.
    Tasks,
    /// Write a GIF of one episode: random play, or a trained team with --bundle.
    Render(RenderArgs),
    /// Evaluate a team: returns of N episodes with mean, IQM and a bootstrap 95% CI.
    Eval(EvalArgs),
    /// Write every agent's task embedding at every step (and Mix-MATE mixing weights).
    Embed(EmbedArgs),
    /// Show a bundle's manifest and check it: hashes, contract, and (unless --no-load) the models.
    Inspect(InspectArgs),
    /// Inference latency (batch 1) and throughput (batched) of a team on real observations.
    Bench(BenchArgs),
}

// The argument structs carry no doc comment of their own: the subcommand's help is its
// variant's doc comment above.

/// Options shared by the commands that play episodes with a team.
#[derive(Debug, clap::Args)]
pub struct PlayArgs {
    /// Team bundle folder (written by `mate export`).
    pub bundle: PathBuf,
    /// Task id (default: the task the team was trained on).
    #[arg(long)]
    pub task: Option<String>,
    /// Episodes (one env instance each, run in one batch).
    #[arg(long, default_value_t = 8)]
    pub episodes: usize,
    /// Seed of the envs (stream i for env i) and of the action sampling.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Greedy actions (argmax of the logits) instead of sampling.
    #[arg(long)]
    pub greedy: bool,
    /// Inference engine.
    #[arg(long, value_enum, default_value_t = BackendArg::Ort)]
    pub backend: BackendArg,
}

/// `--backend`: which engine runs the bundle's models.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum BackendArg {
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
pub enum EmbedFormat {
    Csv,
    Jsonl,
    /// Apache Parquet: the CSV's columns, typed (INT64 ids, FLOAT values), zstd-compressed.
    Parquet,
}

#[derive(Debug, clap::Args)]
pub struct RenderArgs {
    /// Task id (default rware-tiny-2ag, or the bundle's task).
    #[arg(long)]
    pub task: Option<String>,
    /// A team bundle to play with instead of random actions.
    #[arg(long)]
    pub bundle: Option<PathBuf>,
    /// Greedy team actions (with --bundle).
    #[arg(long)]
    pub greedy: bool,
    /// Inference engine (with --bundle).
    #[arg(long, value_enum, default_value_t = BackendArg::Ort)]
    pub backend: BackendArg,
    /// Maximum steps (stops earlier at the episode's end).
    #[arg(long, default_value_t = 100)]
    pub steps: u32,
    /// Seed of the env and of the policy.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Pin one variant (layout) instead of drawing one.
    #[arg(long)]
    pub variant: Option<usize>,
    /// Output GIF path.
    #[arg(long, default_value = "out/random.gif")]
    pub out: PathBuf,
    /// Hundredths of a second per frame.
    #[arg(long, default_value_t = 8)]
    pub delay: u16,
    /// Also print the text rendering of the last frame.
    #[arg(long)]
    pub text: bool,
}

#[derive(Debug, clap::Args)]
pub struct EvalArgs {
    #[command(flatten)]
    pub play: PlayArgs,
    /// Print JSON (per-episode returns included) instead of text.
    #[arg(long)]
    pub json: bool,
}

#[derive(Debug, clap::Args)]
pub struct EmbedArgs {
    #[command(flatten)]
    pub play: PlayArgs,
    /// Output file.
    #[arg(long)]
    pub out: PathBuf,
    /// Output format (default: from the extension, .jsonl, .parquet or else CSV).
    #[arg(long, value_enum)]
    pub format: Option<EmbedFormat>,
}

#[derive(Debug, clap::Args)]
pub struct InspectArgs {
    /// Team bundle folder.
    pub bundle: PathBuf,
    /// Check the manifest and hashes (and show what each model file says of itself) only; do not load the models.
    #[arg(long)]
    pub no_load: bool,
    /// Load the models with this engine only (default: both; the native check may report an
    /// unsupported operator without failing).
    #[arg(long, value_enum)]
    pub backend: Option<BackendArg>,
    /// Print JSON.
    #[arg(long)]
    pub json: bool,
}

#[derive(Debug, clap::Args)]
pub struct BenchArgs {
    /// Team bundle folder.
    pub bundle: PathBuf,
    /// Task id (default: the bundle's task).
    #[arg(long)]
    pub task: Option<String>,
    /// Timed steps per measurement.
    #[arg(long, default_value_t = 2000)]
    pub steps: usize,
    /// Envs of the batched measurement.
    #[arg(long, default_value_t = 64)]
    pub batch: usize,
    /// Seed.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Inference engine.
    #[arg(long, value_enum, default_value_t = BackendArg::Ort)]
    pub backend: BackendArg,
    /// Print JSON.
    #[arg(long)]
    pub json: bool,
}
