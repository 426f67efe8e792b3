//! Golden replay of every `lbf-*.json` fixture (schema: `tests/golden/README.md`, "LBF"): chained
//! replay from each episode's initial state, and per-step replay from each recorded pre-step
//! state. Observations, rewards (as f64 bits), dones, effective actions and the full state must
//! match exactly.

mod common;

use common::{actions, bools, compare_obs, f64s, files_with_prefix, json_matches, load, obs_of};
use mate_envs::lbf::{Lbf, LbfConfig};
use mate_envs::{Env, ScriptedChance};
use serde_json::Value;

/// The configuration a fixture was recorded with, from its `static` block (falling back to
/// `reference.constructor_kwargs`).
fn config_of(file: &Value) -> LbfConfig {
    let st = &file["static"];
    let kw = &file["reference"]["constructor_kwargs"];
    let pick = |key: &str| if st.get(key).is_some() { &st[key] } else { &kw[key] };
    let width = st["width"].as_u64().expect("static.width") as usize;
    let height = st["height"].as_u64().expect("static.height") as usize;
    assert_eq!(width, height, "LBF fixtures are square");
    assert!(st.get("normalize_reward").and_then(Value::as_bool).unwrap_or(true), "only normalised rewards exist");
    LbfConfig {
        size: width,
        players: file["n_agents"].as_u64().expect("n_agents") as usize,
        max_food: pick("max_food").as_u64().expect("max_food") as usize,
        sight: pick("sight").as_u64().expect("sight") as usize,
        force_coop: pick("force_coop").as_bool().expect("force_coop"),
        penalty: pick("penalty").as_f64().unwrap_or(0.0),
        max_episode_steps: pick("max_episode_steps").as_u64().expect("max_episode_steps") as u32,
    }
}

fn obs_of_env(env: &Lbf) -> Vec<Vec<f32>> {
    let d = env.dims();
    let mut buf = vec![0f32; d.n_agents * d.obs_dim];
    env.write_obs(&mut buf);
    buf.chunks(d.obs_dim).map(|c| c.to_vec()).collect()
}

fn check_obs(env: &Lbf, recorded: &Value) -> Result<(), String> {
    let ours = obs_of_env(env);
    let rec = obs_of(recorded);
    if rec.len() != ours.len() {
        return Err(format!("{} obs recorded, {} agents", rec.len(), ours.len()));
    }
    for (i, (o, r)) in ours.iter().zip(&rec).enumerate() {
        compare_obs(o, r).map_err(|e| format!("agent {i}: {e}"))?;
    }
    Ok(())
}

/// Apply one recorded step to `env` and compare everything it records.
fn check_step(env: &mut Lbf, rec: &Value) -> Result<(), String> {
    let acts = actions(&rec["actions"]);
    if let Some(eff) = rec.get("effective_actions") {
        let ours = env.effective_actions(&acts);
        if ours != actions(eff) {
            return Err(format!("effective actions: ours {ours:?}, recorded {eff}"));
        }
    }
    let mut rewards = vec![0f64; acts.len()];
    let mut chance = ScriptedChance::default();
    let status = env.step(&acts, &mut chance, &mut rewards);
    if let Some(e) = chance.error {
        return Err(format!("step chance: {e}"));
    }
    check_obs(env, &rec["obs"]).map_err(|e| format!("obs: {e}"))?;
    let rec_rewards = f64s(&rec["rewards"]);
    for (i, (a, b)) in rewards.iter().zip(&rec_rewards).enumerate() {
        if a.to_bits() != b.to_bits() {
            return Err(format!("reward of agent {i}: ours {a:?}, recorded {b:?} (all: ours {rewards:?}, recorded {rec_rewards:?})"));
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
fn lbf_golden_replays_match() {
    let (mut n_files, mut n_episodes, mut n_steps) = (0, 0, 0);
    let mut failures: Vec<String> = Vec::new();
    for name in files_with_prefix("lbf-") {
        let file = load(&name);
        assert_eq!(file["env"], "lbf", "{name}: not an LBF file");
        let cfg = config_of(&file);
        let mut env = Lbf::new(&cfg).unwrap_or_else(|e| panic!("{name}: {e}"));
        let dims = env.dims();
        assert_eq!(dims.obs_dim as u64, file["obs_dim"].as_u64().unwrap(), "{name}: obs_dim");
        assert_eq!(dims.n_actions as u64, file["n_actions"].as_u64().unwrap(), "{name}: n_actions");
        n_files += 1;
        for ep in file["episodes"].as_array().expect("episodes") {
            let id = &ep["id"];
            n_episodes += 1;
            let initial = &ep["initial"]["state"];
            let steps = ep["steps"].as_array().expect("steps");

            // Chained replay.
            env.set_state(initial).unwrap_or_else(|e| panic!("{name} episode {id}: set_state(initial): {e}"));
            if let Err(e) = json_matches(&env.state(), initial, "state") {
                failures.push(format!("{name} episode {id} initial state round trip: {e}"));
            }
            if let Err(e) = check_obs(&env, &ep["initial"]["obs"]) {
                failures.push(format!("{name} episode {id} initial obs: {e}"));
            }
            for rec in steps {
                n_steps += 1;
                if let Err(e) = check_step(&mut env, rec) {
                    failures.push(format!("{name} episode {id} step {} (chained): {e}", rec["t"]));
                    break;
                }
            }

            // Per-step replay from the recorded pre-step state (food_spawned comes from the
            // initial state, which the env keeps when a step state omits it).
            for (k, rec) in steps.iter().enumerate() {
                let mut fresh = Lbf::new(&cfg).unwrap();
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
    println!("LBF golden: {n_files} files, {n_episodes} episodes, {n_steps} steps, {} mismatches", failures.len());
    assert!(failures.is_empty(), "{} mismatches:\n{}", failures.len(), failures.iter().take(20).cloned().collect::<Vec<_>>().join("\n"));
}
