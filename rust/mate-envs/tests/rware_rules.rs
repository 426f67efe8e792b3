//! Scenario tests for the subtle RWARE rules (`docs/environments.md#rware-step` and "RWARE
//! quirks"), built from small layout strings and explicit states, plus a property test over random
//! play and tests of the error paths.

use mate_envs::rware::{action, Rware, RwareConfig, RwareLayout};
use mate_envs::{Env, EnvError, Rng, ScriptedChance, StepChance};
use proptest::prelude::*;
use serde_json::{json, Value};

const F: u32 = action::FORWARD;
const N: u32 = action::NOOP;
const L: u32 = action::LEFT;
const T: u32 = action::TOGGLE_LOAD;
const UP: u8 = 0;
const DOWN: u8 = 1;
const LEFT: u8 = 2;
const RIGHT: u8 = 3;

/// Open floor with two shelves in the top corners (shelf 0 at (0,0), shelf 1 at (8,0)).
const OPEN: &str = "x.......x\n.........\n.........\n....g....";
/// A row of shelf locations (shelves 0..=6 at (1..=7, 1)) above open floor, two goals.
const ROW: &str = ".........\n.xxxxxxx.\n.........\n...gg....";

fn cfg(layout: &str, n_agents: usize, queue: usize) -> RwareConfig {
    RwareConfig { layout: RwareLayout::Text(layout.into()), n_agents, sensor_range: 2, request_queue_size: Some(queue), max_steps: 500 }
}

fn make(layout: &str, n_agents: usize) -> Rware {
    Rware::new(&cfg(layout, n_agents, 1)).unwrap()
}

/// An agent spec: (x, y, dir, carried shelf).
type A = (usize, usize, u8, Option<u32>);

/// Put the env into a state: agents as given, shelves at home except carried ones (moved to
/// their carrier) and those in `moved`, requests as given.
fn put(env: &mut Rware, agents: &[A], moved: &[(u32, usize, usize)], requests: &[u32]) {
    let mut shelves: Vec<(usize, usize)> = env.layout().shelf_homes();
    for &(k, x, y) in moved {
        shelves[k as usize] = (x, y);
    }
    for &(x, y, _, c) in agents {
        if let Some(k) = c {
            shelves[k as usize] = (x, y);
        }
    }
    let s = json!({
        "step": 0,
        "agents": agents.iter().map(|&(x, y, d, c)| json!({"pos": [x, y], "dir": d, "carrying": c})).collect::<Vec<_>>(),
        "shelves": shelves.iter().map(|&(x, y)| json!([x, y])).collect::<Vec<_>>(),
        "requests": requests,
    });
    env.set_state(&s).unwrap_or_else(|e| panic!("scenario state rejected: {e}"));
}

fn step_with(env: &mut Rware, actions: &[u32], chance: &mut dyn StepChance) -> Vec<f64> {
    let mut rewards = vec![f64::NAN; actions.len()];
    env.step(actions, chance, &mut rewards);
    rewards
}

fn step(env: &mut Rware, actions: &[u32]) -> Vec<f64> {
    step_with(env, actions, &mut Rng::new(1))
}

fn agents(env: &Rware) -> Vec<(usize, usize, u8, Option<u32>)> {
    env.state()["agents"]
        .as_array()
        .unwrap()
        .iter()
        .map(|a| {
            let p = &a["pos"];
            (
                p[0].as_u64().unwrap() as usize,
                p[1].as_u64().unwrap() as usize,
                a["dir"].as_u64().unwrap() as u8,
                a["carrying"].as_u64().map(|c| c as u32),
            )
        })
        .collect()
}

fn pos(env: &Rware) -> Vec<(usize, usize)> {
    agents(env).iter().map(|a| (a.0, a.1)).collect()
}

fn shelf_pos(env: &Rware, k: usize) -> (usize, usize) {
    let s = &env.state()["shelves"][k];
    (s[0].as_u64().unwrap() as usize, s[1].as_u64().unwrap() as usize)
}

#[test]
fn head_on_swap_freezes_the_whole_component() {
    let mut e = make(OPEN, 3);
    // 0 and 1 face each other; 2 queues behind 0.
    put(&mut e, &[(2, 1, RIGHT, None), (3, 1, LEFT, None), (1, 1, RIGHT, None)], &[], &[0]);
    step(&mut e, &[F, F, F]);
    assert_eq!(pos(&e), vec![(2, 1), (3, 1), (1, 1)]);
    assert_eq!(e.effective_actions(), &[N, N, N]);
}

