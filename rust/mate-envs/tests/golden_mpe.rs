//! Golden replay of MPE cooperative navigation against the paper-era reference
//! (`tests/golden/mpe-*.json.gz`, schema in its README, "MPE").
//!
//! For every file and episode: load `initial.state`, compare the observations bit for bit, then
//! step through the recorded actions comparing observations (f32 bits), rewards (f64 bits),
//! dones, truncation, collision counts and the full state. Every step is also replayed on its own
//! from the previous step's recorded state. All mismatches are collected and reported with
//! file, episode and step.

mod common;

use common::*;
use mate_envs::mpe::{self, Mpe, MpeConfig};
use mate_envs::{Env, Rng};
use serde_json::Value;

/// The configuration a golden file describes; panics if the file's physics differ from ours.
fn config_of(file: &str, g: &Value) -> MpeConfig {
    let st = &g["static"];
    let num = |k: &str| st[k].as_f64().unwrap_or_else(|| panic!("{file}: static.{k} missing"));
    for (k, ours) in [
        ("dt", mpe::DT),
        ("damping", mpe::DAMPING),
        ("contact_force", mpe::CONTACT_FORCE),
        ("contact_margin", mpe::CONTACT_MARGIN),
        ("agent_size", mpe::AGENT_SIZE),
        ("landmark_size", mpe::LANDMARK_SIZE),
        ("agent_mass", mpe::AGENT_MASS),
        ("sensitivity", mpe::SENSITIVITY),
    ] {
        assert_eq!(num(k).to_bits(), ours.to_bits(), "{file}: static.{k} = {} but the port uses {ours}", num(k));
    }
    let kw = &g["reference"]["constructor_kwargs"];
    let range = |k: &str| -> [f64; 2] {
        let r = kw[k].as_array().unwrap_or_else(|| panic!("{file}: constructor_kwargs.{k} missing"));
        [r[0].as_f64().unwrap(), r[1].as_f64().unwrap()]
    };
    let (xr, yr) = (range("landmark_x_range"), range("landmark_y_range"));
    assert!(xr == yr && xr[0] == -xr[1], "{file}: only symmetric square landmark ranges are supported, got {xr:?} {yr:?}");
    let cfg = MpeConfig {
        n_agents: g["n_agents"].as_u64().expect("n_agents") as usize,
        collision_pen: num("collision_pen"),
        local_ratio: num("local_ratio"),
        landmark_range: xr[1],
        max_steps: g["episode_limit"].as_u64().expect("episode_limit") as u32,
    };
    let env = Mpe::new(&cfg).unwrap_or_else(|e| panic!("{file}: {e}"));
    let d = env.dims();
    assert_eq!(d.obs_dim as u64, g["obs_dim"].as_u64().unwrap(), "{file}: obs_dim");
    assert_eq!(d.n_actions as u64, g["n_actions"].as_u64().unwrap(), "{file}: n_actions");
    cfg
}

/// Compare the env's observations with a recorded per-agent list.
fn check_obs(env: &Mpe, recorded: &Value, buf: &mut [f32]) -> Result<(), String> {
    env.write_obs(buf);
    let d = env.dims().obs_dim;
    let rec = obs_of(recorded);
    if rec.len() != env.dims().n_agents {
        return Err(format!("recorded obs for {} agents", rec.len()));
    }
    for (i, r) in rec.iter().enumerate() {
        compare_obs(&buf[i * d..(i + 1) * d], r).map_err(|e| format!("agent {i} {e}"))?;
    }
    Ok(())
}

/// Apply `step`'s actions to `env` and compare everything the record holds.
fn check_step(env: &mut Mpe, step: &Value, buf: &mut [f32]) -> Result<(), String> {
    let n = env.dims().n_agents;
    let acts = actions(&step["actions"]);
    let mut rewards = vec![0.0f64; n];
    let status = env.step(&acts, &mut Rng::new(0), &mut rewards);
    let mut errs = Vec::new();
    if let Err(e) = check_obs(env, &step["obs"], buf) {
        errs.push(format!("obs: {e}"));
    }
    let rec_r = f64s(&step["rewards"]);
    for (i, (a, b)) in rewards.iter().zip(&rec_r).enumerate() {
        if a.to_bits() != b.to_bits() {
            errs.push(format!("reward[{i}]: ours {a:?}, recorded {b:?}"));
        }
    }
    let dones = bools(&step["dones"]);
    if dones.iter().any(|&d| d != status.done()) {
        errs.push(format!("dones: ours {}, recorded {dones:?}", status.done()));
    }
    let trunc = step["truncated"].as_bool().unwrap_or(false);
    if trunc != status.truncated || status.terminated {
        errs.push(format!("status: ours {status:?}, recorded truncated {trunc}"));
    }
    if let Some(c) = step.get("collisions").and_then(Value::as_array) {
        for (i, c) in c.iter().enumerate() {
            if c.as_u64() != Some(env.collision_count(i) as u64) {
                errs.push(format!("collisions[{i}]: ours {}, recorded {c}", env.collision_count(i)));
            }
        }
    }
    if let Err(e) = json_matches(&env.state(), &step["state"], "state") {
        errs.push(e);
    }
    if errs.is_empty() {
        Ok(())
    } else {
        Err(errs.join("; "))
    }
}

#[test]
fn golden_mpe_replay() {
    let mut failures = Vec::new();
    let (mut chained, mut single) = (0usize, 0usize);
    for file in files_with_prefix("mpe-") {
        let g = load(&file);
        assert_eq!(g["env"], "mpe", "{file}: not an MPE file");
        let cfg = config_of(&file, &g);
        let mut env = Mpe::new(&cfg).unwrap();
        let mut buf = vec![0.0f32; env.dims().n_agents * env.dims().obs_dim];
        for ep in g["episodes"].as_array().expect("episodes") {
            let id = &ep["id"];
            // Chained replay from the initial state.
            if let Err(e) = env.set_state(&ep["initial"]["state"]) {
                failures.push(format!("{file} episode {id}: set_state(initial): {e}"));
                continue;
            }
            if let Err(e) = json_matches(&env.state(), &ep["initial"]["state"], "state") {
                failures.push(format!("{file} episode {id} initial: {e}"));
            }
            if let Err(e) = check_obs(&env, &ep["initial"]["obs"], &mut buf) {
                failures.push(format!("{file} episode {id} initial obs: {e}"));
            }
            let steps = ep["steps"].as_array().expect("steps");
            for st in steps {
                chained += 1;
                if let Err(e) = check_step(&mut env, st, &mut buf) {
                    failures.push(format!("{file} episode {id} step {} (chained): {e}", st["t"]));
                }
            }
            // Per-step replay from the previous recorded state.
            for (k, st) in steps.iter().enumerate() {
                let prev = if k == 0 { &ep["initial"]["state"] } else { &steps[k - 1]["state"] };
                let mut fresh = Mpe::new(&cfg).unwrap();
                if let Err(e) = fresh.set_state(prev) {
                    failures.push(format!("{file} episode {id} step {}: set_state(previous): {e}", st["t"]));
                    continue;
                }
                single += 1;
                if let Err(e) = check_step(&mut fresh, st, &mut buf) {
                    failures.push(format!("{file} episode {id} step {} (single): {e}", st["t"]));
                }
            }
        }
    }
    println!("MPE golden: {chained} chained and {single} single steps replayed, {} mismatches", failures.len());
    assert!(chained > 0, "no MPE golden steps found");
    assert!(failures.is_empty(), "{} MPE golden mismatches:\n{}", failures.len(), failures.join("\n"));
}
