//! LBF rule tests (`docs/environments.md#lbf`, with its quirks): hand-built states for the
//! loading, penalty, validity and movement rules, reset distributions, property tests over random
//! play, `set_state` validation, rendering smoke tests.

use mate_envs::lbf::{Lbf, LbfConfig};
use mate_envs::{Env, Rng, ScriptedChance, StepStatus};
use proptest::prelude::*;
use serde_json::{json, Value};

const NONE: u32 = 0;
const NORTH: u32 = 1;
const SOUTH: u32 = 2;
const WEST: u32 = 3;
const EAST: u32 = 4;
const LOAD: u32 = 5;

fn cfg(size: usize, players: usize, max_food: usize, penalty: f64) -> LbfConfig {
    LbfConfig { size, players, max_food, sight: 2, force_coop: false, penalty, max_episode_steps: 50 }
}

/// A state with the given players `(x, y, level)` and foods `(x, y, level)`.
fn state(step: u32, players: &[(i64, i64, u32)], foods: &[(i64, i64, u32)]) -> Value {
    let spawned: u32 = foods.iter().map(|f| f.2).sum();
    json!({
        "food_spawned": spawned,
        "step": step,
        "players": players.iter().map(|&(x, y, l)| json!({"pos": [x, y], "level": l})).collect::<Vec<_>>(),
        "foods": foods.iter().map(|&(x, y, l)| json!({"pos": [x, y], "level": l})).collect::<Vec<_>>(),
    })
}

fn env_with(c: &LbfConfig, s: &Value) -> Lbf {
    let mut e = Lbf::new(c).unwrap();
    e.set_state(s).unwrap();
    e
}

fn step(e: &mut Lbf, actions: &[u32]) -> (Vec<f64>, StepStatus) {
    let mut r = vec![f64::NAN; actions.len()];
    let mut chance = ScriptedChance::default();
    let st = e.step(actions, &mut chance, &mut r);
    assert!(chance.error.is_none(), "LBF must make no in-step random choice");
    (r, st)
}

fn positions(e: &Lbf) -> Vec<(i64, i64)> {
    e.state()["players"].as_array().unwrap().iter().map(|p| (p["pos"][0].as_i64().unwrap(), p["pos"][1].as_i64().unwrap())).collect()
}

fn foods(e: &Lbf) -> Vec<(i64, i64, u64)> {
    e.state()["foods"]
        .as_array()
        .unwrap()
        .iter()
        .map(|f| (f["pos"][0].as_i64().unwrap(), f["pos"][1].as_i64().unwrap(), f["level"].as_u64().unwrap()))
        .collect()
}

fn obs(e: &Lbf) -> Vec<f32> {
    let d = e.dims();
    let mut o = vec![f32::NAN; d.n_agents * d.obs_dim];
    e.write_obs(&mut o);
    o
}

#[test]
fn coop_load_needs_the_whole_group() {
    let c = LbfConfig { force_coop: true, ..cfg(8, 2, 1, 0.0) };
    // Food level 3 at (3, 3); player 0 (level 1) west of it, player 1 (level 2) east of it.
    let s = state(0, &[(2, 3, 1), (4, 3, 2)], &[(3, 3, 3)]);
    let mut e = env_with(&c, &s);
    let (r, st) = step(&mut e, &[LOAD, NONE]);
    assert_eq!(r, vec![0.0, 0.0]);
    assert_eq!(foods(&e).len(), 1, "level 1 alone cannot load level-3 food");
    assert!(!st.done());
    let (r, _) = step(&mut e, &[NONE, LOAD]);
    assert_eq!(foods(&e).len(), 1, "level 2 alone cannot load level-3 food");
    assert_eq!(r, vec![0.0, 0.0]);
    let (r, st) = step(&mut e, &[LOAD, LOAD]);
    assert!(foods(&e).is_empty());
    // level * food / (group * spawned): 1*3/(3*3) and 2*3/(3*3).
    assert_eq!(r, vec![3.0 / 9.0, 6.0 / 9.0]);
    assert!(st.terminated && !st.truncated);
}