#[test]
fn rotation_cycle_of_four_moves_everyone() {
    let mut e = make(OPEN, 4);
    put(&mut e, &[(1, 1, RIGHT, None), (2, 1, DOWN, None), (2, 2, LEFT, None), (1, 2, UP, None)], &[], &[0]);
    step(&mut e, &[F, F, F, F]);
    assert_eq!(pos(&e), vec![(2, 1), (2, 2), (1, 2), (1, 1)]);
    assert_eq!(e.effective_actions(), &[F, F, F, F]);
}

#[test]
fn longest_chain_wins_over_lower_index() {
    let mut e = make(OPEN, 3);
    // Agent 0 alone wants (3,1); agents 2 -> 1 -> (3,1) form a chain of length 2.
    put(&mut e, &[(4, 1, LEFT, None), (2, 1, RIGHT, None), (1, 1, RIGHT, None)], &[], &[0]);
    step(&mut e, &[F, F, F]);
    assert_eq!(pos(&e), vec![(4, 1), (3, 1), (2, 1)]);
    assert_eq!(e.effective_actions(), &[N, F, F]);
}

#[test]
fn equal_length_contest_goes_to_the_earlier_registered_agent() {
    for flip in [false, true] {
        let mut e = make(OPEN, 2);
        let (a, b) = ((4, 1, LEFT, None), (2, 1, RIGHT, None));
        put(&mut e, &if flip { [b, a] } else { [a, b] }, &[], &[0]);
        step(&mut e, &[F, F]);
        let loser_start = if flip { (4usize, 1usize) } else { (2, 1) };
        assert_eq!(pos(&e)[0], (3, 1), "agent 0 registered first and moves");
        assert_eq!(pos(&e)[1], loser_start, "agent 1 stays");
        assert_eq!(e.effective_actions(), &[F, N]);
    }
}

#[test]
fn set_order_tie_break_of_appendix_b() {
    // The situation of rware-tiny-4ag-ch3 episode 0, step 239 (unloaded agents): agents 1 and 3
    // contest (6,1) with equal chains while 0 and 2 move elsewhere. The contest component has 3
    // of the 7 graph nodes, so networkx iterates a CPython set: agent 3 wins although agent 1's
    // start was registered first.
    let tiny = "..........\n.xx....xx.\n.xx....xx.\n.xx....xx.\n..........\n....gg....";
    let mut e = make(tiny, 4);
    put(&mut e, &[(7, 2, DOWN, None), (7, 1, LEFT, None), (5, 1, UP, None), (6, 2, UP, None)], &[], &[0]);
    step(&mut e, &[F, F, F, F]);
    assert_eq!(e.effective_actions(), &[F, N, F, F]);
    assert_eq!(pos(&e), vec![(7, 3), (7, 1), (5, 0), (6, 1)]);
}

#[test]
fn follower_enters_the_cell_its_leader_vacates() {
    for leader_first in [true, false] {
        let mut e = make(OPEN, 2);
        let (lead, follow) = ((3, 2, RIGHT, None), (2, 2, RIGHT, None));
        put(&mut e, &if leader_first { [lead, follow] } else { [follow, lead] }, &[], &[0]);
        step(&mut e, &[F, F]);
        let p = pos(&e);
        let (pl, pf) = if leader_first { (p[0], p[1]) } else { (p[1], p[0]) };
        assert_eq!((pl, pf), ((4, 2), (3, 2)));
    }
    // If the leader turns instead, the follower stays.
    let mut e = make(OPEN, 2);
    put(&mut e, &[(3, 2, RIGHT, None), (2, 2, RIGHT, None)], &[], &[0]);
    step(&mut e, &[L, F]);
    assert_eq!(agents(&e), vec![(3, 2, UP, None), (2, 2, RIGHT, None)]);
    assert_eq!(e.effective_actions(), &[L, N]);
}

#[test]
fn forward_into_the_wall_stays_and_blocks_others() {
    let mut e = make(OPEN, 2);
    put(&mut e, &[(0, 1, LEFT, None), (1, 1, LEFT, None)], &[], &[0]);
    step(&mut e, &[F, F]);
    assert_eq!(pos(&e), vec![(0, 1), (1, 1)]);
    assert_eq!(e.effective_actions(), &[F, N], "the wall push stays FORWARD (a committed self-loop)");
}

