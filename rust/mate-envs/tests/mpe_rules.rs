//! Rule-level tests of MPE cooperative navigation (`docs/environments.md#mpe`): collision
//! penalty with self-collision, action directions, resting agents, truncation, state
//! validation, robustness under random play and rendering.

use mate_envs::mpe::{Mpe, MpeConfig};
use mate_envs::{Env, EnvError, Rng};
use proptest::prelude::*;
use serde_json::{json, Value};

fn cfg(n: usize, pen: f64) -> MpeConfig {
    MpeConfig { n_agents: n, collision_pen: pen, local_ratio: 0.5, landmark_range: 2.0, max_steps: 25 }
}

fn env_with(c: &MpeConfig, agents: &[[f64; 2]], landmarks: &[[f64; 2]]) -> Mpe {
    let mut env = Mpe::new(c).unwrap();
    let state = json!({
        "step": 0,
        "agents": agents.iter().map(|p| json!({"pos": p, "vel": [0.0, 0.0]})).collect::<Vec<_>>(),
        "landmarks": landmarks.iter().map(|p| json!({"pos": p})).collect::<Vec<_>>(),
    });
    env.set_state(&state).unwrap();
    env
}

fn step(env: &mut Mpe, actions: &[u32]) -> (Vec<f64>, mate_envs::StepStatus) {
    let mut r = vec![0.0; env.dims().n_agents];
    let s = env.step(actions, &mut Rng::new(1), &mut r);
    (r, s)
}

fn obs(env: &Mpe) -> Vec<f32> {
    let d = env.dims();
    let mut o = vec![0.0; d.n_agents * d.obs_dim];
    env.write_obs(&mut o);
    o
}

#[test]
fn config_validation() {
    assert!(Mpe::new(&cfg(3, 50.0)).is_ok());
    let bad = [
        MpeConfig { n_agents: 0, ..cfg(3, 1.0) },
        MpeConfig { collision_pen: -1.0, ..cfg(3, 1.0) },
        MpeConfig { collision_pen: f64::NAN, ..cfg(3, 1.0) },
        MpeConfig { collision_pen: f64::INFINITY, ..cfg(3, 1.0) },
        MpeConfig { local_ratio: 1.5, ..cfg(3, 1.0) },
        MpeConfig { local_ratio: f64::NAN, ..cfg(3, 1.0) },
        MpeConfig { landmark_range: 0.0, ..cfg(3, 1.0) },
        MpeConfig { landmark_range: f64::INFINITY, ..cfg(3, 1.0) },
        MpeConfig { max_steps: 0, ..cfg(3, 1.0) },
    ];
    for c in bad {
        match Mpe::new(&c) {
            Err(EnvError::Config { env: "mpe", message }) => assert!(!message.is_empty()),
            other => panic!("{c:?} should be rejected, got {other:?}"),
        }
    }
    // Serde defaults: only the penalty is required.
    let c: MpeConfig = serde_json::from_value(json!({"collision_pen": 5.0})).unwrap();
    assert_eq!(c, MpeConfig { collision_pen: 5.0, ..MpeConfig::default() });
}

#[test]
fn collision_penalty_counts_self_and_scales_with_pen() {
    // Landmarks on the agents, so the global term is (almost) zero for the apart case.
    let lms = [[-1.0, 0.0], [1.0, 0.0], [0.0, 5.0]];
    for pen in [1.0, 5.0, 50.0] {
        let c = cfg(3, pen);
        // All apart: each agent only "collides" with itself: local = −pen.
        let mut apart = env_with(&c, &[[-1.0, 0.0], [1.0, 0.0], [0.0, 5.0]], &lms);
        let (r, _) = step(&mut apart, &[0, 0, 0]);
        for (i, r) in r.iter().enumerate() {
            assert_eq!(apart.collision_count(i), 1);
            assert_eq!(*r, -0.5 * pen, "agent {i}, pen {pen}");
        }
        // Agents 0 and 1 run into each other (0.25 apart, closing at 4/s; they end the step
        // about 0.05 apart), agent 2 is far: counts 2, 2, 1.
        let mut close = Mpe::new(&c).unwrap();
        close
            .set_state(&json!({
                "step": 0,
                "agents": [{"pos": [0.0, 0.0], "vel": [2.0, 0.0]}, {"pos": [0.25, 0.0], "vel": [-2.0, 0.0]},
                           {"pos": [0.0, 5.0], "vel": [0.0, 0.0]}],
                "landmarks": [{"pos": [0.1, 0.0]}, {"pos": [0.15, 0.0]}, {"pos": [0.0, 5.0]}],
            }))
            .unwrap();
        let (r, _) = step(&mut close, &[2, 1, 0]);
        assert_eq!([close.collision_count(0), close.collision_count(1), close.collision_count(2)], [2, 2, 1]);
        let g = r[2] + 0.5 * pen; // the shared global part
        assert_eq!(r[0], g - pen, "pen {pen}");
        assert_eq!(r[1], g - pen, "pen {pen}");
        // The contact force slowed them down: without it, v = 2·0.75 + 0.5 = 2.
        let v0 = close.agent_vel(0)[0];
        assert!(v0 < 2.0 && close.agent_vel(1)[0] == -v0, "v0 = {v0}");
    }
}

