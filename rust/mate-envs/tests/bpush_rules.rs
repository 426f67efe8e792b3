//! BPUSH rule tests (`docs/environments.md#bpush`, with its quirks): pushes, penalties,
//! order-dependent movement, float32 rewards, episode end, reset distributions, property tests
//! over random play, `set_state` validation, rendering smoke tests and an ignored benchmark.

use mate_envs::bpush::{Bpush, BpushConfig};
use mate_envs::{Env, Rng, ScriptedChance, StepChance, StepStatus};
use proptest::prelude::*;
use serde_json::{json, Value};

const N: u32 = 0;
const S: u32 = 1;
const W: u32 = 2;
const E: u32 = 3;

fn cfg(size: usize, n_agents: usize, penalty: f32) -> BpushConfig {
    BpushConfig { size, n_agents, sensor_range: 4, penalty, incentive: 0.1, push_direction: None, max_steps: 50 }
}

fn state(step: u32, dir: u8, boulder: (i64, i64), agents: &[(i64, i64)]) -> Value {
    json!({
        "push_direction": dir,
        "step": step,
        "agents": agents.iter().map(|&(x, y)| json!({"pos": [x, y]})).collect::<Vec<_>>(),
        "boulder": {"pos": [boulder.0, boulder.1]},
    })
}

fn env_with(c: &BpushConfig, s: &Value) -> Bpush {
    let mut e = Bpush::new(c).unwrap();
    e.set_state(s).unwrap();
    e
}

/// Counts the orders asked for and answers with a fixed one.
struct FixedOrder {
    order: Vec<usize>,
    asked: usize,
}

impl StepChance for FixedOrder {
    fn pick(&mut self, _: &[u32]) -> u32 {
        panic!("BPUSH never picks")
    }
    fn order(&mut self, order: &mut [usize]) {
        self.asked += 1;
        order.copy_from_slice(&self.order);
    }
}

fn step_with(e: &mut Bpush, actions: &[u32], order: &[usize]) -> (Vec<f64>, StepStatus, usize) {
    let mut ch = FixedOrder { order: order.to_vec(), asked: 0 };
    let mut r = vec![f64::NAN; actions.len()];
    let st = e.step(actions, &mut ch, &mut r);
    (r, st, ch.asked)
}

fn step(e: &mut Bpush, actions: &[u32]) -> (Vec<f64>, StepStatus, usize) {
    let order: Vec<usize> = (0..actions.len()).collect();
    step_with(e, actions, &order)
}

fn agents(e: &Bpush) -> Vec<(i64, i64)> {
    e.state()["agents"].as_array().unwrap().iter().map(|a| (a["pos"][0].as_i64().unwrap(), a["pos"][1].as_i64().unwrap())).collect()
}

fn boulder(e: &Bpush) -> (i64, i64) {
    let b = &e.state()["boulder"]["pos"];
    (b[0].as_i64().unwrap(), b[1].as_i64().unwrap())
}

fn obs(e: &Bpush) -> Vec<f32> {
    let d = e.dims();
    let mut o = vec![f32::NAN; d.n_agents * d.obs_dim];
    e.write_obs(&mut o);
    o
}

const INC: f64 = 0.1f32 as f64;
const PEN: f64 = -(0.01f32 as f64);

#[test]
fn full_push_moves_boulder_and_team() {
    let c = cfg(8, 2, 0.01);
    let mut e = env_with(&c, &state(0, 0, (3, 4), &[(3, 5), (4, 5)]));
    let (r, st, asked) = step(&mut e, &[N, N]);
    assert_eq!(asked, 0, "a push draws no order");
    assert_eq!(boulder(&e), (3, 3));
    assert_eq!(agents(&e), vec![(3, 4), (4, 4)]);
    assert_eq!(r, vec![INC, INC]);
    assert_eq!(r[0], 0.10000000149011612);
    assert!(!st.done());
    // Works for every direction (vertical boulders for WEST/EAST).
    let mut e = env_with(&c, &state(0, 3, (4, 2), &[(3, 2), (3, 3)]));
    step(&mut e, &[E, E]);
    assert_eq!(boulder(&e), (5, 2));
    assert_eq!(agents(&e), vec![(4, 2), (4, 3)]);
    let mut e = env_with(&c, &state(0, 1, (2, 3), &[(3, 2), (2, 2)]));
    step(&mut e, &[S, S]);
    assert_eq!(boulder(&e), (2, 4));
    let mut e = env_with(&c, &state(0, 2, (3, 5), &[(4, 6), (4, 5)]));
    step(&mut e, &[W, W]);
    assert_eq!(boulder(&e), (2, 5));
}