#[test]
fn loaded_agent_is_blocked_by_a_standing_shelf_but_may_follow_a_loaded_agent() {
    // Loaded agent 0 at (1,2) faces the standing shelf 0 at (1,1): carry-cancelled; agent 1
    // queued behind it is blocked too.
    let mut e = make(ROW, 2);
    put(&mut e, &[(1, 2, UP, Some(6)), (1, 3, UP, None)], &[], &[0]);
    step(&mut e, &[F, F]);
    assert_eq!(pos(&e), vec![(1, 2), (1, 3)]);
    assert_eq!(e.effective_actions(), &[N, N]);

    // An unloaded agent drives under a standing shelf freely.
    let mut e = make(ROW, 2);
    put(&mut e, &[(1, 2, UP, None), (5, 3, UP, None)], &[], &[0]);
    step(&mut e, &[F, N]);
    assert_eq!(pos(&e)[0], (1, 1));

    // A loaded agent follows a loaded leader into the leader's (shelf-holding) cell.
    let mut e = make(ROW, 2);
    put(&mut e, &[(2, 2, RIGHT, Some(1)), (1, 2, RIGHT, Some(0))], &[], &[2]);
    step(&mut e, &[F, F]);
    assert_eq!(pos(&e), vec![(3, 2), (2, 2)]);
    assert_eq!((shelf_pos(&e, 1), shelf_pos(&e, 0)), ((3, 2), (2, 2)), "carried shelves move with their carriers");

    // A loaded agent may not enter the cell of an *unloaded* agent standing under a shelf,
    // even if that agent moves away: the shelf stays.
    let mut e = make(ROW, 2);
    put(&mut e, &[(3, 1, DOWN, None), (3, 0, DOWN, Some(6))], &[], &[0]);
    step(&mut e, &[F, F]);
    assert_eq!(pos(&e), vec![(3, 2), (3, 0)]);
    assert_eq!(e.effective_actions(), &[F, N]);
}

#[test]
fn pick_up_and_drop_rules() {
    // Toggle on an empty corridor, and on an empty shelf location (agent 2 carries its shelf
    // away): nothing.
    let mut e = make(ROW, 3);
    put(&mut e, &[(0, 2, UP, None), (3, 1, UP, None), (8, 0, UP, Some(2))], &[], &[0]);
    step(&mut e, &[T, T, N]);
    assert_eq!(agents(&e).iter().map(|a| a.3).collect::<Vec<_>>(), vec![None, None, Some(2)]);
    let mut e = make(ROW, 2);
    // Toggle under a shelf: pick it up.
    put(&mut e, &[(2, 1, DOWN, None), (0, 0, UP, None)], &[], &[0]);
    step(&mut e, &[T, N]);
    assert_eq!(agents(&e)[0].3, Some(1));
    // Carry it onto the corridor: toggling there does nothing (no drop on highways).
    step(&mut e, &[F, N]);
    step(&mut e, &[T, N]);
    assert_eq!(agents(&e)[0], (2, 2, DOWN, Some(1)));
    assert_eq!(shelf_pos(&e, 1), (2, 2));
    // Agent 1 has carried shelf 4 away from (5,1); agent 0 drives in and drops shelf 1 there.
    put(&mut e, &[(5, 2, UP, Some(1)), (0, 0, UP, Some(4))], &[], &[0]);
    step(&mut e, &[F, N]);
    assert_eq!(pos(&e)[0], (5, 1));
    step(&mut e, &[T, N]);
    assert_eq!(agents(&e)[0].3, None);
    assert_eq!(shelf_pos(&e, 1), (5, 1), "dropped on a shelf location that is not its home");
    // Picking it up again works.
    step(&mut e, &[T, N]);
    assert_eq!(agents(&e)[0].3, Some(1));
}

#[test]
fn delivery_rewards_the_agent_on_the_goal_and_keeps_the_shelf() {
    let mut e = make(ROW, 2);
    // Agent 1 carries requested shelf 2 next to goal (4,3).
    put(&mut e, &[(0, 0, RIGHT, None), (4, 2, DOWN, Some(2))], &[], &[2]);
    let mut chance = ScriptedChance::new([5], []);
    let r = step_with(&mut e, &[N, F], &mut chance);
    assert_eq!(r, vec![0.0, 1.0]);
    assert!(chance.error.is_none() && chance.picks.is_empty());
    assert_eq!(e.requests(), &[5]);
    assert_eq!(agents(&e)[1], (4, 3, DOWN, Some(2)), "the shelf stays on the agent");
    // Standing on the goal with a shelf that is no longer requested gives nothing.
    let r = step(&mut e, &[N, N]);
    assert_eq!(r, vec![0.0, 0.0]);
}