#[test]
fn local_ratio_mixes_the_terms() {
    let lms = [[0.0, 1.0], [0.0, 2.0], [0.0, 3.0]];
    let agents = [[0.0, 0.0], [5.0, 0.0], [-5.0, 0.0]];
    // Global only: everybody gets the same reward, no penalty.
    let mut e = env_with(&MpeConfig { local_ratio: 0.0, ..cfg(3, 50.0) }, &agents, &lms);
    let (r, _) = step(&mut e, &[0, 0, 0]);
    assert!(r[0] < 0.0 && r[0] == r[1] && r[1] == r[2]);
    // Local only: −pen per agent.
    let mut e = env_with(&MpeConfig { local_ratio: 1.0, ..cfg(3, 50.0) }, &agents, &lms);
    let (r, _) = step(&mut e, &[0, 0, 0]);
    assert_eq!(r, vec![-50.0; 3]);
}

#[test]
fn noop_keeps_a_resting_agent_at_rest() {
    let c = cfg(3, 1.0);
    let start = [[-0.7, 0.2], [0.8, -0.4], [0.1, 0.9]];
    let mut e = env_with(&c, &start, &[[0.0; 2]; 3]);
    for _ in 0..10 {
        step(&mut e, &[0, 0, 0]);
    }
    // The contact softplus is ~1e-300 or exactly 0 at these distances: nothing moves visibly.
    for (i, p) in start.iter().enumerate() {
        let q = e.agent_pos(i);
        assert!((q[0] - p[0]).abs() < 1e-100 && (q[1] - p[1]).abs() < 1e-100, "agent {i} moved to {q:?}");
    }
    // A lone agent is exactly at rest.
    let mut solo = env_with(&cfg(1, 1.0), &[[0.3, -0.2]], &[[1.0, 1.0]]);
    for _ in 0..5 {
        step(&mut solo, &[0]);
    }
    assert_eq!(solo.agent_pos(0), [0.3, -0.2]);
    assert_eq!(solo.agent_vel(0), [0.0, 0.0]);
}

#[test]
fn action_index_to_direction() {
    // Index order of the reference: 0 no-op, 1 −x, 2 +x, 3 −y, 4 +y; force 5 → v = 0.5 after one step.
    let expect = [[0.0, 0.0], [-0.5, 0.0], [0.5, 0.0], [0.0, -0.5], [0.0, 0.5]];
    for (a, v) in expect.iter().enumerate() {
        let mut e = env_with(&cfg(1, 1.0), &[[0.0, 0.0]], &[[1.0, 1.0]]);
        step(&mut e, &[a as u32]);
        assert_eq!(e.agent_vel(0), *v, "action {a}");
        assert_eq!(e.agent_pos(0), [v[0] * 0.1, v[1] * 0.1], "action {a}: velocity-first integration");
        // Second step: damping then force: v = 0.5·0.75 + 0.5.
        step(&mut e, &[a as u32]);
        assert_eq!(e.agent_vel(0), [v[0] * 0.75 + v[0], v[1] * 0.75 + v[1]], "action {a}");
    }
}

#[test]
fn observation_layout() {
    let mut e = env_with(&cfg(3, 1.0), &[[0.5, 0.25], [-1.0, 0.0], [0.0, -1.0]], &[[1.0, 1.0], [2.0, 0.0], [0.0, 2.0]]);
    step(&mut e, &[2, 0, 0]);
    let o = obs(&e);
    assert_eq!(o.len(), 3 * 14);
    let p = e.agent_pos(0);
    let v = e.agent_vel(0);
    let q1 = e.agent_pos(1);
    let q2 = e.agent_pos(2);
    let want: Vec<f32> = [
        v[0],
        v[1],
        p[0],
        p[1],
        1.0 - p[0],
        1.0 - p[1],
        2.0 - p[0],
        0.0 - p[1],
        0.0 - p[0],
        2.0 - p[1],
        q1[0] - p[0],
        q1[1] - p[1],
        q2[0] - p[0],
        q2[1] - p[1],
    ]
    .iter()
    .map(|&x| x as f32)
    .collect();
    assert_eq!(&o[..14], &want[..]);
    // Agent 1 sees agent 0 first, then agent 2.
    assert_eq!(o[14 + 10], (p[0] - q1[0]) as f32);
    assert_eq!(o[14 + 12], (q2[0] - q1[0]) as f32);
}

