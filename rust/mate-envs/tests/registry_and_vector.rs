//! Registry, task files, the task-env lifecycle and the vector env's buffers and autoreset.

mod common;

use mate_envs::registry::{corridor_layout, wide_layout, TaskFileFormat};
use mate_envs::rware::RwareLayout;
use mate_envs::vector::StepBuffers;
use mate_envs::{AutoReset, EnvConfig, EnvError, Registry, Rng, TaskEnv, VecEnv};

const PAPER_TASKS: &[(&str, usize, usize, usize, u32, usize)] = &[
    // id, agents, obs, actions, limit, variants
    ("rware-tiny-2ag", 2, 131, 5, 500, 8),
    ("rware-tiny-4ag", 4, 131, 5, 500, 8),
    ("rware-small-2ag", 2, 131, 5, 500, 8),
    ("rware-small-4ag", 4, 131, 5, 500, 8),
    ("rware-corridor-2ag", 2, 131, 5, 500, 8),
    ("rware-corridor-4ag", 4, 131, 5, 500, 8),
    ("rware-wide-onesided", 2, 131, 5, 500, 16),
    ("rware-wide-both", 2, 131, 5, 500, 8),
    ("lbf-8x8-2p-2f", 2, 75, 6, 50, 1),
    ("lbf-8x8-4p-4f", 4, 75, 6, 50, 1),
    ("lbf-10x10-2p-2f-coop", 2, 75, 6, 50, 1),
    ("lbf-10x10-4p-2f-coop", 4, 75, 6, 50, 1),
    ("lbf-15x15-2p-4f", 2, 75, 6, 50, 1),
    ("lbf-15x15-2p-2f-pen", 2, 75, 6, 50, 1),
    ("lbf-15x15-4p-6f", 4, 75, 6, 50, 1),
    ("lbf-15x15-4p-4f-pen", 4, 75, 6, 50, 1),
    ("bpush-small-2ag", 2, 166, 4, 50, 1),
    ("bpush-small-pen-2ag", 2, 166, 4, 50, 1),
    ("bpush-medium-2ag", 2, 166, 4, 50, 1),
    ("bpush-medium-pen-2ag", 2, 166, 4, 50, 1),
    ("bpush-large-2ag", 2, 166, 4, 50, 1),
    ("mpe-navigation-pen1", 3, 14, 5, 25, 1),
    ("mpe-navigation-pen5", 3, 14, 5, 25, 1),
    ("mpe-navigation-pen50", 3, 14, 5, 25, 1),
];

#[test]
fn every_paper_task_is_registered_with_its_sizes() {
    let reg = Registry::builtin();
    for &(id, n, d, k, limit, variants) in PAPER_TASKS {
        let t = reg.get(id).unwrap();
        assert_eq!((t.dims.n_agents, t.dims.obs_dim, t.dims.n_actions, t.dims.episode_limit), (n, d, k, limit), "{id}");
        assert_eq!(t.variants.len(), variants, "{id}");
    }
    assert_eq!(reg.ids().len(), PAPER_TASKS.len());
}

#[test]
fn unknown_task_lists_valid_ids() {
    let err = Registry::builtin().get("rware-huge").unwrap_err();
    match &err {
        EnvError::UnknownTask { id, valid } => {
            assert_eq!(id, "rware-huge");
            assert!(valid.contains(&"rware-tiny-2ag".to_string()));
        }
        other => panic!("unexpected {other:?}"),
    }
    assert!(err.to_string().contains("lbf-8x8-2p-2f"));
}

fn text_layout(task: &str, variant: usize) -> String {
    match &Registry::builtin().get(task).unwrap().variants[variant].config {
        EnvConfig::Rware(c) => match &c.layout {
            RwareLayout::Text(s) => s.clone(),
            other => panic!("{other:?}"),
        },
        other => panic!("{other:?}"),
    }
}