#[test]
fn partial_push_penalises_the_pusher_and_the_boulder_stays() {
    let c = cfg(8, 2, 0.01);
    let mut e = env_with(&c, &state(0, 0, (3, 4), &[(3, 5), (4, 5)]));
    let (r, st, asked) = step(&mut e, &[N, S]);
    assert_eq!(asked, 1);
    assert_eq!(boulder(&e), (3, 4));
    assert_eq!(agents(&e), vec![(3, 5), (4, 6)]);
    assert_eq!(r, vec![PEN, 0.0]);
    assert_eq!(r[0], -0.009999999776482582);
    assert!(!st.done());
    // Walking into the boulder from the side is penalised too; into a wall or an agent is not.
    let mut e = env_with(&c, &state(0, 0, (3, 4), &[(2, 4), (0, 0)]));
    let (r, _, _) = step(&mut e, &[E, W]);
    assert_eq!(r, vec![PEN, 0.0]);
    assert_eq!(agents(&e), vec![(2, 4), (0, 0)]);
    let mut e = env_with(&c, &state(0, 0, (3, 4), &[(0, 0), (1, 0)]));
    let (r, _, _) = step(&mut e, &[E, W]);
    assert_eq!(r, vec![0.0, 0.0]);
    assert_eq!(agents(&e), vec![(0, 0), (1, 0)]);
    // The whole team must be behind: both choosing the direction is not enough.
    let mut e = env_with(&c, &state(0, 0, (3, 4), &[(3, 5), (6, 6)]));
    let (r, _, asked) = step(&mut e, &[N, N]);
    assert_eq!((boulder(&e), asked), ((3, 4), 1));
    assert_eq!(r, vec![PEN, 0.0]);
    // Without penalty the bump is free (and exactly +0.0).
    let mut e = env_with(&cfg(8, 2, 0.0), &state(0, 0, (3, 4), &[(3, 5), (4, 5)]));
    let (r, _, _) = step(&mut e, &[N, S]);
    assert_eq!(r[0].to_bits(), 0.0f64.to_bits());
}

#[test]
fn movement_order_decides_who_can_follow() {
    let c = cfg(8, 2, 0.0);
    let s = state(0, 0, (5, 2), &[(1, 6), (2, 6)]);
    let mut e = env_with(&c, &s);
    step_with(&mut e, &[E, E], &[1, 0]);
    assert_eq!(agents(&e), vec![(2, 6), (3, 6)], "the leader moved first, so the follower could step in");
    let mut e = env_with(&c, &s);
    step_with(&mut e, &[E, E], &[0, 1]);
    assert_eq!(agents(&e), vec![(1, 6), (3, 6)], "the follower was blocked by the not-yet-moved leader");
    // The golden-style scripted order is honoured as well.
    let mut e = env_with(&c, &s);
    let mut ch = ScriptedChance::new([], [vec![1, 0]]);
    let mut r = vec![0.0; 2];
    e.step(&[E, E], &mut ch, &mut r);
    assert!(ch.error.is_none() && ch.orders.is_empty());
    assert_eq!(agents(&e), vec![(2, 6), (3, 6)]);
}

#[test]
fn reaching_the_goal_pays_float32_1_1() {
    let c = cfg(8, 2, 0.01);
    let mut e = env_with(&c, &state(7, 0, (3, 1), &[(3, 2), (4, 2)]));
    let (r, st, _) = step(&mut e, &[N, N]);
    assert_eq!(boulder(&e), (3, 0));
    assert_eq!(r, vec![(0.1f32 + 1.0f32) as f64; 2]);
    assert_eq!(r[0], 1.100000023841858);
    assert!(st.terminated && !st.truncated);
    assert_eq!(e.step_count(), 8);
    // Stepping a finished state does not push the boulder off the grid.
    let (r, _, asked) = step(&mut e, &[N, N]);
    assert_eq!((boulder(&e), asked), ((3, 0), 1));
    assert_eq!(r, vec![PEN, PEN]);
}