#[test]
fn truncation_at_max_steps() {
    let mut e = Mpe::new(&cfg(3, 1.0)).unwrap();
    let mut rng = Rng::new(7);
    e.reset(&mut rng);
    for t in 1..=25u32 {
        let (_, s) = step(&mut e, &[1, 2, 3]);
        assert!(!s.terminated);
        assert_eq!(s.truncated, t == 25, "step {t}");
        assert_eq!(e.step_count(), t);
        assert_eq!(e.env_steps(), t as u64);
    }
    e.reset(&mut rng);
    assert_eq!(e.step_count(), 0);
    assert_eq!(e.env_steps(), 0);
}

#[test]
fn reset_ranges_and_determinism() {
    let c = MpeConfig { landmark_range: 2.0, ..cfg(4, 1.0) };
    let (mut a, mut b) = (Mpe::new(&c).unwrap(), Mpe::new(&c).unwrap());
    let (mut ra, mut rb) = (Rng::new(42), Rng::new(42));
    let mut lm_outside_unit = false;
    for _ in 0..200 {
        a.reset(&mut ra);
        b.reset(&mut rb);
        assert_eq!(a.state(), b.state());
        for i in 0..4 {
            let p = a.agent_pos(i);
            assert!(p.iter().all(|x| (-1.0..1.0).contains(x)));
            assert_eq!(a.agent_vel(i), [0.0, 0.0]);
            let l = a.landmark_pos(i);
            assert!(l.iter().all(|x| (-2.0..2.0).contains(x)));
            lm_outside_unit |= l.iter().any(|x| x.abs() > 1.0);
        }
    }
    assert!(lm_outside_unit, "landmarks should use the wider range");
}

#[test]
fn coincident_agents_stay_finite() {
    // The reference would produce NaN here (0/0); the port applies no contact force.
    let mut e = env_with(&cfg(2, 1.0), &[[0.2, 0.2], [0.2, 0.2]], &[[0.0; 2]; 2]);
    let (r, _) = step(&mut e, &[0, 0]);
    assert!(r.iter().all(|x| x.is_finite()));
    assert!(obs(&e).iter().all(|x| x.is_finite()));
    assert_eq!(e.collision_count(0), 2);
}

#[test]
fn bad_set_state_is_rejected_and_leaves_the_env_unchanged() {
    let mut e = Mpe::new(&cfg(3, 1.0)).unwrap();
    e.reset(&mut Rng::new(3));
    step(&mut e, &[1, 2, 3]);
    let good = e.state();
    let before_obs = obs(&e);
    let mut cases: Vec<(Value, &str)> = Vec::new();
    let edit = |f: &dyn Fn(&mut Value)| {
        let mut s = good.clone();
        f(&mut s);
        s
    };
    cases.push((json!(5), "object"));
    cases.push((edit(&|s| s["agents"].as_array_mut().unwrap().truncate(2)), "agents"));
    cases.push((edit(&|s| s["landmarks"].as_array_mut().unwrap().push(json!({"pos": [0, 0]}))), "landmarks"));
    cases.push((edit(&|s| s["agents"][1]["pos"] = json!([0.0])), "agents[1].pos"));
    cases.push((edit(&|s| s["agents"][2]["vel"][1] = json!("fast")), "agents[2].vel[1]"));
    cases.push((edit(&|s| s["landmarks"][0]["pos"][0] = json!(null)), "landmarks[0].pos[0]"));
    cases.push((edit(&|s| s["step"] = json!(-1)), "step"));
    cases.push((edit(&|s| s["step"] = json!(26)), "step"));
    cases.push((edit(&|s| s["env_steps"] = json!(1.5)), "env_steps"));
    cases.push((edit(&|s| drop(s.as_object_mut().unwrap().remove("step"))), "step"));
    cases.push((edit(&|s| drop(s["agents"][0].as_object_mut().unwrap().remove("vel"))), "agents[0].vel"));
    for (bad, needle) in cases {
        match e.set_state(&bad) {
            Err(EnvError::State { env: "mpe", message }) => {
                assert!(message.contains(needle), "message {message:?} should mention {needle:?}")
            }
            other => panic!("{bad} should be rejected, got {other:?}"),
        }
        assert_eq!(e.state(), good);
        assert_eq!(obs(&e), before_obs);
    }
    // The round trip is exact, including signed zeros and subnormals.
    let mut s = good.clone();
    s["agents"][0]["vel"] = json!([-0.0, 4.1e-162]);
    e.set_state(&s).unwrap();
    assert_eq!(e.agent_vel(0)[0].to_bits(), (-0.0f64).to_bits());
    assert_eq!(e.agent_vel(0)[1], 4.1e-162);
    assert_eq!(obs(&e)[0].to_bits(), (-0.0f32).to_bits());
    let text = serde_json::to_string(&e.state()).unwrap();
    let mut f = Mpe::new(&cfg(3, 1.0)).unwrap();
    f.set_state(&serde_json::from_str(&text).unwrap()).unwrap();
    assert_eq!(obs(&f).iter().map(|x| x.to_bits()).collect::<Vec<_>>(), obs(&e).iter().map(|x| x.to_bits()).collect::<Vec<_>>());
    assert_eq!(f.agent_vel(0)[0].to_bits(), (-0.0f64).to_bits());
}