/// The registry's layout families reproduce the layouts recorded in the golden files.
#[test]
fn layout_families_match_the_golden_layouts() {
    for (file, task, variant) in [
        ("rware-corridor-2ag-k2.json", "rware-corridor-2ag", 1),
        ("rware-wide-onesided-left-h3.json", "rware-wide-onesided", 0),
        ("rware-wide-both-h4.json", "rware-wide-both", 1),
    ] {
        let g = common::load(file);
        let recorded: Vec<String> = g["static"]["layout"].as_array().unwrap().iter().map(|r| r.as_str().unwrap().to_string()).collect();
        let ours: Vec<String> = text_layout(task, variant).lines().map(str::to_string).collect();
        assert_eq!(ours, recorded, "{file}");
    }
    assert_eq!(corridor_layout(1), ".....\nxx.xx\nx...x\nxx.xx\n.....\n..g..");
    assert_eq!(wide_layout(3, false, true).lines().nth(1).unwrap(), ".................xx.");
    assert_eq!(text_layout("rware-wide-onesided", 8), wide_layout(3, false, true));
}

#[test]
fn task_files_in_toml_and_json_register_all_or_nothing() {
    let mut reg = Registry::builtin();
    let toml = r#"
[[task]]
id = "my-warehouse"
env = "rware"
n_agents = 2
layouts = ["""
.....
.xx..
.xx..
..g..
""", """
......
.x..x.
.x..x.
...g..
"""]

[[task]]
id = "my-generated"
env = "rware"
n_agents = 3
size = "small"
column_heights = [2, 3]

[[task]]
id = "my-lbf"
env = "lbf"
size = 6
players = 3
foods = 1
coop = true

[[task]]
id = "my-bpush"
env = "bpush"
size = 6
penalty = 0.05

[[task]]
id = "my-mpe"
env = "mpe"
collision_pen = 2.5
"#;
    let ids = reg.load_task_text(toml, TaskFileFormat::Toml, "test.toml").unwrap();
    assert_eq!(ids, ["my-warehouse", "my-generated", "my-lbf", "my-bpush", "my-mpe"]);
    assert_eq!(reg.get("my-warehouse").unwrap().variants.len(), 2);
    assert_eq!(reg.get("my-generated").unwrap().dims.n_agents, 3);

    let json = r#"{"task": [{"id": "json-mpe", "env": "mpe", "collision_pen": 7, "max_steps": 10}]}"#;
    reg.load_task_text(json, TaskFileFormat::Json, "t.json").unwrap();
    assert_eq!(reg.get("json-mpe").unwrap().dims.episode_limit, 10);

    // Duplicate id: nothing from that file is added.
    let before = reg.ids();
    let dup = "[[task]]\nid = \"fresh\"\nenv = \"mpe\"\ncollision_pen = 1\n[[task]]\nid = \"my-mpe\"\nenv = \"mpe\"\ncollision_pen = 1\n";
    assert!(matches!(reg.load_task_text(dup, TaskFileFormat::Toml, "dup.toml"), Err(EnvError::TaskFile { .. })));
    assert_eq!(reg.ids(), before);
}

#[test]
fn malformed_task_files_give_typed_errors() {
    let mut reg = Registry::builtin();
    let cases = [
        ("[[task]]\nid = \"a\"\nenv = \"chess\"\n", "chess"),
        ("[[task]]\nid = \"a\"\nenv = \"mpe\"\ncolision_pen = 1\n", "colision_pen"),
        ("[[task]]\nid = \"a\"\nenv = \"rware\"\nn_agents = 2\n", "exactly one of"),
        ("[[task]]\nid = \"a\"\nenv = \"rware\"\nn_agents = 2\nsize = \"giant\"\ncolumn_heights = [3]\n", "giant"),
        ("[[task]]\nid = \"has space\"\nenv = \"mpe\"\ncollision_pen = 1\n", "letters, digits"),
        ("task = []\n", "no tasks"),
        ("this is not toml", "test.toml"),
    ];
    for (text, needle) in cases {
        let err = reg.load_task_text(text, TaskFileFormat::Toml, "test.toml").unwrap_err();
        assert!(matches!(err, EnvError::TaskFile { .. }), "{text}: {err:?}");
        assert!(err.to_string().contains(needle), "{text}: {err}");
    }
    let bad_layout = "[[task]]\nid = \"a\"\nenv = \"rware\"\nn_agents = 1\nlayouts = [\"..g\\n.q.\"]\n";
    match reg.load_task_text(bad_layout, TaskFileFormat::Toml, "l.toml").unwrap_err() {
        EnvError::Layout { line, column, message } => {
            assert_eq!((line, column), (2, 2), "{message}");
            assert!(message.contains("task \"a\""), "{message}");
        }
        other => panic!("expected a layout error, got {other:?}"),
    }
}

