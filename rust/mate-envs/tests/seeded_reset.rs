//! A seeded reset is a function of the seed alone: on any instance, whatever it did before (steps,
//! episodes, other variants, other seeds), `reset` with seed `s` gives the state, observations and
//! following trajectory of a fresh instance's seeded reset. Checked for every registered task,
//! for the single env and for the vector env.

use mate_envs::lbf::LbfConfig;
use mate_envs::registry::Variant;
use mate_envs::vector::StepBuffers;
use mate_envs::{AutoReset, EnvConfig, Registry, Rng, TaskEnv, TaskSpec, VecEnv};
use proptest::prelude::*;
use serde_json::Value;
use std::sync::Arc;

/// A seeded reset (the operation under test).
fn seeded_reset(env: &mut TaskEnv, seed: u64) {
    env.reset_seeded(Rng::new(seed)).unwrap();
}

fn obs(env: &TaskEnv) -> Vec<f32> {
    let d = env.dims();
    let mut o = vec![0f32; d.n_agents * d.obs_dim];
    env.write_obs(&mut o).unwrap();
    o
}

/// `steps` uniformly random joint actions from `rng`, resetting (unseeded) whenever an episode ends.
fn random_history(env: &mut TaskEnv, rng: &mut Rng, steps: usize) {
    let d = env.dims();
    let mut rewards = vec![0f64; d.n_agents];
    for _ in 0..steps {
        let acts: Vec<i64> = (0..d.n_agents).map(|_| rng.below(d.n_actions) as i64).collect();
        if env.step(&acts, &mut rewards).unwrap().done() {
            env.reset().unwrap();
        }
    }
}

/// Everything observable after one step, for trajectory comparison.
type Trace = Vec<(Vec<f32>, Vec<u64>, bool, bool, Value)>;

/// Play the fixed action sequence derived from `actions_seed` for `steps` steps (unseeded resets
/// at episode ends, so the following episodes are compared too).
fn trajectory(env: &mut TaskEnv, actions_seed: u64, steps: usize) -> Trace {
    let d = env.dims();
    let mut acts_rng = Rng::new(actions_seed);
    let mut rewards = vec![0f64; d.n_agents];
    let mut out = Vec::with_capacity(steps);
    for _ in 0..steps {
        let acts: Vec<i64> = (0..d.n_agents).map(|_| acts_rng.below(d.n_actions) as i64).collect();
        let st = env.step(&acts, &mut rewards).unwrap();
        out.push((obs(env), rewards.iter().map(|r| r.to_bits()).collect(), st.terminated, st.truncated, env.state()));
        if st.done() {
            env.reset().unwrap();
        }
    }
    out
}

fn check_task(task: &Arc<TaskSpec>, seed: u64, history_seed: u64, history: usize, fixed_variant: Option<usize>) {
    let id = &task.id;
    let limit = task.dims.episode_limit as usize;
    // Fresh: built with an unrelated seed, then reset with `seed`.
    let mut fresh = TaskEnv::new(task.clone(), Rng::new(history_seed ^ 0x5eed)).unwrap();
    fresh.set_fixed_variant(fixed_variant).unwrap();
    seeded_reset(&mut fresh, seed);

    // Used: several seeded and unseeded episodes of random play (episodes end by the time limit
    // too, so `history` spans several of them), then reset with `seed`.
    let mut used = TaskEnv::new(task.clone(), Rng::new(history_seed)).unwrap();
    used.set_fixed_variant(fixed_variant).unwrap();
    let mut hist_rng = Rng::new(history_seed.wrapping_add(1));
    used.reset().unwrap();
    random_history(&mut used, &mut hist_rng, history);
    seeded_reset(&mut used, seed.wrapping_add(1));
    random_history(&mut used, &mut hist_rng, history / 2 + 1);
    seeded_reset(&mut used, seed);

    assert_eq!(obs(&fresh), obs(&used), "{id}: observations after reset(seed={seed}) differ");
    assert_eq!(fresh.state(), used.state(), "{id}: get_state after reset(seed={seed}) differs");
    // Two full episode lengths: the next episode's (unseeded) reset must agree as well.
    let steps = 2 * limit + 3;
    let a = trajectory(&mut fresh, seed ^ 0xac75, steps);
    let b = trajectory(&mut used, seed ^ 0xac75, steps);
    for (k, (x, y)) in a.iter().zip(&b).enumerate() {
        assert_eq!(x, y, "{id}: step {k} after reset(seed={seed}) differs between a fresh and a used instance");
    }
}