#[test]
fn truncation_at_the_limit() {
    let c = BpushConfig { max_steps: 3, ..cfg(8, 2, 0.0) };
    let mut e = env_with(&c, &state(0, 2, (3, 3), &[(0, 0), (7, 7)]));
    assert!(!step(&mut e, &[N, S]).1.done());
    assert!(!step(&mut e, &[N, S]).1.done());
    let st = step(&mut e, &[N, S]).1;
    assert!(st.truncated && !st.terminated);
    // Reaching the goal on the limit step is terminated, not truncated.
    let mut e = env_with(&c, &state(2, 2, (1, 3), &[(2, 3), (2, 4)]));
    let (r, st, _) = step(&mut e, &[W, W]);
    assert!(st.terminated && !st.truncated);
    assert_eq!(r[1], 1.100000023841858);
}

#[test]
fn observation_layout() {
    let c = cfg(8, 2, 0.0);
    let e = env_with(&c, &state(0, 3, (4, 2), &[(3, 2), (0, 7)]));
    let o = obs(&e);
    let d = e.dims().obs_dim;
    assert_eq!(d, 166);
    assert_eq!(&o[..4], &[0.0, 0.0, 0.0, 1.0]);
    assert_eq!(o[4 + 40], 1.0, "self at the centre");
    assert_eq!(o[d + 4 + 40], 1.0);
    // Agent 0 at (3, 2): boulder cells (4, 2) and (4, 3) are at window (row 4, col 5), (row 5, col 5).
    assert_eq!(o[85 + 4 * 9 + 5], 1.0);
    assert_eq!(o[85 + 5 * 9 + 5], 1.0);
    assert_eq!(o[85..166].iter().sum::<f32>(), 2.0);
    // Agent 1 at (0, 7): agent 0 is at dx = +3, dy = -5, outside its 9×9 window; of the boulder
    // only (4, 3) (dx = +4, dy = -4: row 0, column 8) is inside.
    assert_eq!(o[d + 4..d + 85].iter().sum::<f32>(), 1.0);
    assert_eq!(o[d + 85 + 8], 1.0);
    assert_eq!(o[d + 85..2 * d].iter().sum::<f32>(), 1.0);
}

#[test]
fn reset_distributions_follow_the_reference() {
    for fixed in [None, Some(2u8)] {
        let c = BpushConfig { push_direction: fixed, ..cfg(8, 2, 0.0) };
        let mut e = Bpush::new(&c).unwrap();
        let mut rng = Rng::new(5);
        let mut dirs = [0usize; 4];
        for _ in 0..2000 {
            e.reset(&mut rng);
            let st = e.state();
            let dir = st["push_direction"].as_u64().unwrap() as usize;
            dirs[dir] += 1;
            let (bx, by) = boulder(&e);
            if dir < 2 {
                assert!((0..=6).contains(&bx) && (1..=6).contains(&by));
            } else {
                assert!((1..=6).contains(&bx) && (0..=6).contains(&by));
            }
            let cells: Vec<(i64, i64)> =
                st["boulder"]["cells"].as_array().unwrap().iter().map(|c| (c[0].as_i64().unwrap(), c[1].as_i64().unwrap())).collect();
            let goal: Vec<(i64, i64)> =
                st["goal"].as_array().unwrap().iter().map(|c| (c[0].as_i64().unwrap(), c[1].as_i64().unwrap())).collect();
            assert_eq!(goal.len(), 2);
            assert!(goal.iter().all(|g| !cells.contains(g)), "boulder starts on its goal");
            let a = agents(&e);
            assert_ne!(a[0], a[1]);
            assert!(a.iter().all(|p| !cells.contains(p)));
            assert_eq!(e.step_count(), 0);
        }
        match fixed {
            Some(d) => assert_eq!(dirs[d as usize], 2000),
            None => assert!(dirs.iter().all(|&k| k > 400), "{dirs:?}"),
        }
    }
}

