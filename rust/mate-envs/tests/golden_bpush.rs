//! Golden replay of every `bpush-*.json` fixture (schema: `tests/golden/README.md`, "BPUSH"): chained
//! replay from each episode's initial state and per-step replay from each recorded pre-step state,
//! with the recorded `move_order` forced through a [`ScriptedChance`]. Observations, float32
//! rewards (compared as f64 bits), dones, `truncated` and the full state must match exactly.

mod common;

use common::{actions, bools, compare_obs, f64s, files_with_prefix, json_matches, load, obs_of};
use mate_envs::bpush::{Bpush, BpushConfig};
use mate_envs::{Env, ScriptedChance};
use serde_json::Value;

/// The configuration a fixture was recorded with, from its `static` block and
/// `reference.constructor_kwargs`.
fn config_of(file: &Value) -> BpushConfig {
    let st = &file["static"];
    let kw = &file["reference"]["constructor_kwargs"];
    let pick = |key: &str| if st.get(key).is_some() { &st[key] } else { &kw[key] };
    let width = pick("width").as_u64().expect("width") as usize;
    let height = pick("height").as_u64().expect("height") as usize;
    assert_eq!(width, height, "BPUSH fixtures are square");
    BpushConfig {
        size: width,
        n_agents: file["n_agents"].as_u64().expect("n_agents") as usize,
        sensor_range: pick("sensor_range").as_u64().expect("sensor_range") as usize,
        // The reference stores these as Python floats and uses them as float32.
        penalty: pick("penalty").as_f64().unwrap_or(0.0) as f32,
        incentive: pick("incentive").as_f64().unwrap_or(0.1) as f32,
        push_direction: kw.get("push_direction").and_then(Value::as_u64).map(|d| d as u8),
        max_steps: file["episode_limit"].as_u64().expect("episode_limit") as u32,
    }
}

fn check_obs(env: &Bpush, recorded: &Value) -> Result<(), String> {
    let d = env.dims();
    let mut buf = vec![0f32; d.n_agents * d.obs_dim];
    env.write_obs(&mut buf);
    let rec = obs_of(recorded);
    if rec.len() != d.n_agents {
        return Err(format!("{} obs recorded, {} agents", rec.len(), d.n_agents));
    }
    for (i, (o, r)) in buf.chunks(d.obs_dim).zip(&rec).enumerate() {
        compare_obs(o, r).map_err(|e| format!("agent {i}: {e}"))?;
    }
    Ok(())
}

/// Apply one recorded step (forcing its move order) and compare everything it records.
fn check_step(env: &mut Bpush, rec: &Value) -> Result<(), String> {
    let acts = actions(&rec["actions"]);
    let mut chance = match rec.get("move_order") {
        Some(Value::Array(order)) => {
            ScriptedChance::new([], [order.iter().map(|v| v.as_u64().expect("move_order entry") as usize).collect()])
        }
        _ => ScriptedChance::default(),
    };
    let mut rewards = vec![0f64; acts.len()];
    let status = env.step(&acts, &mut chance, &mut rewards);
    if let Some(e) = chance.error {
        return Err(format!("step chance: {e}"));
    }
    if !chance.orders.is_empty() || !chance.picks.is_empty() {
        return Err(format!("the recorded move order was not used: we pushed, the record says push = {}", rec["push"]));
    }
    check_obs(env, &rec["obs"]).map_err(|e| format!("obs: {e}"))?;
    let rec_rewards = f64s(&rec["rewards"]);
    for (i, (a, b)) in rewards.iter().zip(&rec_rewards).enumerate() {
        if a.to_bits() != b.to_bits() {
            return Err(format!("reward of agent {i}: ours {a:?}, recorded {b:?}"));
        }
    }
    let dones = bools(&rec["dones"]);
    if dones.iter().any(|&d| d != status.done()) {
        return Err(format!("dones: ours {status:?}, recorded {dones:?}"));
    }
    if let Some(t) = rec.get("truncated").and_then(Value::as_bool) {
        if t != status.truncated {
            return Err(format!("truncated: ours {}, recorded {t}", status.truncated));
        }
    }
    json_matches(&env.state(), &rec["state"], "state")
}

#[test]
fn bpush_golden_replays_match() {
    let (mut n_files, mut n_episodes, mut n_steps, mut n_order_matters) = (0, 0, 0, 0);
    let mut failures: Vec<String> = Vec::new();
    for name in files_with_prefix("bpush-") {
        let file = load(&name);
        assert_eq!(file["env"], "bpush", "{name}: not a BPUSH file");
        let cfg = config_of(&file);
        let mut env = Bpush::new(&cfg).unwrap_or_else(|e| panic!("{name}: {e}"));
        let dims = env.dims();
        assert_eq!(dims.obs_dim as u64, file["obs_dim"].as_u64().unwrap(), "{name}: obs_dim");
        assert_eq!(dims.n_actions as u64, file["n_actions"].as_u64().unwrap(), "{name}: n_actions");
        n_files += 1;
        for ep in file["episodes"].as_array().expect("episodes") {
            let id = &ep["id"];
            n_episodes += 1;
            let initial = &ep["initial"]["state"];
            let steps = ep["steps"].as_array().expect("steps");

            env.set_state(initial).unwrap_or_else(|e| panic!("{name} episode {id}: set_state(initial): {e}"));
            if let Err(e) = json_matches(&env.state(), initial, "state") {
                failures.push(format!("{name} episode {id} initial state round trip: {e}"));
            }
            if let Err(e) = check_obs(&env, &ep["initial"]["obs"]) {
                failures.push(format!("{name} episode {id} initial obs: {e}"));
            }
            for rec in steps {
                n_steps += 1;
                n_order_matters += rec.get("order_matters").and_then(Value::as_bool).unwrap_or(false) as usize;
                if let Err(e) = check_step(&mut env, rec) {
                    failures.push(format!("{name} episode {id} step {} (chained): {e}", rec["t"]));
                    break;
                }
            }

            // Per-step replay: the initial state supplies the static parts (push direction),
            // then the recorded pre-step state is loaded on top.
            for (k, rec) in steps.iter().enumerate() {
                let mut fresh = Bpush::new(&cfg).unwrap();
                fresh.set_state(initial).unwrap();
                if k > 0 {
                    if let Err(e) = fresh.set_state(&steps[k - 1]["state"]) {
                        failures.push(format!("{name} episode {id} step {}: set_state(pre-step): {e}", rec["t"]));
                        continue;
                    }
                    if let Err(e) = check_obs(&fresh, &steps[k - 1]["obs"]) {
                        failures.push(format!("{name} episode {id} step {}: obs of loaded pre-step state: {e}", rec["t"]));
                    }
                }
                if let Err(e) = check_step(&mut fresh, rec) {
                    failures.push(format!("{name} episode {id} step {} (per-step): {e}", rec["t"]));
                }
            }
        }
    }
    println!(
        "BPUSH golden: {n_files} files, {n_episodes} episodes, {n_steps} steps ({n_order_matters} order-sensitive), {} mismatches",
        failures.len()
    );
    assert!(failures.is_empty(), "{} mismatches:\n{}", failures.len(), failures.iter().take(20).cloned().collect::<Vec<_>>().join("\n"));
}
