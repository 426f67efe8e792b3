//! Environment throughput benchmark, pure Rust (no Python), one thread.
//!
//! For each task: a single [`TaskEnv`] stepped with uniformly random actions, writing the
//! observations after every step (what a learner reads), resetting when an episode ends; and a
//! [`VecEnv`] of 64 instances stepped into caller-owned [`StepBuffers`] with autoreset (the path
//! the trainer uses; observations, rewards, flags and final observations are all written).
//! Actions come from a precomputed table so that drawing them is not timed.
//!
//! ```text
//! cargo run --release -p mate-envs --example bench                 # every built-in task
//! cargo run --release -p mate-envs --example bench -- rware-tiny-2ag lbf-8x8-2p-2f
//! MATE_BENCH_SECONDS=2 cargo run --release -p mate-envs --example bench
//! ```

use mate_envs::vector::StepBuffers;
use mate_envs::{AutoReset, Registry, Rng, TaskEnv, VecEnv};
use std::hint::black_box;
use std::time::Instant;

const NUM_ENVS: usize = 64;
const TABLE: usize = 1 << 16;

/// Uniform random actions, `TABLE` joint actions of `width` agents.
fn action_table(width: usize, n_actions: usize, seed: u64) -> Vec<i64> {
    let mut rng = Rng::new(seed);
    (0..TABLE * width).map(|_| rng.below(n_actions) as i64).collect()
}

struct Figures {
    /// env steps per CPU-second
    steps_per_s: f64,
    /// agent steps per CPU-second
    agent_steps_per_s: f64,
    /// env steps per wall-clock second
    wall_steps_per_s: f64,
    episodes: usize,
}

/// CPU time of the calling thread in seconds (Linux `/proc/thread-self/schedstat`), if readable.
/// On a shared machine this is the honest "one core" clock: wall time also counts the time other
/// processes hold the core.
fn thread_cpu_seconds() -> Option<f64> {
    let text = std::fs::read_to_string("/proc/thread-self/schedstat").ok()?;
    let ns: u64 = text.split_whitespace().next()?.parse().ok()?;
    Some(ns as f64 * 1e-9)
}

/// A clock: thread CPU time where available, else wall time.
struct Clock {
    wall: Instant,
    cpu: Option<f64>,
}

impl Clock {
    fn start() -> Self {
        Clock { wall: Instant::now(), cpu: thread_cpu_seconds() }
    }
    /// (seconds on this clock, wall seconds)
    fn elapsed(&self) -> (f64, f64) {
        let wall = self.wall.elapsed().as_secs_f64();
        match (self.cpu, thread_cpu_seconds()) {
            // a clock that does not advance (schedstats off) is no clock: use wall time
            (Some(a), Some(b)) if b > a || wall < 0.05 => (b - a, wall),
            _ => (wall, wall),
        }
    }
}

/// Run `body` in batches until `budget` seconds of thread CPU time have passed; return
/// (calls, CPU seconds, wall seconds).
fn timed(budget: f64, batch: usize, mut body: impl FnMut(usize)) -> (usize, f64, f64) {
    // warm-up (caches, branch predictors, page faults of the buffers)
    for i in 0..batch.min(1000) {
        body(i);
    }
    let clock = Clock::start();
    let mut calls = 0;
    loop {
        for _ in 0..batch {
            body(calls);
            calls += 1;
        }
        let (cpu, wall) = clock.elapsed();
        if cpu >= budget {
            return (calls, cpu, wall);
        }
    }
}

fn bench_single(reg: &Registry, id: &str, budget: f64) -> Figures {
    let task = reg.get(id).expect("task");
    let d = task.dims;
    let mut env = TaskEnv::new(task.clone(), Rng::new(1)).expect("env");
    env.reset().expect("reset");
    let table = action_table(d.n_agents, d.n_actions, 2);
    let mut rewards = vec![0f64; d.n_agents];
    let mut obs = vec![0f32; d.n_agents * d.obs_dim];
    let mut episodes = 0;
    let (steps, secs, wall) = timed(budget, 4096, |i| {
        let k = (i % TABLE) * d.n_agents;
        let status = env.step(&table[k..k + d.n_agents], &mut rewards).expect("step");
        if status.terminated || status.truncated {
            episodes += 1;
            env.reset().expect("reset");
        }
        env.write_obs(&mut obs).expect("obs");
        black_box(&obs);
        black_box(&rewards);
    });
    let sps = steps as f64 / secs;
    Figures { steps_per_s: sps, agent_steps_per_s: sps * d.n_agents as f64, wall_steps_per_s: steps as f64 / wall, episodes }
}