#[test]
fn task_env_lifecycle_and_validation_leave_state_intact() {
    let task = Registry::builtin().get("lbf-8x8-2p-2f").unwrap();
    let mut env = TaskEnv::new(task, Rng::new(1)).unwrap();
    let mut r = [0.0; 2];
    assert!(matches!(env.step(&[0, 0], &mut r), Err(EnvError::Lifecycle(_))));
    env.reset().unwrap();
    let before = env.state();
    assert!(matches!(env.step(&[0, 6], &mut r), Err(EnvError::InvalidAction { agent: 1, action: 6, .. })));
    assert!(matches!(env.step(&[-1, 0], &mut r), Err(EnvError::InvalidAction { agent: 0, .. })));
    assert!(matches!(env.step(&[0], &mut r), Err(EnvError::ActionShape { expected: 2, got: 1, .. })));
    assert_eq!(env.state(), before);
    env.step(&[1, 2], &mut r).unwrap();
    // Restore the earlier state: the env continues from there.
    let after_one = env.state();
    env.set_state(&before).unwrap();
    env.step(&[1, 2], &mut r).unwrap();
    assert_eq!(env.state(), after_one);
    // A state of another task is rejected and changes nothing.
    let mut other = before.clone();
    other["task"] = "mpe-navigation-pen1".into();
    assert!(env.set_state(&other).is_err());
    assert_eq!(env.state(), after_one);
    env.close();
    assert!(matches!(env.reset(), Err(EnvError::Lifecycle(_))));
}

fn run(vec: &mut VecEnv, steps: usize, seed: u64) -> (Vec<f32>, Vec<f32>) {
    let d = vec.dims();
    let e = vec.num_envs();
    let mut obs = vec![0.0; e * d.n_agents * d.obs_dim];
    let mut fin = obs.clone();
    let mut rew = vec![0.0; e * d.n_agents];
    let (mut term, mut trunc) = (vec![false; e], vec![false; e]);
    vec.reset(Some(seed), &mut obs).unwrap();
    let mut rng = Rng::new(99);
    let mut all_obs = Vec::new();
    let mut all_rew = Vec::new();
    for _ in 0..steps {
        let acts: Vec<i64> = (0..e * d.n_agents).map(|_| rng.below(d.n_actions) as i64).collect();
        vec.step(
            &acts,
            StepBuffers { obs: &mut obs, rewards: &mut rew, terminated: &mut term, truncated: &mut trunc, final_obs: &mut fin },
        )
        .unwrap();
        all_obs.extend_from_slice(&obs);
        all_rew.extend_from_slice(&rew);
    }
    (all_obs, all_rew)
}

#[test]
fn vector_env_is_deterministic_per_seed_and_independent_across_instances() {
    for id in ["rware-tiny-2ag", "lbf-8x8-2p-2f", "bpush-small-2ag", "mpe-navigation-pen1"] {
        let task = Registry::builtin().get(id).unwrap();
        let mut a = VecEnv::new(task.clone(), 3, 5, AutoReset::SameStep).unwrap();
        let mut b = VecEnv::new(task.clone(), 3, 5, AutoReset::SameStep).unwrap();
        let (oa, ra) = run(&mut a, 60, 5);
        let (ob, rb) = run(&mut b, 60, 5);
        assert_eq!(oa, ob, "{id}");
        assert_eq!(ra, rb, "{id}");
        let (oc, _) = run(&mut b, 60, 6);
        assert_ne!(oa, oc, "{id}: a different seed must give a different rollout");
        // Instances start differently (own streams).
        let row = task.dims.n_agents * task.dims.obs_dim;
        let mut obs = vec![0.0; 3 * row];
        a.reset(Some(5), &mut obs).unwrap();
        assert_ne!(obs[..row], obs[row..2 * row], "{id}: instances 0 and 1 share a stream");
    }
}