#[test]
fn chained_delivery_in_goal_order() {
    let mut e = make(ROW, 2);
    // Agent 1 is parked on goal 1 (4,3) with unrequested shelf 4; agent 0 brings requested
    // shelf 2 to goal 0 (3,3). The replacement drawn for shelf 2 is shelf 4, which is then
    // delivered in the same step at goal 1; its replacement is shelf 6.
    put(&mut e, &[(3, 2, DOWN, Some(2)), (4, 3, UP, Some(4))], &[], &[2]);
    let mut chance = ScriptedChance::new([4, 6], []);
    let r = step_with(&mut e, &[F, N], &mut chance);
    assert!(chance.error.is_none() && chance.picks.is_empty(), "{:?}", chance.error);
    assert_eq!(r, vec![1.0, 1.0]);
    assert_eq!(e.requests(), &[6]);
}

/// A chance source that records the candidate lists it is offered.
struct Spy(Vec<Vec<u32>>);
impl StepChance for Spy {
    fn pick(&mut self, candidates: &[u32]) -> u32 {
        self.0.push(candidates.to_vec());
        *candidates.last().unwrap()
    }
    fn order(&mut self, _order: &mut [usize]) {
        unreachable!("RWARE never asks for an order")
    }
}

#[test]
fn new_request_candidates_exclude_the_whole_current_queue() {
    let mut e = Rware::new(&cfg(ROW, 2, 3)).unwrap();
    put(&mut e, &[(3, 2, DOWN, Some(2)), (0, 0, UP, None)], &[], &[5, 2, 0]);
    let mut spy = Spy(Vec::new());
    let r = step_with(&mut e, &[F, N], &mut spy);
    assert_eq!(r, vec![1.0, 0.0]);
    assert_eq!(spy.0, vec![vec![1, 3, 4, 6]], "ascending, without 0, 2 (delivered) and 5");
    assert_eq!(e.requests(), &[5, 6, 0], "the replacement takes the delivered shelf's slot");
}

#[test]
fn episode_ends_by_truncation_at_max_steps() {
    let mut c = cfg(OPEN, 1, 1);
    c.max_steps = 3;
    let mut e = Rware::new(&c).unwrap();
    e.reset(&mut Rng::new(3));
    let mut r = [0.0];
    for t in 1..=3 {
        let s = e.step(&[N], &mut Rng::new(0), &mut r);
        assert_eq!((s.terminated, s.truncated), (false, t == 3));
        assert_eq!(e.step_count(), t);
    }
}