#[test]
fn failed_load_penalises_only_the_group() {
    let c = cfg(8, 3, 2, 0.1);
    // Food level 3 at (3, 3) next to players 0 and 1 (levels 1 + 1 < 3); player 2 elsewhere, also
    // loading a level-1 food it can collect.
    let s = state(0, &[(2, 3, 1), (3, 2, 1), (6, 6, 1)], &[(3, 3, 3), (6, 5, 1)]);
    let mut e = env_with(&c, &s);
    let (r, st) = step(&mut e, &[LOAD, LOAD, LOAD]);
    assert_eq!(r[0], -0.1);
    assert_eq!(r[1], -0.1);
    assert_eq!(r[2], 1.0 / 4.0, "1 * 1 / (1 * 4)");
    assert_eq!(foods(&e), vec![(3, 3, 3)]);
    assert!(!st.done());
    // A teammate that does not LOAD is not part of the group and is not penalised.
    let (r, _) = step(&mut e, &[LOAD, SOUTH, NONE]);
    assert_eq!(r, vec![-0.1, 0.0, 0.0]);
}

#[test]
fn load_without_adjacent_food_is_a_silent_none() {
    let c = cfg(8, 2, 1, 0.1);
    // Diagonal neighbours do not count.
    let s = state(0, &[(2, 2, 2), (5, 5, 1)], &[(3, 3, 1)]);
    let mut e = env_with(&c, &s);
    assert_eq!(e.effective_actions(&[LOAD, LOAD]), vec![NONE, NONE]);
    let (r, _) = step(&mut e, &[LOAD, LOAD]);
    assert_eq!(r, vec![0.0, 0.0]);
    assert_eq!(r[0].to_bits(), 0.0f64.to_bits(), "no -0.0 either");
    assert_eq!(foods(&e).len(), 1);
}

#[test]
fn invalid_moves_become_none() {
    let c = cfg(6, 2, 1, 0.0);
    let s = state(0, &[(0, 0, 1), (2, 3, 1)], &[(3, 3, 1)]);
    let mut e = env_with(&c, &s);
    // Off the grid (north, west) and into food (east) are NONE; moving onto a player is valid.
    assert_eq!(e.effective_actions(&[NORTH, EAST]), vec![NONE, NONE]);
    assert_eq!(e.effective_actions(&[WEST, NORTH]), vec![NONE, NORTH]);
    assert_eq!(e.effective_actions(&[SOUTH, LOAD]), vec![SOUTH, LOAD]);
    step(&mut e, &[NORTH, EAST]);
    assert_eq!(positions(&e), vec![(0, 0), (2, 3)]);
}

#[test]
fn swaps_pass_through_each_other() {
    let c = cfg(8, 2, 1, 0.0);
    let s = state(0, &[(2, 2, 1), (3, 2, 2)], &[(6, 6, 1)]);
    let mut e = env_with(&c, &s);
    step(&mut e, &[EAST, WEST]);
    assert_eq!(positions(&e), vec![(3, 2), (2, 2)]);
}

#[test]
fn same_target_blocks_both_and_chains_follow() {
    let c = cfg(8, 3, 1, 0.0);
    // Players 0 and 2 both claim (3, 2): both stay. Player 1 moves away: fine.
    let s = state(0, &[(2, 2, 1), (3, 5, 1), (4, 2, 1)], &[(6, 6, 1)]);
    let mut e = env_with(&c, &s);
    step(&mut e, &[EAST, SOUTH, WEST]);
    assert_eq!(positions(&e), vec![(2, 2), (3, 6), (4, 2)]);
    // A chain: 0 follows 2 into its vacated cell while 2 moves on.
    step(&mut e, &[EAST, NONE, EAST]);
    assert_eq!(positions(&e), vec![(3, 2), (3, 6), (5, 2)]);
    step(&mut e, &[NONE, NONE, WEST]);
    assert_eq!(positions(&e), vec![(3, 2), (3, 6), (4, 2)]);
    // Moving into the cell of a player that stays fails (two claimants).
    step(&mut e, &[EAST, NONE, NONE]);
    assert_eq!(positions(&e), vec![(3, 2), (3, 6), (4, 2)]);
}