#[test]
fn same_step_autoreset_keeps_final_obs_and_records_episodes() {
    let task = Registry::builtin().get("mpe-navigation-pen1").unwrap();
    let d = task.dims;
    let mut vec = VecEnv::new(task, 2, 1, AutoReset::SameStep).unwrap();
    let row = d.n_agents * d.obs_dim;
    let mut obs = vec![0.0; 2 * row];
    let mut fin = vec![f32::NAN; 2 * row];
    let mut rew = vec![0.0; 2 * d.n_agents];
    let (mut term, mut trunc) = (vec![false; 2], vec![false; 2]);
    vec.reset(None, &mut obs).unwrap();
    let acts = vec![2i64; 2 * d.n_agents];
    let mut prev = obs.clone();
    let mut sum = [0.0f64; 2];
    for t in 1..=25 {
        vec.step(
            &acts,
            StepBuffers { obs: &mut obs, rewards: &mut rew, terminated: &mut term, truncated: &mut trunc, final_obs: &mut fin },
        )
        .unwrap();
        for (i, s) in sum.iter_mut().enumerate() {
            *s += rew[i * d.n_agents..(i + 1) * d.n_agents].iter().map(|&r| r as f64).sum::<f64>();
        }
        if t < 25 {
            assert!(!trunc[0] && !term[0]);
            assert!(fin[0].is_nan(), "final_obs must be untouched while episodes run");
            prev.copy_from_slice(&obs);
        }
    }
    assert_eq!((term.clone(), trunc.clone()), (vec![false, false], vec![true, true]));
    // The final observation continues the trajectory (velocity keeps growing under action 2) and
    // the new first observation has zero velocity.
    assert!(fin[0] > prev[0], "final vx {} should exceed previous {}", fin[0], prev[0]);
    assert_eq!(obs[0], 0.0);
    assert_eq!(obs[1], 0.0);
    let eps = vec.pop_episodes();
    assert_eq!(eps.len(), 2);
    assert_eq!(eps[0].length, 25);
    assert!(!eps[0].terminated);
    assert!((eps[0].agent_returns.iter().sum::<f64>() - sum[0]).abs() < 1e-3);
    assert!(vec.pop_episodes().is_empty());
}

#[test]
fn disabled_autoreset_requires_an_explicit_reset_and_bad_calls_change_nothing() {
    let task = Registry::builtin().get("mpe-navigation-pen5").unwrap();
    let d = task.dims;
    let mut vec = VecEnv::new(task, 2, 1, AutoReset::Disabled).unwrap();
    let row = d.n_agents * d.obs_dim;
    let mut obs = vec![0.0; 2 * row];
    let mut fin = obs.clone();
    let mut rew = vec![0.0; 2 * d.n_agents];
    let (mut term, mut trunc) = (vec![false; 2], vec![false; 2]);
    vec.reset(None, &mut obs).unwrap();
    let before = vec.state();
    let mut bad = vec![0i64; 2 * d.n_agents];
    bad[4] = 9;
    let err = vec
        .step(&bad, StepBuffers { obs: &mut obs, rewards: &mut rew, terminated: &mut term, truncated: &mut trunc, final_obs: &mut fin })
        .unwrap_err();
    assert!(matches!(err, EnvError::InvalidAction { env: Some(1), agent: 1, action: 9, .. }), "{err:?}");
    assert_eq!(vec.state(), before);
    let mut short = vec![0.0; 3];
    let err = vec
        .step(
            &[0; 6],
            StepBuffers { obs: &mut short, rewards: &mut rew, terminated: &mut term, truncated: &mut trunc, final_obs: &mut fin },
        )
        .unwrap_err();
    assert!(matches!(err, EnvError::BufferShape { name: "obs", .. }));
    for _ in 0..25 {
        vec.step(
            &[0; 6],
            StepBuffers { obs: &mut obs, rewards: &mut rew, terminated: &mut term, truncated: &mut trunc, final_obs: &mut fin },
        )
        .unwrap();
    }
    assert!(trunc[0]);
    let err = vec
        .step(&[0; 6], StepBuffers { obs: &mut obs, rewards: &mut rew, terminated: &mut term, truncated: &mut trunc, final_obs: &mut fin })
        .unwrap_err();
    assert!(matches!(err, EnvError::Lifecycle(_)));
    vec.reset_env(0, &mut obs[..row]).unwrap();
    vec.reset_env(1, &mut obs[row..]).unwrap();
    vec.step(&[0; 6], StepBuffers { obs: &mut obs, rewards: &mut rew, terminated: &mut term, truncated: &mut trunc, final_obs: &mut fin })
        .unwrap();
}