#[test]
fn observation_layout_and_rotation() {
    let mut e = make(OPEN, 2);
    // Agent 0 at (4,2) facing UP, agent 1 directly in front of it at (4,1); goal at (4,3) behind.
    put(&mut e, &[(4, 2, UP, None), (4, 1, LEFT, None)], &[], &[0]);
    let d = e.dims().obs_dim;
    assert_eq!(d, 131);
    let mut o = vec![0f32; 2 * d];
    e.write_obs(&mut o);
    let at = |o: &[f32], agent: usize, ch: usize, r: usize, c: usize| o[agent * d + ch * 25 + r * 5 + c];
    assert_eq!(at(&o, 0, 2, 2, 2), 1.0, "self in the AGENTS channel");
    assert_eq!(at(&o, 0, 4, 2, 2), 0.0, "own cell is not accessible");
    assert_eq!(at(&o, 0, 2, 1, 2), 1.0, "agent 1 one row ahead");
    assert_eq!(at(&o, 0, 3, 3, 2), 1.0, "goal one row behind");
    assert_eq!(at(&o, 0, 4, 0, 0), 1.0, "(2,0), two ahead and two left, is free");
    assert_eq!(at(&o, 0, 4, 4, 0), 0.0, "y = 4 is outside the grid");
    // Agent 1 faces LEFT: ahead is -x, its right hand is -y, so agent 0 at (4,2) = agent 1 +
    // (0,+1) is one step to its left (centre row, column 1).
    assert_eq!(at(&o, 1, 2, 2, 1), 1.0);
    // Shelf 0 at (0,0) = agent 1 + (-4,-1): 4 ahead is outside the 5x5 view, so no shelf seen.
    assert_eq!((0..25).map(|k| o[d + k]).sum::<f32>(), 0.0);
    // Features: direction one-hot, on_highway, carrying.
    assert_eq!(&o[125..131], &[1.0, 0.0, 0.0, 0.0, 1.0, 0.0]);
    assert_eq!(&o[d + 125..d + 131], &[0.0, 0.0, 1.0, 0.0, 1.0, 0.0]);
    // Outside the grid everything is 0: agent 0 at (0,0) facing UP sees nothing ahead.
    put(&mut e, &[(0, 0, UP, None), (4, 1, LEFT, None)], &[], &[0]);
    e.write_obs(&mut o);
    for ch in 0..5 {
        for c in 0..5 {
            assert_eq!(at(&o, 0, ch, 0, c), 0.0);
            assert_eq!(at(&o, 0, ch, 1, c), 0.0);
        }
    }
    assert_eq!(at(&o, 0, 0, 2, 2), 1.0, "agent stands under shelf 0");
    assert_eq!(at(&o, 0, 1, 2, 2), 1.0, "shelf 0 is requested");
    assert_eq!(o[129], 0.0, "on a shelf location: on_highway = 0");
    // Other sensor ranges give 5·(2s+1)²+6 values.
    let mut c = cfg(OPEN, 1, 1);
    c.sensor_range = 3;
    assert_eq!(Rware::new(&c).unwrap().dims().obs_dim, 5 * 49 + 6);
}

#[test]
fn malformed_layouts_report_line_and_column() {
    let cases: [(&str, usize, usize); 4] =
        [("...\n.q.\n.g.", 2, 2), ("\n\n..x\n..\n.g.", 4, 3), ("..x\n.x.", 1, 1), ("x..\n.g. \n x.y", 3, 4)];
    for (text, line, column) in cases {
        match Rware::new(&cfg(text, 1, 1)) {
            Err(EnvError::Layout { line: l, column: c, message }) => {
                assert_eq!((l, c), (line, column), "{text:?}: {message}");
                assert!(!message.is_empty());
            }
            other => panic!("{text:?}: expected a layout error, got {other:?}"),
        }
    }
    let e = Rware::new(&cfg("...\n.q.\n.g.", 1, 1)).unwrap_err().to_string();
    assert!(e.contains("'x'") && e.contains("'.'") && e.contains("'g'"), "{e}");
}

#[test]
fn invalid_configs_are_rejected() {
    let gen = |rows, cols, ch, n, q: Option<usize>| RwareConfig {
        layout: RwareLayout::Generated { shelf_rows: rows, shelf_columns: cols, column_height: ch },
        n_agents: n,
        sensor_range: 2,
        request_queue_size: q,
        max_steps: 500,
    };
    assert!(Rware::new(&gen(1, 3, 3, 2, None)).is_ok());
    for bad in [
        gen(1, 4, 3, 2, None),
        gen(1, 3, 0, 2, None),
        gen(0, 3, 3, 2, None),
        gen(1, 3, 3, 0, None),
        gen(1, 3, 3, 61, None),
        gen(1, 3, 3, 2, Some(12)),
        gen(1, 3, 3, 2, Some(0)),
    ] {
        assert!(matches!(Rware::new(&bad), Err(EnvError::Config { .. })), "{bad:?}");
    }
    let mut c = gen(1, 3, 3, 2, None);
    c.sensor_range = 0;
    assert!(Rware::new(&c).is_err());
}