#[test]
fn seeded_reset_forgets_the_history_in_every_task() {
    let reg = Registry::builtin();
    for id in reg.ids() {
        let task = reg.get(&id).unwrap();
        // A history longer than an episode, so the used instance has ended episodes.
        let history = task.dims.episode_limit as usize + 7;
        for (seed, history_seed) in [(0u64, 1u64), (7, 123), (u64::MAX, 42)] {
            check_task(&task, seed, history_seed, history, None);
        }
        if task.variants.len() > 1 {
            check_task(&task, 3, 9, history, Some(task.variants.len() - 1));
        }
    }
}

/// A multi-variant LBF task (built in Rust; task files give LBF one variant): the variant envs not drawn in the last episode keep
/// their own history, which a seeded reset must forget too.
#[test]
fn seeded_reset_forgets_the_history_of_every_variant() {
    let lbf = |size| {
        EnvConfig::Lbf(LbfConfig { size, players: 3, max_food: 2, sight: 2, force_coop: false, penalty: 0.0, max_episode_steps: 20 })
    };
    let variants = vec![Variant { label: "small".into(), config: lbf(5) }, Variant { label: "big".into(), config: lbf(6) }];
    let task = Arc::new(TaskSpec::new("lbf-two-sizes", "two LBF fields", variants, "test").unwrap());
    for (seed, history_seed) in [(0u64, 1u64), (5, 6), (11, 12), (40, 2)] {
        check_task(&task, seed, history_seed, 130, None);
    }
}

#[test]
fn vector_seeded_reset_forgets_the_history_in_every_task() {
    let reg = Registry::builtin();
    let num_envs = 3;
    for id in reg.ids() {
        let task = reg.get(&id).unwrap();
        let d = task.dims;
        let (row, e_n) = (d.n_agents * d.obs_dim, num_envs * d.n_agents);
        let mut fresh = VecEnv::new(task.clone(), num_envs, 77, AutoReset::SameStep).unwrap();
        let mut used = VecEnv::new(task.clone(), num_envs, 5, AutoReset::SameStep).unwrap();
        let mut obs_a = vec![0f32; num_envs * row];
        let mut obs_b = vec![0f32; num_envs * row];
        let (mut rew, mut term, mut trunc, mut fin) =
            (vec![0f32; e_n], vec![false; num_envs], vec![false; num_envs], vec![0f32; num_envs * row]);
        let mut rng = Rng::new(3);
        let mut step = |env: &mut VecEnv, acts: &[i64], obs: &mut [f32]| {
            let bufs = StepBuffers { obs, rewards: &mut rew, terminated: &mut term, truncated: &mut trunc, final_obs: &mut fin };
            env.step(acts, bufs).unwrap();
            (rew.clone(), term.clone(), trunc.clone())
        };
        used.reset(Some(9), &mut obs_b).unwrap();
        for _ in 0..d.episode_limit as usize + 5 {
            let acts: Vec<i64> = (0..e_n).map(|_| rng.below(d.n_actions) as i64).collect();
            step(&mut used, &acts, &mut obs_b);
        }
        fresh.reset(Some(21), &mut obs_a).unwrap();
        used.reset(Some(21), &mut obs_b).unwrap();
        assert_eq!(obs_a, obs_b, "{id}: vector observations after reset(seed=21) differ");
        assert_eq!(fresh.state(), used.state(), "{id}: vector state after reset(seed=21) differs");
        for k in 0..2 * d.episode_limit as usize + 3 {
            let acts: Vec<i64> = (0..e_n).map(|_| rng.below(d.n_actions) as i64).collect();
            let a = step(&mut fresh, &acts, &mut obs_a);
            let b = step(&mut used, &acts, &mut obs_b);
            assert_eq!(a, b, "{id}: vector step {k} differs");
            assert_eq!(obs_a, obs_b, "{id}: vector observations at step {k} differ");
            assert_eq!(fresh.state(), used.state(), "{id}: vector state at step {k} differs");
        }
        assert_eq!(fresh.pop_episodes(), used.pop_episodes(), "{id}: finished episodes differ");
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 48, failure_persistence: None, ..ProptestConfig::default() })]

    /// Any history length and any seeds, on the LBF tasks (the domain with state that outlives an
    /// episode) and one task of each other domain.
    #[test]
    fn seeded_reset_is_a_function_of_the_seed(
        task_index in 0usize..11,
        seed in any::<u64>(),
        history_seed in any::<u64>(),
        history in 0usize..120,
    ) {
        let reg = Registry::builtin();
        let mut ids: Vec<String> = reg.ids().into_iter().filter(|i| i.starts_with("lbf-")).collect();
        ids.extend(["rware-tiny-4ag", "bpush-small-2ag", "mpe-navigation-pen1"].map(String::from));
        let task = reg.get(&ids[task_index % ids.len()]).unwrap();
        check_task(&task, seed, history_seed, history, None);
    }
}