#[test]
fn players_can_overlap_and_the_later_one_is_observed() {
    let c = cfg(8, 3, 1, 0.0);
    // Player 1 at (3, 3) tries EAST into (4, 3), as does player 2 from (5, 3): both fail.
    // Player 0 moves EAST from (2, 3) into (3, 3), which only it claims: it lands on player 1.
    let s = state(0, &[(2, 3, 2), (3, 3, 1), (5, 3, 2)], &[(6, 6, 1)]);
    let mut e = env_with(&c, &s);
    step(&mut e, &[EAST, EAST, WEST]);
    assert_eq!(positions(&e), vec![(3, 3), (3, 3), (5, 3)]);
    let o = obs(&e);
    let d = e.dims().obs_dim;
    let centre = 12; // row 2, column 2 of the 5×5 window
    assert_eq!(o[centre], 1.0, "agent 0 sees player 1's level on its own cell");
    assert_eq!(o[d + centre], 1.0);
    assert_eq!(o[2 * 25 + centre], 0.0, "occupied cell is not accessible");
    // From player 2 at (5, 3) the overlap cell is two columns west.
    assert_eq!(o[2 * d + 10], 1.0);
    // Both can walk off again separately.
    step(&mut e, &[NORTH, SOUTH, NONE]);
    assert_eq!(positions(&e), vec![(3, 2), (3, 4), (5, 3)]);
}

#[test]
fn normalised_rewards_sum_to_one_when_all_food_is_collected() {
    let c = cfg(10, 3, 3, 0.0);
    let s = state(0, &[(2, 1, 2), (2, 3, 1), (6, 4, 2)], &[(2, 2, 3), (6, 5, 2), (6, 8, 1)]);
    let mut e = env_with(&c, &s);
    let mut total = 0.0;
    let (r, _) = step(&mut e, &[LOAD, LOAD, LOAD]); // group {0,1} on level 3, {2} on level 2
    assert_eq!(r, vec![2.0 * 3.0 / (3.0 * 6.0), 3.0 / (3.0 * 6.0), 4.0 / (2.0 * 6.0)]);
    total += r.iter().sum::<f64>();
    for a in [SOUTH, SOUTH, SOUTH] {
        let (r, st) = step(&mut e, &[NONE, NONE, a]);
        total += r.iter().sum::<f64>();
        assert!(!st.done());
    }
    let (r, st) = step(&mut e, &[NONE, NONE, LOAD]);
    total += r.iter().sum::<f64>();
    assert!(st.terminated);
    assert!((total - 1.0).abs() < 1e-12, "total {total}");
}

#[test]
fn episode_end_flags() {
    let c = LbfConfig { max_episode_steps: 3, ..cfg(8, 1, 1, 0.0) };
    let mut e = env_with(&c, &state(0, &[(1, 1, 1)], &[(4, 4, 1)]));
    assert!(!step(&mut e, &[NONE]).1.done());
    assert!(!step(&mut e, &[NONE]).1.done());
    let st = step(&mut e, &[NONE]).1;
    assert!(st.truncated && !st.terminated);
    assert_eq!(e.step_count(), 3);
    // Collecting the last food on the limit step counts as terminated, not truncated.
    let mut e = env_with(&c, &state(2, &[(4, 3, 1)], &[(4, 4, 1)]));
    let (r, st) = step(&mut e, &[LOAD]);
    assert_eq!(r, vec![1.0]);
    assert!(st.terminated && !st.truncated);
}