#[test]
fn bad_states_are_rejected_and_leave_the_env_unchanged() {
    let mut e = make(ROW, 2);
    put(&mut e, &[(3, 2, DOWN, Some(2)), (0, 0, UP, None)], &[], &[5]);
    let before = e.state();
    let mut o_before = vec![0f32; 2 * 131];
    e.write_obs(&mut o_before);
    let good = before.clone();
    type Edit = Box<dyn Fn(&mut Value)>;
    let edits: Vec<(&str, Edit)> = vec![
        ("not an object", Box::new(|s| *s = json!([1, 2]))),
        ("missing step", Box::new(|s| drop(s.as_object_mut().unwrap().remove("step")))),
        ("agent out of bounds", Box::new(|s| s["agents"][1]["pos"] = json!([9, 0]))),
        ("agents on one cell", Box::new(|s| s["agents"][1]["pos"] = json!([3, 2]))),
        ("bad direction", Box::new(|s| s["agents"][1]["dir"] = json!(4))),
        ("negative coordinate", Box::new(|s| s["agents"][1]["pos"] = json!([-1, 0]))),
        ("too few agents", Box::new(|s| drop(s["agents"].as_array_mut().unwrap().pop()))),
        ("carried shelf elsewhere", Box::new(|s| s["shelves"][2] = json!([3, 1]))),
        ("unknown carried shelf", Box::new(|s| s["agents"][1]["carrying"] = json!(7))),
        ("two shelves on one cell", Box::new(|s| s["shelves"][0] = json!([2, 1]))),
        ("shelf standing on a corridor", Box::new(|s| s["shelves"][0] = json!([0, 2]))),
        ("wrong shelf count", Box::new(|s| drop(s["shelves"].as_array_mut().unwrap().pop()))),
        ("duplicate carrier", Box::new(|s| s["agents"][1]["carrying"] = json!(2))),
        ("request out of range", Box::new(|s| s["requests"] = json!([7]))),
        ("wrong queue length", Box::new(|s| s["requests"] = json!([5, 1]))),
        ("width mismatch", Box::new(|s| s["width"] = json!(8))),
        ("layout mismatch", Box::new(|s| s["layout"][0] = json!("........."[..8].to_string() + "x"))),
        ("goals mismatch", Box::new(|s| s["goals"] = json!([[3, 3]]))),
        ("step beyond the limit", Box::new(|s| s["step"] = json!(501))),
    ];
    for (what, edit) in edits {
        let mut s = good.clone();
        edit(&mut s);
        let r = e.set_state(&s);
        assert!(matches!(r, Err(EnvError::State { .. })), "{what}: expected a state error, got {r:?}");
        assert_eq!(e.state(), before, "{what}: state changed");
        let mut o = vec![0f32; 2 * 131];
        e.write_obs(&mut o);
        assert_eq!(o, o_before, "{what}: observation changed");
    }
    let mut q2 = Rware::new(&cfg(ROW, 2, 2)).unwrap();
    let mut s = q2.state();
    s["requests"] = json!([3, 3]);
    assert!(q2.set_state(&s).is_err(), "duplicate requests");
    // Static fields may be omitted, and a full round trip is exact.
    let mut s = good.clone();
    for k in ["width", "height", "layout", "goals"] {
        s.as_object_mut().unwrap().remove(k);
    }
    e.set_state(&s).unwrap();
    assert_eq!(e.state(), before);
}

#[test]
fn rendering_smoke() {
    let mut e = make(ROW, 2);
    put(&mut e, &[(3, 2, DOWN, Some(2)), (0, 0, RIGHT, None)], &[], &[5]);
    let f = e.render_rgb();
    assert_eq!((f.width, f.height), (9 * 31 + 1, 4 * 31 + 1));
    assert_eq!(f.get(0, 0), Some([0, 0, 0]), "grid line");
    let centre = |x: usize, y: usize| f.get(x * 31 + 16, y * 31 + 16).unwrap();
    assert_eq!(centre(3, 2), [0, 0, 0], "facing line through the centre");
    assert_eq!(f.get(3 * 31 + 11, 2 * 31 + 16), Some([255, 0, 0]), "loaded agent is red");
    assert_eq!(f.get(11, 16), Some([255, 140, 0]), "unloaded agent is orange");
    assert_eq!(f.get(31 + 4, 31 + 4), Some([72, 61, 139]), "standing shelf colour (inset 2 px)");
    assert_eq!(f.get(6 * 31 + 4, 31 + 4), Some([0, 128, 128]), "requested shelf 5 at (6,1)");
    assert_eq!(f.get(3 * 31 + 2, 3 * 31 + 2), Some([60, 60, 60]), "goal");
    let t = e.render_text();
    let rows: Vec<&str> = t.lines().collect();
    assert_eq!(rows[1], ">........");
    assert_eq!(rows[2], ".xx.xxXx.");
    assert_eq!(rows[3], "...D.....");
    assert_eq!(rows[4], "...gg....");
}

