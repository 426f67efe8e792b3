//! `TaskEnv::set_state` and `VecEnv::from_snapshot` check every field of a state before anything
//! changes: a refused state is a typed `State` error, and the instance is exactly as before
//! (same state, same observations, same next steps).

use mate_envs::{AutoReset, EnvError, Registry, Rng, TaskEnv, VecEnv};
use serde_json::{json, Value};

fn running(task: &str) -> TaskEnv {
    let mut env = TaskEnv::new(Registry::builtin().get(task).unwrap(), Rng::new(5)).unwrap();
    env.reset().unwrap();
    let mut r = vec![0.0; env.dims().n_agents];
    for _ in 0..3 {
        env.step(&vec![1; env.dims().n_agents], &mut r).unwrap();
    }
    env
}

fn obs(env: &TaskEnv) -> Vec<f32> {
    let d = env.dims();
    let mut o = vec![0f32; d.n_agents * d.obs_dim];
    env.write_obs(&mut o).unwrap();
    o
}

/// `state` with `key` set to `value` (`None`: removed).
fn with(state: &Value, key: &str, value: Option<Value>) -> Value {
    let mut s = state.clone();
    match value {
        Some(v) => s[key] = v,
        None => {
            s.as_object_mut().unwrap().remove(key);
        }
    }
    s
}

#[test]
fn bad_task_env_states_are_refused_and_change_nothing() {
    for task in ["lbf-8x8-2p-2f", "rware-tiny-2ag", "bpush-small-2ag", "mpe-navigation-pen1"] {
        let mut env = running(task);
        let good = env.state();
        let limit = env.dims().episode_limit;
        // a state whose domain part is fine and whose episode counter is not
        let mut other = running(task);
        let cases: Vec<(&str, Option<Value>, &str)> = vec![
            ("episode_length", Some(json!(1_000_000)), "episode_length"),
            ("episode_length", Some(json!(u32::MAX)), "episode_length"),
            ("episode_length", Some(json!(1u64 << 32)), "episode_length"),
            ("episode_length", Some(json!(limit + 1)), "episode limit"),
            ("episode_length", Some(json!(-1)), "episode_length"),
            ("episode_length", Some(json!(1.5)), "episode_length"),
            ("episode_length", Some(json!(true)), "episode_length"),
            ("episode_length", Some(json!("3")), "episode_length"),
            ("episode_length", None, "episode_length"),
            ("episode_returns", Some(json!([0.0, "x", 1.0])), "episode_returns"),
            ("episode_returns", Some(json!([0.0])), "episode_returns"),
            ("episode_returns", Some(json!(null)), "episode_returns"),
            ("rng", Some(json!(["0", "0", "0", "0"])), "all zero"),
            ("rng", Some(json!(["+1", "2", "3", "4"])), "hex digits"),
            ("rng", Some(json!(["", "2", "3", "4"])), "hex digits"),
            ("rng", Some(json!(["1ffffffffffffffff", "2", "3", "4"])), "hex digits"),
            ("rng", Some(json!([1, 2, 3, 4])), "hex digits"),
            ("variant", Some(json!(99)), "variant"),
            ("variant", Some(json!(-1)), "variant"),
            ("fixed_variant", Some(json!(99)), "fixed_variant"),
            ("phase", Some(json!("closed")), "phase"),
            ("phase", Some(json!("running!")), "phase"),
            ("task", Some(json!("lbf-8x8-4p-4f")), "task"),
            ("env", Some(json!(null)), "env"),
            ("env", Some(json!({"step": limit + 1})), ""),
        ];
        for (key, value, needle) in cases {
            let shown = format!("{key} = {value:?}");
            let bad = with(&good, key, value);
            for target in [&mut env, &mut other] {
                let before = (target.state(), obs(target));
                let err = target.set_state(&bad).expect_err(&shown);
                assert!(matches!(err, EnvError::State { .. }), "{task} {shown}: {err:?}");
                assert!(err.to_string().contains(needle), "{task} {shown}: {err}");
                assert_eq!((target.state(), obs(target)), before, "{task} {shown}: a refused state changed the env");
            }
        }
        // the limit itself is a valid episode length
        env.set_state(&with(&good, "episode_length", Some(json!(limit)))).unwrap();
        assert_eq!(env.episode_length(), limit);
        env.set_state(&good).unwrap();
        assert_eq!(env.state(), good);
    }
}

#[test]
fn bad_vector_snapshots_are_refused() {
    let task = Registry::builtin().get("lbf-8x8-2p-2f").unwrap();
    let v = VecEnv::new(task.clone(), 2, 1, AutoReset::SameStep).unwrap();
    let good = v.snapshot();
    let record = |length: Value, returns: Value| {
        let mut s = good.clone();
        s["finished"] = json!([{"env": 0, "agent_returns": returns, "length": length, "variant": 0, "terminated": false}]);
        s
    };
    VecEnv::from_snapshot(task.clone(), &record(json!(50), json!([0.5, 0.25]))).unwrap();
    for (length, returns) in [
        (json!(51), json!([0.5, 0.25])),
        (json!(u32::MAX), json!([0.5, 0.25])),
        (json!(0), json!([0.5, 0.25])),
        (json!(5), json!([0.5, "x", 0.25])),
    ] {
        let Err(err) = VecEnv::from_snapshot(task.clone(), &record(length.clone(), returns.clone())) else {
            panic!("accepted a finished episode of length {length} and returns {returns}")
        };
        assert!(matches!(err, EnvError::State { .. }), "{err:?}");
    }
}