#[test]
fn reset_distributions_follow_the_reference() {
    for (players, coop) in [(2, false), (4, false), (2, true), (4, true)] {
        let c = LbfConfig { force_coop: coop, ..cfg(10, players, 3, 0.0) };
        let mut e = Lbf::new(&c).unwrap();
        let mut rng = Rng::new(42);
        let mut levels_seen = [false; 3];
        let mut prev: Option<Vec<(i64, i64)>> = None;
        for _ in 0..500 {
            e.reset(&mut rng);
            assert_eq!(e.step_count(), 0);
            let st = e.state();
            let mut lv: Vec<u64> = st["players"].as_array().unwrap().iter().map(|p| p["level"].as_u64().unwrap()).collect();
            for &l in &lv {
                assert!((1..=2).contains(&l), "player level {l}");
                levels_seen[l as usize] = true;
            }
            lv.sort();
            let max_level: u64 = lv.iter().take(3).sum();
            let fs = foods(&e);
            assert!(!fs.is_empty());
            assert_eq!(st["food_spawned"].as_u64().unwrap(), fs.iter().map(|f| f.2).sum::<u64>());
            let pos = positions(&e);
            for &(x, y, l) in &fs {
                assert!((1..9).contains(&x) && (1..9).contains(&y), "food on the border");
                if coop {
                    assert_eq!(l, max_level);
                } else {
                    assert!(l >= 1 && (l < max_level || max_level == 1), "food level {l}, max_level {max_level}");
                }
                assert!(!pos.contains(&(x, y)));
                for &(x2, y2, _) in &fs {
                    if (x, y) != (x2, y2) {
                        let (dx, dy) = ((x - x2).abs(), (y - y2).abs());
                        assert!(dx > 1 || dy > 1, "foods in one 3×3 block");
                        assert!((dx != 0 || dy > 2) && (dy != 0 || dx > 2), "foods too close in a row/column");
                    }
                }
            }
            // Player i never lands on a cell still held by a player that has not respawned
            // yet (stale positions, its own included) or by an already respawned one.
            if let Some(p) = prev {
                for (i, q) in pos.iter().enumerate() {
                    assert!(!p[i..].contains(q), "respawn on a stale position");
                    assert!(!pos[..i].contains(q), "two players respawned on one cell");
                }
            }
            prev = Some(pos);
        }
        assert!(levels_seen[1] && levels_seen[2]);
    }
}

#[test]
fn config_validation() {
    for bad in [
        cfg(2, 1, 1, 0.0),
        cfg(5, 0, 1, 0.0),
        cfg(3, 10, 1, 0.0),
        cfg(5, 2, 0, 0.0),
        cfg(5, 2, 10, 0.0),
        cfg(8, 2, 2, -1.0),
        cfg(8, 2, 2, f64::NAN),
        LbfConfig { sight: 0, ..cfg(8, 2, 2, 0.0) },
        LbfConfig { max_episode_steps: 0, ..cfg(8, 2, 2, 0.0) },
    ] {
        let e = Lbf::new(&bad).unwrap_err();
        assert!(e.to_string().starts_with("invalid lbf configuration"), "{e}");
    }
    let big = LbfConfig { sight: 3, ..cfg(15, 4, 6, 0.1) };
    let e = Lbf::new(&big).unwrap();
    assert_eq!(e.dims().obs_dim, 3 * 49);
    assert_eq!(e.dims().n_actions, 6);
}

#[test]
fn set_state_rejects_bad_input_and_keeps_the_state() {
    let c = cfg(8, 2, 2, 0.0);
    let good = state(4, &[(1, 1, 1), (5, 5, 2)], &[(3, 3, 2), (6, 2, 1)]);
    let mut e = env_with(&c, &good);
    let before = e.state();
    let before_obs = obs(&e);
    let mut bad: Vec<Value> = vec![
        json!(5),
        state(0, &[(1, 1, 1)], &[(3, 3, 1)]),                       // wrong player count
        state(0, &[(1, 1, 1), (8, 1, 1)], &[(3, 3, 1)]),            // out of bounds
        state(0, &[(1, 1, 0), (2, 1, 1)], &[(3, 3, 1)]),            // level 0
        state(0, &[(1, 1, 1), (2, 1, 1)], &[(3, 3, 0)]),            // food level 0
        state(0, &[(1, 1, 1), (2, 1, 1)], &[(3, 3, 1), (3, 3, 2)]), // overlapping foods
        state(0, &[(1, 1, 1), (3, 3, 1)], &[(3, 3, 1)]),            // food under a player
    ];
    let mut wrong_size = good.clone();
    wrong_size["width"] = json!(9);
    bad.push(wrong_size);
    let mut no_step = good.clone();
    no_step.as_object_mut().unwrap().remove("step");
    bad.push(no_step);
    let mut low_spawned = good.clone();
    low_spawned["food_spawned"] = json!(2);
    bad.push(low_spawned);
    let mut neg = good.clone();
    neg["players"][0]["pos"] = json!([-1, 2]);
    bad.push(neg);
    let mut short_pos = good.clone();
    short_pos["foods"][0]["pos"] = json!([1]);
    bad.push(short_pos);
    for b in &bad {
        let err = e.set_state(b).unwrap_err();
        assert!(err.to_string().starts_with("invalid lbf state"), "{err}");
        assert_eq!(e.state(), before, "state changed by rejected input {b}");
        assert_eq!(obs(&e), before_obs);
    }
    // food_spawned may be omitted: the current value is kept.
    let mut no_spawned = state(5, &[(1, 2, 1), (5, 5, 2)], &[(3, 3, 2)]);
    no_spawned.as_object_mut().unwrap().remove("food_spawned");
    e.set_state(&no_spawned).unwrap();
    assert_eq!(e.state()["food_spawned"], 3);
    assert_eq!(e.step_count(), 5);
}