/// "RWARE observation" in docs/environments.md, written as directly as possible from the JSON state
/// (no shared code with the env).
fn naive_obs(s: &Value, range: usize) -> Vec<f32> {
    let rows: Vec<Vec<char>> = s["layout"].as_array().unwrap().iter().map(|r| r.as_str().unwrap().chars().collect()).collect();
    let (w, h) = (rows[0].len() as i64, rows.len() as i64);
    let xy = |p: &Value| (p[0].as_i64().unwrap(), p[1].as_i64().unwrap());
    let agents: Vec<&Value> = s["agents"].as_array().unwrap().iter().collect();
    let shelves: Vec<(i64, i64)> = s["shelves"].as_array().unwrap().iter().map(xy).collect();
    let requests: Vec<usize> = s["requests"].as_array().unwrap().iter().map(|v| v.as_u64().unwrap() as usize).collect();
    let side = 2 * range as i64 + 1;
    let mut out = Vec::new();
    for a in &agents {
        let (ax, ay) = xy(&a["pos"]);
        let dir = a["dir"].as_u64().unwrap() as usize;
        let f = [(0, -1), (0, 1), (-1, 0), (1, 0)][dir];
        let rv = [(1, 0), (-1, 0), (0, -1), (0, 1)][dir];
        for ch in 0..5 {
            for r in 0..side {
                for c in 0..side {
                    let (k, j) = (range as i64 - r, c - range as i64);
                    let (x, y) = (ax + k * f.0 + j * rv.0, ay + k * f.1 + j * rv.1);
                    let inside = x >= 0 && y >= 0 && x < w && y < h;
                    let shelf = shelves.iter().position(|&p| p == (x, y));
                    let agent = agents.iter().any(|b| xy(&b["pos"]) == (x, y));
                    let v = inside
                        && match ch {
                            0 => shelf.is_some(),
                            1 => shelf.is_some_and(|k| requests.contains(&k)),
                            2 => agent,
                            3 => rows[y as usize][x as usize] == 'g',
                            _ => !agent,
                        };
                    out.push(v as u8 as f32);
                }
            }
        }
        for k in 0..4 {
            out.push((k == dir) as u8 as f32);
        }
        out.push((rows[ay as usize][ax as usize] != 'x') as u8 as f32);
        out.push(!a["carrying"].is_null() as u8 as f32);
    }
    out
}

/// Every layout kind the tasks use, plus a few odd ones.
fn layouts() -> Vec<RwareLayout> {
    let mut v = vec![
        RwareLayout::Generated { shelf_rows: 1, shelf_columns: 3, column_height: 3 },
        RwareLayout::Generated { shelf_rows: 2, shelf_columns: 3, column_height: 5 },
        RwareLayout::Generated { shelf_rows: 2, shelf_columns: 5, column_height: 8 },
        RwareLayout::Text(".....\nxx.xx\nx...x\nx...x\nxx.xx\n.....\n..g..".into()),
        RwareLayout::Text(format!(
            "{}\n{}\n{}\n{}\n{}\n{}",
            ".".repeat(20),
            ".xx.................",
            ".xx.................",
            ".xx.................",
            ".".repeat(20),
            ".........gg........."
        )),
        RwareLayout::Text(format!(
            "{}\n{}\n{}\n{}\n{}",
            ".".repeat(20),
            ".xx..............xx.",
            ".xx..............xx.",
            ".".repeat(20),
            ".........gg........."
        )),
    ];
    v.push(RwareLayout::Text("xxx\nxgx\nxxx".into())); // crowded: almost every cell is a shelf
    v.push(RwareLayout::Text(OPEN.into()));
    v
}

