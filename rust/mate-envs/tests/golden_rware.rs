//! Golden-trajectory replay for RWARE (`tests/golden/rware-*.json.gz`, schema in its README, "RWARE").
//!
//! Every file matching `rware-*` is replayed twice: chained (load the initial state, then step
//! through all recorded actions, forcing the recorded new requests) and per step (load
//! `steps[t-1].state`, take one step, compare with `steps[t]`). Observations are compared bit for
//! bit (our 131 values against the recorded 132, whose last value must be the constant 0),
//! rewards bit for bit as f64, dones as `terminated || truncated`, and the state structurally.

mod common;

use mate_envs::rware::{Rware, RwareConfig, RwareLayout};
use mate_envs::{Env, ScriptedChance};
use serde_json::Value;

fn build(file: &Value) -> Rware {
    let layout =
        file["static"]["layout"].as_array().expect("static.layout").iter().map(|r| r.as_str().unwrap()).collect::<Vec<_>>().join("\n");
    let cfg = RwareConfig {
        layout: RwareLayout::Text(layout),
        n_agents: file["n_agents"].as_u64().unwrap() as usize,
        sensor_range: 2,
        request_queue_size: None,
        max_steps: 500,
    };
    Rware::new(&cfg).expect("golden config builds")
}

fn check_obs(env: &Rware, recorded: &Value) -> Result<(), String> {
    let d = env.dims();
    let mut buf = vec![0f32; d.n_agents * d.obs_dim];
    env.write_obs(&mut buf);
    let rec = common::obs_of(recorded);
    if rec.len() != d.n_agents {
        return Err(format!("recorded obs for {} agents, env has {}", rec.len(), d.n_agents));
    }
    for (i, r) in rec.iter().enumerate() {
        common::compare_obs(&buf[i * d.obs_dim..(i + 1) * d.obs_dim], r).map_err(|e| format!("agent {i}: {e}"))?;
    }
    Ok(())
}

/// Apply one recorded step to `env` and compare everything.
fn check_step(env: &mut Rware, rec: &Value) -> Result<(), String> {
    let actions = common::actions(&rec["actions"]);
    let picks: Vec<u32> = rec["deliveries"].as_array().unwrap().iter().map(|d| d["new_request"].as_u64().unwrap() as u32).collect();
    let mut chance = ScriptedChance::new(picks, []);
    let mut rewards = vec![0f64; actions.len()];
    let status = env.step(&actions, &mut chance, &mut rewards);
    if let Some(e) = chance.error {
        return Err(format!("new-request script: {e}"));
    }
    if !chance.picks.is_empty() {
        return Err(format!("{} recorded deliveries did not happen", chance.picks.len()));
    }
    let eff = common::actions(&rec["effective_actions"]);
    if env.effective_actions() != eff.as_slice() {
        return Err(format!("effective actions: ours {:?}, recorded {eff:?}", env.effective_actions()));
    }
    let want_r = common::f64s(&rec["rewards"]);
    if rewards.iter().map(|r| r.to_bits()).ne(want_r.iter().map(|r| r.to_bits())) {
        return Err(format!("rewards: ours {rewards:?}, recorded {want_r:?}"));
    }
    for (i, d) in common::bools(&rec["dones"]).into_iter().enumerate() {
        if d != status.done() {
            return Err(format!("dones[{i}]: ours {}, recorded {d}", status.done()));
        }
    }
    if status.terminated {
        return Err("RWARE never terminates; only truncation at the time limit".into());
    }
    common::json_matches(&env.state(), &rec["state"], "state")?;
    check_obs(env, &rec["obs"])
}

#[test]
fn golden_rware_chained_and_per_step_replay() {
    let mut total_steps = 0usize;
    let mut episodes = 0usize;
    let mut failures = Vec::new();
    let files = common::files_with_prefix("rware-");
    for name in &files {
        let file = common::load(name);
        let template = build(&file);
        for ep in file["episodes"].as_array().unwrap() {
            let id = ep["id"].as_u64().unwrap();
            let steps = ep["steps"].as_array().unwrap();

            // Chained replay from the initial state.
            let mut env = template.clone();
            let chained = (|| -> Result<(), String> {
                env.set_state(&ep["initial"]["state"]).map_err(|e| format!("initial set_state: {e}"))?;
                common::json_matches(&env.state(), &ep["initial"]["state"], "initial.state").map_err(|e| format!("initial: {e}"))?;
                check_obs(&env, &ep["initial"]["obs"]).map_err(|e| format!("initial obs: {e}"))?;
                for rec in steps {
                    check_step(&mut env, rec).map_err(|e| format!("step t={}: {e}", rec["t"]))?;
                }
                Ok(())
            })();
            if let Err(e) = chained {
                failures.push(format!("{name} episode {id} (chained): {e}"));
            }

            // Per-step replay from the recorded pre-step state.
            for (k, rec) in steps.iter().enumerate() {
                let mut env = template.clone();
                let pre = if k == 0 { &ep["initial"]["state"] } else { &steps[k - 1]["state"] };
                let r = env.set_state(pre).map_err(|e| format!("set_state: {e}")).and_then(|_| check_step(&mut env, rec));
                if let Err(e) = r {
                    failures.push(format!("{name} episode {id} (per-step) t={}: {e}", rec["t"]));
                    break;
                }
            }
            total_steps += steps.len();
            episodes += 1;
        }
    }
    assert!(failures.is_empty(), "{} golden mismatches; first: {}", failures.len(), failures[0]);
    eprintln!("replayed {} rware golden files, {episodes} episodes, {total_steps} steps (chained and per step), 0 mismatches", files.len());
}