#[test]
fn state_round_trip_and_clone() {
    let c = cfg(12, 4, 4, 0.1);
    let mut e = Lbf::new(&c).unwrap();
    e.reset(&mut Rng::new(3));
    let s = e.state();
    let mut f = Lbf::new(&c).unwrap();
    f.set_state(&s).unwrap();
    assert_eq!(f.state(), s);
    assert_eq!(obs(&f), obs(&e));
    let g = e.clone();
    step(&mut e, &[EAST, EAST, EAST, EAST]);
    assert_eq!(g.state(), s, "a clone is independent");
}

#[test]
fn rendering_smoke() {
    let c = cfg(8, 2, 2, 0.0);
    let e = env_with(&c, &state(7, &[(1, 1, 1), (5, 5, 2)], &[(3, 3, 2)]));
    let f = e.render_rgb();
    assert_eq!((f.width, f.height), (8 * 40 + 1, 8 * 40 + 1));
    assert_eq!(f.data.len(), f.width * f.height * 3);
    assert_eq!(f.get(0, 5), Some([255, 255, 255]), "grid line");
    assert_eq!(f.get(5 + 40 * 6, 5 + 40 * 6), Some([0, 0, 0]), "background");
    assert_ne!(f.get(3 * 40 + 8, 3 * 40 + 20), Some([0, 0, 0]), "food drawn");
    assert_ne!(f.get(40 + 8, 40 + 20), Some([0, 0, 0]), "player drawn");
    let t = e.render_text();
    assert!(t.contains("step 7/50"), "{t}");
    assert!(t.contains("A1") && t.contains("B2") && t.contains("f2"), "{t}");
    assert_eq!(t.lines().count(), 1 + 8 + 2);
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 200, ..ProptestConfig::default() })]

    /// Random play from random resets never panics and keeps the invariants: players in bounds
    /// and never on food, foods never move or change, the food count never grows, rewards are
    /// within [-penalty, 1] and their positive part sums to at most 1 per episode.
    #[test]
    fn random_play_keeps_invariants(
        seed in any::<u64>(),
        size in 5usize..12,
        players in 1usize..6,
        food in 1usize..5,
        coop in any::<bool>(),
        pen in prop_oneof![Just(0.0), Just(0.1)],
        acts in proptest::collection::vec(0u32..6, 0..300),
    ) {
        let c = LbfConfig { size, players, max_food: food, sight: 2, force_coop: coop, penalty: pen, max_episode_steps: 50 };
        let mut e = Lbf::new(&c).unwrap();
        let mut rng = Rng::new(seed);
        e.reset(&mut rng);
        let mut food_before = foods(&e);
        let mut collected = 0.0;
        let d = e.dims();
        let mut o = vec![0f32; d.n_agents * d.obs_dim];
        for chunk in acts.chunks(players) {
            if chunk.len() < players { break; }
            let (r, st) = step(&mut e, chunk);
            let fs = foods(&e);
            prop_assert!(fs.len() <= food_before.len());
            for f in &fs { prop_assert!(food_before.contains(f), "food {f:?} appeared or moved"); }
            for p in positions(&e) {
                prop_assert!(p.0 >= 0 && p.1 >= 0 && (p.0 as usize) < size && (p.1 as usize) < size);
                prop_assert!(!fs.iter().any(|f| (f.0, f.1) == p));
            }
            for &x in &r {
                prop_assert!(x >= -pen && x <= 1.0, "reward {x}");
                if x > 0.0 { collected += x; }
            }
            prop_assert!(collected <= 1.0 + 1e-9);
            prop_assert_eq!(st.terminated, fs.is_empty());
            e.write_obs(&mut o);
            prop_assert!(o.iter().all(|v| v.is_finite() && *v >= 0.0));
            food_before = fs;
            if st.done() {
                e.reset(&mut rng);
                food_before = foods(&e);
                collected = 0.0;
            }
        }
    }
}