#[test]
fn config_validation() {
    for bad in [
        cfg(3, 2, 0.0),
        cfg(8, 0, 0.0),
        BpushConfig { push_direction: Some(4), ..cfg(8, 2, 0.0) },
        BpushConfig { sensor_range: 0, ..cfg(8, 2, 0.0) },
        BpushConfig { max_steps: 0, ..cfg(8, 2, 0.0) },
        cfg(8, 2, -0.5),
        cfg(8, 2, f32::INFINITY),
    ] {
        let e = Bpush::new(&bad).unwrap_err();
        assert!(e.to_string().starts_with("invalid bpush configuration"), "{e}");
    }
    let e = Bpush::new(&BpushConfig { sensor_range: 2, ..cfg(5, 3, 0.0) }).unwrap();
    assert_eq!(e.dims().obs_dim, 4 + 2 * 25);
    assert_eq!(e.dims().n_agents, 3);
}

#[test]
fn set_state_rejects_bad_input_and_keeps_the_state() {
    let c = BpushConfig { push_direction: Some(0), ..cfg(8, 2, 0.0) };
    let good = state(3, 0, (3, 4), &[(3, 5), (4, 5)]);
    let mut e = env_with(&c, &good);
    let before = e.state();
    let before_obs = obs(&e);
    let mut bad: Vec<Value> = vec![
        json!([]),
        state(0, 0, (3, 4), &[(3, 4), (4, 5)]), // agent on the boulder
        state(0, 0, (3, 4), &[(4, 5), (4, 5)]), // two agents on one cell
        state(0, 0, (3, 4), &[(8, 5), (4, 5)]), // out of bounds
        state(0, 0, (7, 4), &[(3, 5), (4, 5)]), // boulder sticks out
        state(0, 0, (3, 4), &[(3, 5)]),         // agent count
        state(0, 1, (3, 4), &[(3, 5), (4, 5)]), // differs from the configured direction
        state(0, 4, (3, 4), &[(3, 5), (4, 5)]), // no such direction
    ];
    let mut cells = good.clone();
    cells["boulder"]["cells"] = json!([[3, 4], [3, 5]]);
    bad.push(cells);
    let mut goal = good.clone();
    goal["goal"] = json!([[3, 7], [4, 7]]);
    bad.push(goal);
    let mut size = good.clone();
    size["height"] = json!(12);
    bad.push(size);
    let mut no_step = good.clone();
    no_step.as_object_mut().unwrap().remove("step");
    bad.push(no_step);
    let mut frac = good.clone();
    frac["agents"][0]["pos"] = json!([1.5, 2]);
    bad.push(frac);
    for b in &bad {
        let err = e.set_state(b).unwrap_err();
        assert!(err.to_string().starts_with("invalid bpush state"), "{err}");
        assert_eq!(e.state(), before, "state changed by rejected input {b}");
        assert_eq!(obs(&e), before_obs);
    }
    // Consistent optional fields are accepted; push_direction may be omitted.
    let mut full = good.clone();
    full["boulder"]["cells"] = json!([[3, 4], [4, 4]]);
    full["goal"] = json!([[3, 0], [4, 0]]);
    full.as_object_mut().unwrap().remove("push_direction");
    e.set_state(&full).unwrap();
    assert_eq!(e.state(), before);
}

#[test]
fn state_round_trip_and_clone() {
    let c = cfg(12, 3, 0.01);
    let mut e = Bpush::new(&c).unwrap();
    e.reset(&mut Rng::new(9));
    let s = e.state();
    let mut f = Bpush::new(&c).unwrap();
    f.set_state(&s).unwrap();
    assert_eq!(f.state(), s);
    assert_eq!(obs(&f), obs(&e));
    let g = e.clone();
    step(&mut e, &[E, E, E]);
    assert_eq!(g.state(), s);
}

