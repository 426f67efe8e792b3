//! A closed loop in Rust: a team bundle acting in the environment of its task, with no Python.
//!
//! ```text
//! cargo run -p mate-runtime --example closed_loop -- [BUNDLE] [EPISODES] [--native] [--greedy] [--seed N]
//! ```
//!
//! `BUNDLE` defaults to the committed `models/lbf-8x8-2p-2f-mix-mate`, `EPISODES` to 8, the seed
//! to 0; actions are sampled unless `--greedy`; models run under ONNX Runtime unless `--native`.
//!
//! The loop is the one `mate-rt eval` runs (so the two print the same mean for the same
//! arguments): `EPISODES` environments of the bundle's task in one [`VecEnv`], one
//! [`Team::act`] / [`Team::observe`] per step for all of them, until each environment has
//! finished its first episode. The [`Team`] carries every agent's recurrent policy state and
//! task-encoder state from step to step and zeroes them where an episode ends; in an Ind-MATE or
//! Mix-MATE team each agent acts on its own observation and its encoder reads only its own
//! transition (decentralised execution). `mate-envs` is a dev-dependency, for examples only: the
//! runtime library itself knows nothing of environments.

use mate_envs::vector::{EpisodeRecord, StepBuffers};
use mate_envs::{AutoReset, Registry, VecEnv};
use mate_runtime::{ActionSelection, Backend, Bundle, Team};
use std::path::{Path, PathBuf};

type Result<T> = std::result::Result<T, Box<dyn std::error::Error>>;

struct Args {
    bundle: PathBuf,
    episodes: usize,
    seed: u64,
    backend: Backend,
    selection: ActionSelection,
}

fn parse_args() -> Result<Args> {
    let repo = Path::new(env!("CARGO_MANIFEST_DIR")).ancestors().nth(2).ok_or("no repository root")?;
    let default_bundle = repo.join("models/lbf-8x8-2p-2f-mix-mate");
    let (mut positional, mut native, mut greedy, mut seed) = (Vec::new(), false, false, 0u64);
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        match a.as_str() {
            "--native" => native = true,
            "--greedy" => greedy = true,
            "--seed" => seed = args.next().ok_or("--seed needs a value")?.parse()?,
            "-h" | "--help" => {
                println!("usage: closed_loop [BUNDLE] [EPISODES] [--native] [--greedy] [--seed N]");
                std::process::exit(0);
            }
            flag if flag.starts_with("--") => return Err(format!("unknown option {flag}").into()),
            _ => positional.push(a),
        }
    }
    if positional.len() > 2 {
        return Err(format!("expected at most BUNDLE and EPISODES, got {positional:?}").into());
    }
    let mut positional = positional.into_iter();
    let bundle = positional.next().map_or(default_bundle, PathBuf::from);
    let episodes: usize = positional.next().map_or(Ok(8), |n| n.parse())?;
    if episodes == 0 {
        return Err("EPISODES must be at least 1".into());
    }
    Ok(Args {
        bundle,
        episodes,
        seed,
        backend: if native { Backend::Native } else { Backend::default() },
        selection: if greedy { ActionSelection::Greedy } else { ActionSelection::Sample { seed } },
    })
}

fn main() -> Result<()> {
    let args = parse_args()?;
    let seed = args.seed; // seeds the environments and, when sampling, the agents' generators

    // The team and the environment of its task; the bundle must fit the task's sizes.
    let bundle = Bundle::open(&args.bundle)?; // manifest and model hashes checked
    let task = Registry::builtin().get(&bundle.manifest().task)?;
    let d = task.dims;
    bundle.check_fits(&format!("task {}", task.id), d.n_agents, d.obs_dim, d.n_actions)?;
    let e = args.episodes; // one environment per episode, all in one batch
    let mut team = Team::load_with(&bundle, e, args.selection, args.backend)?; // models checked
    let mut env = VecEnv::new(task.clone(), e, seed, AutoReset::SameStep)?;

    // Caller-owned buffers: observations (E, N, D), actions and rewards (E, N), flags (E,).
    let (n, row) = (d.n_agents, d.n_agents * d.obs_dim);
    let (mut obs, mut next_obs, mut final_obs) = (vec![0f32; e * row], vec![0f32; e * row], vec![0f32; e * row]);
    let (mut actions, mut rewards) = (vec![0i64; e * n], vec![0f32; e * n]);
    let (mut terminated, mut truncated, mut done) = (vec![false; e], vec![false; e], vec![false; e]);
    let mut first: Vec<Option<EpisodeRecord>> = vec![None; e];

    env.reset(Some(seed), &mut obs)?;
    team.reset();
    for _ in 0..10 * d.episode_limit as usize + 10 {
        // 1. every agent acts on its own observation, embedding and policy state
        team.act(&obs, &mut actions)?;
        // 2. the environments step; one that ends resets in the same step (its row of
        //    `next_obs` is then the new episode's first observation)
        let out = StepBuffers {
            obs: &mut next_obs,
            rewards: &mut rewards,
            terminated: &mut terminated,
            truncated: &mut truncated,
            final_obs: &mut final_obs,
        };
        env.step(&actions, out)?;
        for i in 0..e {
            done[i] = terminated[i] || truncated[i];
        }
        // 3. every agent's encoder consumes its transition (the observation it acted on, its
        //    action, its reward); states are zeroed where `done`
        team.observe(&obs, &actions, &rewards, &done)?;
        std::mem::swap(&mut obs, &mut next_obs);
        for ep in env.pop_episodes() {
            let slot = &mut first[ep.env];
            if slot.is_none() {
                *slot = Some(ep);
            }
        }
        if first.iter().all(Option::is_some) {
            break;
        }
    }
    let episodes: Vec<EpisodeRecord> = first.into_iter().collect::<Option<_>>().ok_or("some episodes did not finish")?;

    // The team's return of an episode is the sum of its agents' returns.
    let returns: Vec<f64> = episodes.iter().map(|ep| ep.agent_returns.iter().sum()).collect();
    let mean = returns.iter().sum::<f64>() / e as f64;
    let mean_length = episodes.iter().map(|ep| f64::from(ep.length)).sum::<f64>() / e as f64;
    let m = bundle.manifest();
    let mode = if matches!(args.selection, ActionSelection::Greedy) { "greedy" } else { "sampled" };
    println!(
        "{} team ({}) on {}: {e} episodes, seed {seed}, {mode} actions, {} backend",
        m.variant,
        args.bundle.display(),
        task.id,
        args.backend
    );
    println!("  return mean {mean:.4}  mean length {mean_length:.1}");
    let shown: Vec<String> = returns.iter().map(|r| format!("{r:.3}")).collect();
    println!("  returns [{}]", shown.join(", "));
    Ok(())
}