fn check_invariants(e: &Rware, rewards: &[f64], queue_size: usize) -> Result<(), String> {
    let s = e.state();
    let (w, h) = (s["width"].as_u64().unwrap(), s["height"].as_u64().unwrap());
    let xy = |p: &Value| (p[0].as_u64().unwrap(), p[1].as_u64().unwrap());
    let ag = s["agents"].as_array().unwrap();
    let sh: Vec<(u64, u64)> = s["shelves"].as_array().unwrap().iter().map(xy).collect();
    let mut cells = std::collections::HashSet::new();
    for a in ag {
        let p = xy(&a["pos"]);
        if p.0 >= w || p.1 >= h {
            return Err(format!("agent out of bounds {p:?}"));
        }
        if !cells.insert(p) {
            return Err(format!("two agents at {p:?}"));
        }
        if let Some(c) = a["carrying"].as_u64() {
            if sh[c as usize] != p {
                return Err(format!("carried shelf {c} at {:?}, carrier at {p:?}", sh[c as usize]));
            }
        }
    }
    let distinct: std::collections::HashSet<_> = sh.iter().collect();
    if distinct.len() != sh.len() || sh.len() != e.n_shelves() {
        return Err("shelves not conserved or not on distinct cells".into());
    }
    let q: std::collections::HashSet<u64> = s["requests"].as_array().unwrap().iter().map(|v| v.as_u64().unwrap()).collect();
    if q.len() != queue_size || q.iter().any(|&k| k as usize >= e.n_shelves()) {
        return Err(format!("bad queue {}", s["requests"]));
    }
    if rewards.iter().any(|&r| r != 0.0 && r != 1.0) {
        return Err(format!("rewards {rewards:?}"));
    }
    // Observations equal a naive implementation of the spec's formula.
    let d = e.dims();
    let mut o = vec![0f32; d.n_agents * d.obs_dim];
    e.write_obs(&mut o);
    if o != naive_obs(&s, e.config().sensor_range) {
        return Err("observation differs from the naive spec implementation".into());
    }
    // The JSON state is complete: a round trip reproduces state and observations.
    let mut twin = e.clone();
    twin.reset(&mut Rng::new(99));
    twin.set_state(&s).map_err(|x| x.to_string())?;
    let d = e.dims();
    let (mut o1, mut o2) = (vec![0f32; d.n_agents * d.obs_dim], vec![1f32; d.n_agents * d.obs_dim]);
    e.write_obs(&mut o1);
    twin.write_obs(&mut o2);
    if o1 != o2 {
        return Err("observation differs after a state round trip".into());
    }
    Ok(())
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(48))]
    #[test]
    fn random_play_keeps_the_invariants(layout_ix in 0usize..8, n_agents in 1usize..7, sensor_range in 1usize..5, seed in any::<u64>()) {
        let layout = layouts()[layout_ix].clone();
        let probe = Rware::new(&RwareConfig { layout: layout.clone(), n_agents: 1, sensor_range: 2, request_queue_size: Some(1), max_steps: 500 }).unwrap();
        let cells = probe.layout().width * probe.layout().height;
        let n_agents = n_agents.min(cells);
        let queue = n_agents.min(probe.n_shelves() - 1);
        // Sensor range 2 half of the time (the fixed-size observation path), else 1, 3 or 4.
        let sensor_range = if seed % 2 == 0 { 2 } else { sensor_range };
        let cfg = RwareConfig { layout, n_agents, sensor_range, request_queue_size: Some(queue), max_steps: 500 };
        let mut e = Rware::new(&cfg).unwrap();
        let mut rng = Rng::new(seed);
        e.reset(&mut rng);
        let mut rewards = vec![0.0; n_agents];
        let mut actions = vec![0u32; n_agents];
        check_invariants(&e, &rewards, queue).map_err(TestCaseError::fail)?;
        for t in 0..300 {
            // Bias towards FORWARD so that conflicts, pick-ups and deliveries happen often.
            for a in actions.iter_mut() {
                *a = [0, 1, 1, 1, 2, 3, 4][rng.below(7)];
            }
            let st = e.step(&actions, &mut rng, &mut rewards);
            prop_assert!(!st.terminated);
            if t % 7 == 0 || rewards.iter().any(|&r| r > 0.0) {
                check_invariants(&e, &rewards, queue).map_err(TestCaseError::fail)?;
            }
        }
    }
}

#[test]
fn rotations_follow_the_reference_cycle() {
    let mut e = make(OPEN, 1);
    put(&mut e, &[(4, 1, UP, None)], &[], &[0]);
    let mut dirs = Vec::new();
    for _ in 0..4 {
        step(&mut e, &[action::LEFT]);
        dirs.push(agents(&e)[0].2);
    }
    assert_eq!(dirs, vec![LEFT, DOWN, RIGHT, UP], "counter-clockwise UP→LEFT→DOWN→RIGHT→UP");
    dirs.clear();
    for _ in 0..4 {
        step(&mut e, &[action::RIGHT]);
        dirs.push(agents(&e)[0].2);
    }
    assert_eq!(dirs, vec![RIGHT, DOWN, LEFT, UP], "clockwise UP→RIGHT→DOWN→LEFT→UP");
}