#[test]
fn variants_are_drawn_uniformly_per_instance() {
    let task = Registry::builtin().get("rware-tiny-2ag").unwrap();
    let mut env = TaskEnv::new(task, Rng::new(3)).unwrap();
    let mut counts = [0usize; 8];
    for _ in 0..4000 {
        env.reset().unwrap();
        counts[env.variant()] += 1;
    }
    for c in counts {
        assert!((400..600).contains(&c), "{counts:?}");
    }
    env.set_fixed_variant(Some(5)).unwrap();
    env.reset().unwrap();
    assert_eq!(env.variant(), 5);
    assert!(env.set_fixed_variant(Some(8)).is_err());
}

/// Step `vec` `steps` times with actions from `seed` (no reset), collecting every output.
fn continue_run(vec: &mut VecEnv, steps: usize, seed: u64) -> Vec<f32> {
    let d = vec.dims();
    let e = vec.num_envs();
    let mut obs = vec![0.0; e * d.n_agents * d.obs_dim];
    let mut fin = obs.clone();
    let mut rew = vec![0.0; e * d.n_agents];
    let (mut term, mut trunc) = (vec![false; e], vec![false; e]);
    let mut rng = Rng::new(seed);
    let mut out = Vec::new();
    for _ in 0..steps {
        let acts: Vec<i64> = (0..e * d.n_agents).map(|_| rng.below(d.n_actions) as i64).collect();
        vec.step(
            &acts,
            StepBuffers { obs: &mut obs, rewards: &mut rew, terminated: &mut term, truncated: &mut trunc, final_obs: &mut fin },
        )
        .unwrap();
        out.extend_from_slice(&obs);
        out.extend_from_slice(&rew);
        out.extend(term.iter().chain(&trunc).map(|&b| b as u8 as f32));
    }
    out
}

#[test]
fn vector_snapshot_round_trips_through_json_and_continues_exactly() {
    for id in ["rware-wide-onesided", "lbf-8x8-4p-4f", "bpush-small-pen-2ag", "mpe-navigation-pen50"] {
        let task = Registry::builtin().get(id).unwrap();
        let mut a = VecEnv::new(task.clone(), 3, 8, AutoReset::SameStep).unwrap();
        let mut obs = vec![0.0; 3 * task.dims.n_agents * task.dims.obs_dim];
        a.reset(None, &mut obs).unwrap();
        continue_run(&mut a, 60, 1); // MPE (25) and most LBF/BPUSH episodes end: records queued
        let text = serde_json::to_string(&a.snapshot()).unwrap();
        let mut b = VecEnv::from_snapshot(task.clone(), &serde_json::from_str(&text).unwrap()).unwrap();
        assert_eq!(b.snapshot(), a.snapshot(), "{id}");
        assert_eq!(continue_run(&mut a, 120, 2), continue_run(&mut b, 120, 2), "{id}");
        let (ra, rb) = (a.pop_episodes(), b.pop_episodes());
        assert_eq!(ra, rb, "{id}");
        if !id.starts_with("rware") {
            assert!(!ra.is_empty(), "{id}: no finished episode was compared");
        }
    }
}