#[test]
fn rendering_smoke() {
    let c = cfg(8, 2, 0.0);
    let e = env_with(&c, &state(4, 0, (3, 4), &[(3, 5), (0, 0)]));
    let f = e.render_rgb();
    assert_eq!((f.width, f.height), (321, 321));
    assert_eq!(f.get(3 * 40 + 20, 4 * 40 + 20), Some([70, 70, 70]), "boulder");
    assert_eq!(f.get(3 * 40 + 5, 5), Some([193, 247, 198]), "goal edge");
    assert_eq!(f.get(6 * 40 + 20, 6 * 40 + 20), Some([255, 255, 255]), "empty");
    assert_eq!(f.get(6 * 40, 6 * 40 + 20), Some([0, 0, 0]), "grid line");
    assert_ne!(f.get(3 * 40 + 20, 3 * 40 + 30), Some([255, 255, 255]), "arrow ahead of the boulder");
    let t = e.render_text();
    assert!(t.contains("step 4/50") && t.contains("NORTH"), "{t}");
    assert_eq!(t.lines().nth(1), Some("1 . . g g . . ."));
    assert_eq!(t.lines().nth(5), Some(". . . # # . . ."));
    assert_eq!(t.lines().nth(6), Some(". . . 0 . . . ."));
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 200, ..ProptestConfig::default() })]

    /// Random play from random resets never panics and keeps the invariants: everything in
    /// bounds, no two agents on a cell, none on the boulder, the boulder moves only by pushes
    /// (one cell in its direction), rewards are one of the float32 values the rules allow, and
    /// the episode terminates exactly when the boulder covers the goal.
    #[test]
    fn random_play_keeps_invariants(
        seed in any::<u64>(),
        n in 1usize..4,
        extra in 2usize..8,
        fixed in proptest::option::of(0u8..4),
        pen in prop_oneof![Just(0.0f32), Just(0.01f32)],
        acts in proptest::collection::vec(0u32..4, 0..400),
    ) {
        let size = n + extra;
        let c = BpushConfig { size, n_agents: n, sensor_range: 4, penalty: pen, incentive: 0.1, push_direction: fixed, max_steps: 50 };
        let mut e = Bpush::new(&c).unwrap();
        let mut rng = Rng::new(seed);
        e.reset(&mut rng);
        let allowed = [0.0, -(pen as f64), 0.1f32 as f64, (0.1f32 + 1.0f32) as f64];
        let d = e.dims();
        let mut o = vec![0f32; d.n_agents * d.obs_dim];
        for chunk in acts.chunks(n) {
            if chunk.len() < n { break; }
            let b0 = boulder(&e);
            let dir = e.state()["push_direction"].as_u64().unwrap() as u32;
            let mut r = vec![0.0; n];
            let st = e.step(chunk, &mut rng, &mut r);
            let s = e.state();
            let cells: Vec<(i64, i64)> =
                s["boulder"]["cells"].as_array().unwrap().iter().map(|c| (c[0].as_i64().unwrap(), c[1].as_i64().unwrap())).collect();
            let goal: Vec<(i64, i64)> =
                s["goal"].as_array().unwrap().iter().map(|c| (c[0].as_i64().unwrap(), c[1].as_i64().unwrap())).collect();
            for &(x, y) in &cells { prop_assert!(x >= 0 && y >= 0 && (x as usize) < size && (y as usize) < size); }
            let a = agents(&e);
            for (i, p) in a.iter().enumerate() {
                prop_assert!(p.0 >= 0 && p.1 >= 0 && (p.0 as usize) < size && (p.1 as usize) < size);
                prop_assert!(!cells.contains(p), "agent on the boulder");
                prop_assert!(!a[..i].contains(p), "two agents on one cell");
            }
            let b1 = boulder(&e);
            let pushed = b1 != b0;
            if pushed {
                let (dx, dy) = [(0, -1), (0, 1), (-1, 0), (1, 0)][dir as usize];
                prop_assert_eq!(b1, (b0.0 + dx, b0.1 + dy));
                prop_assert!(r.iter().all(|&x| x >= 0.1f32 as f64));
            }
            for &x in &r { prop_assert!(allowed.contains(&x), "reward {x}"); }
            let mut sorted = cells.clone();
            sorted.sort();
            let mut g = goal.clone();
            g.sort();
            prop_assert_eq!(st.terminated, sorted == g);
            e.write_obs(&mut o);
            prop_assert!(o.iter().all(|v| *v == 0.0 || *v == 1.0));
            if st.done() {
                e.reset(&mut rng);
            }
        }
    }
}