#[test]
fn rendering() {
    let mut e = Mpe::new(&cfg(3, 1.0)).unwrap();
    e.reset(&mut Rng::new(11));
    step(&mut e, &[1, 2, 4]);
    let f = e.render_rgb();
    assert_eq!((f.width, f.height, f.data.len()), (700, 700, 700 * 700 * 3));
    // Agent 0's centre pixel is blue-ish (blended over white), not white.
    let cam = (0..3).flat_map(|i| [e.agent_pos(i), e.landmark_pos(i)]).flat_map(|p| [p[0].abs(), p[1].abs()]).fold(0.0, f64::max) + 1.0;
    let p = e.agent_pos(0);
    let (x, y) = (((p[0] + cam) / (2.0 * cam) * 700.0) as usize, ((cam - p[1]) / (2.0 * cam) * 700.0) as usize);
    // Sample a little off-centre to avoid the index label.
    let c = f.get(x + 10, y).unwrap();
    assert!(c[2] > c[0] && c[0] < 255, "agent pixel {c:?}");
    let t = e.render_text();
    assert!(t.contains("MPE step 1/25") && t.contains("agent 2:") && t.contains("landmark 2:"), "{t}");
    for d in ['0', '1', '2', '*'] {
        assert!(t.lines().skip(2).take(21).any(|l| l.contains(d)), "plot lacks {d:?}:\n{t}");
    }
}

#[test]
fn clone_is_independent() {
    let mut a = Mpe::new(&cfg(3, 5.0)).unwrap();
    a.reset(&mut Rng::new(5));
    let b = a.clone();
    step(&mut a, &[1, 1, 1]);
    assert_eq!(b.step_count(), 0);
    assert_ne!(a.state(), b.state());
}
proptest! {
    #![proptest_config(ProptestConfig { cases: 64, failure_persistence: None, .. ProptestConfig::default() })]

    #[test]
    fn random_play_never_panics_and_stays_finite(
        seed in any::<u64>(),
        n in 1usize..6,
        pen in 0.0f64..100.0,
        ratio in 0.0f64..=1.0,
        range in 0.1f64..5.0,
        acts in proptest::collection::vec(0u32..5, 0..300),
    ) {
        let c = MpeConfig { n_agents: n, collision_pen: pen, local_ratio: ratio, landmark_range: range, max_steps: 25 };
        let mut e = Mpe::new(&c).unwrap();
        let d = e.dims();
        prop_assert_eq!(d.obs_dim, 4 * n + 2);
        let mut rng = Rng::new(seed);
        e.reset(&mut rng);
        let mut r = vec![0.0; n];
        let mut o = vec![0.0f32; n * d.obs_dim];
        for chunk in acts.chunks(n) {
            let mut a = chunk.to_vec();
            a.resize(n, 0);
            let s = e.step(&a, &mut rng, &mut r);
            e.write_obs(&mut o);
            prop_assert!(r.iter().all(|x| x.is_finite()));
            prop_assert!(r.iter().all(|&x| x <= -ratio * pen + 1e-9 || ratio == 0.0));
            prop_assert!(o.iter().all(|x| x.is_finite()));
            prop_assert!(!s.terminated);
            // state() round-trips exactly.
            let mut f = Mpe::new(&c).unwrap();
            f.set_state(&e.state()).unwrap();
            let mut o2 = vec![0.0f32; n * d.obs_dim];
            f.write_obs(&mut o2);
            prop_assert_eq!(o.iter().map(|x| x.to_bits()).collect::<Vec<_>>(), o2.iter().map(|x| x.to_bits()).collect::<Vec<_>>());
            if s.done() {
                prop_assert_eq!(e.step_count(), 25);
                e.reset(&mut rng);
            }
        }
        prop_assert!(!e.render_text().is_empty());
    }
}