#[test]
fn vector_snapshot_errors_are_typed() {
    let task = Registry::builtin().get("lbf-8x8-2p-2f").unwrap();
    let good = VecEnv::new(task.clone(), 2, 0, AutoReset::Disabled).unwrap().snapshot();
    let edit = |f: &dyn Fn(&mut serde_json::Value)| {
        let mut s = good.clone();
        f(&mut s);
        VecEnv::from_snapshot(task.clone(), &s)
    };
    assert!(VecEnv::from_snapshot(task.clone(), &good).is_ok());
    for bad in [
        edit(&|s| s["autoreset"] = serde_json::json!("yes")),
        edit(&|s| s["envs"] = serde_json::json!([])),
        edit(&|s| s["envs"][0]["rng"] = serde_json::json!(["x"])),
        edit(&|s| s["finished"] = serde_json::json!([{"env": 9, "agent_returns": [0, 0], "length": 1, "variant": 0, "terminated": true}])),
        edit(&|s| s["finished"] = serde_json::json!(null)),
    ] {
        assert!(matches!(bad, Err(EnvError::State { .. })), "{bad:?}");
    }
    let too_many = edit(&|s| {
        let one = s["envs"][0].clone();
        s["envs"] = serde_json::Value::Array(vec![one; mate_envs::vector::MAX_NUM_ENVS + 1]);
    });
    assert!(matches!(too_many, Err(EnvError::Config { .. })));
}

#[test]
fn task_env_snapshot_keeps_every_phase_and_the_pin() {
    let task = Registry::builtin().get("rware-corridor-2ag").unwrap();
    let mut env = TaskEnv::new(task.clone(), Rng::new(4)).unwrap();
    env.set_fixed_variant(Some(6)).unwrap();
    // Pinned before the first reset: already laid out.
    assert_eq!(env.variant(), 6);
    let copy = TaskEnv::from_snapshot(task.clone(), &env.state()).unwrap();
    assert_eq!(copy.variant(), 6);
    assert_eq!(copy.state(), env.state());
    env.reset().unwrap();
    env.close();
    let mut closed = TaskEnv::from_snapshot(task.clone(), &env.state()).unwrap();
    assert!(matches!(closed.reset(), Err(EnvError::Lifecycle(_))));
    // set_state (the public restore) still refuses a closed state.
    let mut fresh = TaskEnv::new(task, Rng::new(0)).unwrap();
    assert!(matches!(fresh.set_state(&env.state()), Err(EnvError::State { .. })));
}

#[test]
fn vector_env_size_limits_are_typed_errors() {
    use mate_envs::vector::MAX_NUM_ENVS;
    let task = Registry::builtin().get("mpe-navigation-pen1").unwrap();
    assert!(matches!(VecEnv::new(task.clone(), MAX_NUM_ENVS + 1, 0, AutoReset::SameStep), Err(EnvError::Config { .. })));
    assert!(matches!(VecEnv::new(task.clone(), usize::MAX, 0, AutoReset::SameStep), Err(EnvError::Config { .. })));
    assert!(matches!(VecEnv::new(task, 0, 0, AutoReset::SameStep), Err(EnvError::Config { .. })));
}

#[test]
fn restored_instances_draw_the_same_pictures() {
    // Render-only state (MPE's zoom, which never shrinks within an episode, and its collision
    // counts) must travel with the state, or a copy's pictures differ from the original's.
    for id in ["rware-tiny-2ag", "lbf-8x8-2p-2f", "bpush-small-2ag", "mpe-navigation-pen1"] {
        let task = Registry::builtin().get(id).unwrap();
        let mut env = TaskEnv::new(task.clone(), Rng::new(12)).unwrap();
        env.reset().unwrap();
        let mut rng = Rng::new(3);
        let mut rewards = vec![0.0; task.dims.n_agents];
        for _ in 0..20 {
            let acts: Vec<i64> = (0..task.dims.n_agents).map(|_| rng.below(task.dims.n_actions) as i64).collect();
            env.step(&acts, &mut rewards).unwrap();
            let copy = TaskEnv::from_snapshot(task.clone(), &serde_json::from_str(&env.state().to_string()).unwrap()).unwrap();
            assert_eq!(copy.render_text().unwrap(), env.render_text().unwrap(), "{id}");
            assert_eq!(copy.render_rgb().unwrap().data, env.render_rgb().unwrap().data, "{id}");
        }
    }
}