fn bench_vector(reg: &Registry, id: &str, budget: f64) -> Figures {
    let task = reg.get(id).expect("task");
    let d = task.dims;
    let (e, n, dd) = (NUM_ENVS, d.n_agents, d.obs_dim);
    let mut vec = VecEnv::new(task.clone(), e, 3, AutoReset::SameStep).expect("vec env");
    let mut obs = vec![0f32; e * n * dd];
    let mut final_obs = vec![0f32; e * n * dd];
    let mut rewards = vec![0f32; e * n];
    let mut terminated = vec![false; e];
    let mut truncated = vec![false; e];
    vec.reset(None, &mut obs).expect("reset");
    // a table of joint actions for the whole vector: TABLE / 64 distinct vector steps
    let rows = TABLE / 64;
    let table = action_table(e * n, d.n_actions, 4);
    let table = &table[..rows * e * n];
    let (steps, secs, wall) = timed(budget, 64, |i| {
        let k = (i % rows) * e * n;
        let bufs = StepBuffers {
            obs: &mut obs,
            rewards: &mut rewards,
            terminated: &mut terminated,
            truncated: &mut truncated,
            final_obs: &mut final_obs,
        };
        vec.step(&table[k..k + e * n], bufs).expect("step");
        black_box(&obs);
    });
    let episodes = vec.pop_episodes().len();
    let sps = (steps * e) as f64 / secs;
    Figures { steps_per_s: sps, agent_steps_per_s: sps * n as f64, wall_steps_per_s: (steps * e) as f64 / wall, episodes }
}

fn human(x: f64) -> String {
    if x >= 1e6 {
        format!("{:.2}M", x / 1e6)
    } else if x >= 1e3 {
        format!("{:.1}k", x / 1e3)
    } else {
        format!("{x:.0}")
    }
}

fn main() {
    let reg = Registry::builtin();
    let args: Vec<String> = std::env::args().skip(1).collect();
    let ids: Vec<String> = if args.is_empty() { reg.ids() } else { args };
    let seconds: f64 = std::env::var("MATE_BENCH_SECONDS").ok().and_then(|s| s.parse().ok()).unwrap_or(0.5);
    let clock = if thread_cpu_seconds().is_some() { "thread CPU time" } else { "wall time (no /proc/thread-self/schedstat)" };
    println!("mate-envs benchmark: one thread, uniformly random actions, observations written every step");
    println!(
        "single = one TaskEnv (step + write_obs, reset at episode end); vector = VecEnv of {NUM_ENVS} with autoreset into StepBuffers"
    );
    println!("{seconds} s of {clock} per measurement; figures are per second of that clock: env steps/s and agent steps/s (= env steps x agents)");
    println!("wall = env steps per wall-clock second (lower when other processes share the core)\n");
    println!(
        "{:<24} {:>3} {:>4} | {:>11} {:>13} {:>11} | {:>11} {:>13} {:>11} | {:>8}",
        "task", "N", "D", "single st/s", "single agt/s", "(wall st/s)", "vec64 st/s", "vec64 agt/s", "(wall st/s)", "episodes"
    );
    println!("{}", "-".repeat(130));
    for id in &ids {
        let task = match reg.get(id) {
            Ok(t) => t,
            Err(e) => {
                eprintln!("{e}");
                std::process::exit(2);
            }
        };
        let s = bench_single(&reg, id, seconds);
        let v = bench_vector(&reg, id, seconds);
        println!(
            "{:<24} {:>3} {:>4} | {:>11} {:>13} {:>11} | {:>11} {:>13} {:>11} | {:>8}",
            id,
            task.dims.n_agents,
            task.dims.obs_dim,
            human(s.steps_per_s),
            human(s.agent_steps_per_s),
            human(s.wall_steps_per_s),
            human(v.steps_per_s),
            human(v.agent_steps_per_s),
            human(v.wall_steps_per_s),
            s.episodes + v.episodes
        );
    }
}
