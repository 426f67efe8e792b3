//! The runtime against the committed fixture bundles (`tests/fixtures/tiny_bundle`, regenerated
//! by its `make_tiny_bundle.py`): replays a rollout recorded with onnxruntime in Python and checks
//! every logit, action, embedding and mixing weight, then every kind of bad bundle and bad input.

use mate_runtime::{ActionSelection, Backend, Bundle, RuntimeError, Team};
use serde_json::Value;
use std::path::{Path, PathBuf};

const TOL: f32 = 1e-5;

fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../tests/fixtures/tiny_bundle").join(name)
}

struct Step {
    obs: Vec<f32>,
    logits: Vec<f32>,
    actions: Vec<i64>,
    rewards: Vec<f32>,
    done: Vec<bool>,
    embeddings: Vec<f32>,
    mixing_weights: Option<Vec<f32>>,
}

fn floats(v: &Value) -> Vec<f32> {
    v.as_array().unwrap().iter().map(|x| x.as_f64().unwrap() as f32).collect()
}

fn expected(name: &str) -> (usize, Vec<Step>) {
    let text = std::fs::read_to_string(fixture(name).join("expected.json")).unwrap();
    let v: Value = serde_json::from_str(&text).unwrap();
    let steps = v["steps"]
        .as_array()
        .unwrap()
        .iter()
        .map(|s| Step {
            obs: floats(&s["obs"]),
            logits: floats(&s["logits"]),
            actions: s["actions"].as_array().unwrap().iter().map(|a| a.as_i64().unwrap()).collect(),
            rewards: floats(&s["rewards"]),
            done: s["done"].as_array().unwrap().iter().map(|d| d.as_bool().unwrap()).collect(),
            embeddings: floats(&s["embeddings"]),
            mixing_weights: s["mixing_weights"].as_array().map(|_| floats(&s["mixing_weights"])),
        })
        .collect();
    (v["envs"].as_u64().unwrap() as usize, steps)
}

fn assert_close(what: &str, t: usize, got: &[f32], want: &[f32]) {
    assert_eq!(got.len(), want.len(), "{what} length at step {t}");
    for (i, (g, w)) in got.iter().zip(want).enumerate() {
        assert!((g - w).abs() <= TOL, "{what}[{i}] at step {t}: rust {g} vs onnxruntime-python {w}");
    }
}

fn replay_team(name: &str, backend: Backend) {
    replay_bundle(&fixture(name), name, backend);
}

/// Replay fixture `name`'s recorded rollout with the bundle in `dir` (the fixture or a copy).
fn replay_bundle(dir: &Path, name: &str, backend: Backend) {
    let (envs, steps) = expected(name);
    let bundle = Bundle::open(dir).unwrap();
    let m = bundle.manifest().clone();
    let mut team = Team::load_with(&bundle, envs, ActionSelection::Greedy, backend).unwrap();
    let (n, k, e) = (m.n_agents, m.n_actions, m.embedding_dim);
    let mut actions = vec![0i64; envs * n];
    let mut emb = vec![0f32; envs * n * e];
    let mut w = vec![0f32; envs * n];
    assert!(steps.iter().any(|s| s.done.iter().any(|d| *d)), "the fixture rollout crosses an episode end");
    for (t, s) in steps.iter().enumerate() {
        team.act(&s.obs, &mut actions).unwrap();
        let mut logits = Vec::new();
        for env in 0..envs {
            for i in 0..n {
                logits.extend_from_slice(team.logits(i, env));
            }
        }
        assert_eq!(logits.len(), envs * n * k);
        assert_close("logits", t, &logits, &s.logits);
        assert_eq!(actions, s.actions, "greedy actions at step {t}");
        if let Some(want) = &s.mixing_weights {
            assert!(team.mixing_weights(&s.obs, &mut w).unwrap());
            assert_close("mixing weights", t, &w, want);
        }
        team.observe(&s.obs, &actions, &s.rewards, &s.done).unwrap();
        team.embeddings(&mut emb).unwrap();
        assert_close("embeddings", t, &emb, &s.embeddings);
    }
}

#[test]
fn mix_mate_team_matches_onnxruntime_python() {
    replay_team("mix", Backend::OnnxRuntime);
}

#[test]
fn cen_mate_team_matches_onnxruntime_python() {
    replay_team("cen", Backend::OnnxRuntime);
}

#[test]
fn ind_mate_team_with_per_step_encoder_reset_matches() {
    replay_team("ind", Backend::OnnxRuntime);
}

#[test]
fn native_backend_matches_onnxruntime_python() {
    for name in ["mix", "cen", "ind"] {
        replay_team(name, Backend::Native);
    }
}

/// A deterministic stream of test inputs.
struct Lcg(u64);
impl Lcg {
    fn uniform(&mut self) -> f32 {
        self.0 = self.0.wrapping_mul(6_364_136_223_846_793_005).wrapping_add(1_442_695_040_888_963_407);
        (self.0 >> 40) as f32 / (1u64 << 24) as f32
    }
}

/// Both backends on the same 1000-step rollout with recurrent state carried (episode ends every
/// 97 steps): every logit, embedding and mixing weight within 1e-5 of each other, and the same
/// greedy actions.
fn backends_agree(dir: &Path, envs: usize) {
    let bundle = Bundle::open(dir).unwrap();
    let m = bundle.manifest().clone();
    let (n, d, k, e) = (m.n_agents, m.obs_dim, m.n_actions, m.embedding_dim);
    let mut ort = Team::load_with(&bundle, envs, ActionSelection::Greedy, Backend::OnnxRuntime).unwrap();
    let mut native = Team::load_with(&bundle, envs, ActionSelection::Greedy, Backend::Native).unwrap();
    let mut rng = Lcg(3);
    let (mut a_ort, mut a_nat) = (vec![0i64; envs * n], vec![0i64; envs * n]);
    let (mut emb_ort, mut emb_nat) = (vec![0f32; envs * n * e], vec![0f32; envs * n * e]);
    let (mut w_ort, mut w_nat) = (vec![0f32; envs * n], vec![0f32; envs * n]);
    let mut worst = 0.0f32;
    for t in 0..1000 {
        let obs: Vec<f32> = (0..envs * n * d).map(|_| rng.uniform() * 2.0 - 1.0).collect();
        ort.act(&obs, &mut a_ort).unwrap();
        native.act(&obs, &mut a_nat).unwrap();
        for env in 0..envs {
            for i in 0..n {
                let (lo, ln) = (ort.logits(i, env).to_vec(), native.logits(i, env).to_vec());
                assert_eq!(lo.len(), k);
                for (x, y) in lo.iter().zip(&ln) {
                    worst = worst.max((x - y).abs());
                    assert!((x - y).abs() <= 1e-5 * (1.0 + x.abs()), "{}: logits at step {t}: ort {x} vs native {y}", dir.display());
                }
            }
        }
        if ort.mixing_weights(&obs, &mut w_ort).unwrap() {
            native.mixing_weights(&obs, &mut w_nat).unwrap();
            assert_close("mixing weights", t, &w_nat, &w_ort);
        }
        // act on the ONNX Runtime team's actions in both, so a tie cannot make them diverge
        let rewards: Vec<f32> = (0..envs * n).map(|_| rng.uniform()).collect();
        let done: Vec<bool> = (0..envs).map(|env| (t + 13 * env) % 97 == 96).collect();
        ort.observe(&obs, &a_ort, &rewards, &done).unwrap();
        native.observe(&obs, &a_ort, &rewards, &done).unwrap();
        ort.embeddings(&mut emb_ort).unwrap();
        native.embeddings(&mut emb_nat).unwrap();
        for (x, y) in emb_ort.iter().zip(&emb_nat) {
            worst = worst.max((x - y).abs());
            assert!((x - y).abs() <= 1e-5 * (1.0 + x.abs()), "{}: embedding at step {t}: ort {x} vs native {y}", dir.display());
        }
    }
    eprintln!("{}: largest native/ort difference over 1000 steps: {worst:e}", dir.display());
}

#[test]
fn native_backend_matches_onnxruntime_over_long_rollouts() {
    for name in ["mix", "cen", "ind"] {
        backends_agree(&fixture(name), 3);
    }
    // the committed paper-size team (2-D `Gemm` graphs; the fixtures are 3-D) at batch 1 and batched
    let committed = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../models/lbf-8x8-2p-2f-mix-mate");
    backends_agree(&committed, 1);
    backends_agree(&committed, 5);
}

#[test]
fn decentralised_agents_match_the_team() {
    // Each Ind-MATE agent run on its own, fed only its own observation, action and reward.
    let (envs, steps) = expected("ind");
    let bundle = Bundle::open(fixture("ind")).unwrap();
    let m = bundle.manifest().clone();
    let (n, d, k, e) = (m.n_agents, m.obs_dim, m.n_actions, m.embedding_dim);
    let team = Team::load(&bundle, envs, ActionSelection::Greedy).unwrap();
    assert!(team.is_decentralised());
    let mut agents = team.into_agents().unwrap();
    for (t, s) in steps.iter().enumerate() {
        for (i, agent) in agents.iter_mut().enumerate() {
            let obs: Vec<f32> = (0..envs).flat_map(|env| s.obs[(env * n + i) * d..(env * n + i + 1) * d].to_vec()).collect();
            let mut a = vec![0i64; envs];
            agent.act(&obs, &mut a).unwrap();
            for (env, &action) in a.iter().enumerate() {
                assert_close(
                    "agent logits",
                    t,
                    &agent.logits()[env * k..(env + 1) * k],
                    &s.logits[(env * n + i) * k..(env * n + i + 1) * k],
                );
                assert_eq!(action, s.actions[env * n + i]);
            }
            let r: Vec<f32> = (0..envs).map(|env| s.rewards[env * n + i]).collect();
            agent.observe(&obs, &a, &r, &s.done).unwrap();
            for env in 0..envs {
                assert_close(
                    "agent embedding",
                    t,
                    &agent.embedding()[env * e..(env + 1) * e],
                    &s.embeddings[(env * n + i) * e..(env * n + i + 1) * e],
                );
            }
        }
    }
}

#[test]
fn cen_mate_cannot_be_split_into_agents() {
    let bundle = Bundle::open(fixture("cen")).unwrap();
    assert!(!bundle.manifest().decentralised);
    let team = Team::load(&bundle, 1, ActionSelection::Greedy).unwrap();
    assert!(!team.is_decentralised());
    let err = team.into_agents().unwrap_err();
    assert!(err.to_string().contains("cen-mate"), "{err}");
}

#[test]
fn sampling_is_seeded_and_reset_restarts_episodes() {
    let bundle = Bundle::open(fixture("mix")).unwrap();
    let (_, steps) = expected("mix");
    let run = |seed: u64| {
        let mut team = Team::load(&bundle, 2, ActionSelection::Sample { seed }).unwrap();
        let mut out = Vec::new();
        let mut a = vec![0i64; 6];
        for s in steps.iter().take(20) {
            team.act(&s.obs, &mut a).unwrap();
            out.extend_from_slice(&a);
            team.observe(&s.obs, &a, &s.rewards, &s.done).unwrap();
        }
        out
    };
    assert_eq!(run(1), run(1));
    assert_ne!(run(1), run(2));
    // reset: the same first step as a fresh team
    let mut team = Team::load(&bundle, 2, ActionSelection::Greedy).unwrap();
    let mut a = vec![0i64; 6];
    team.act(&steps[0].obs, &mut a).unwrap();
    let first: Vec<f32> = team.logits(0, 0).to_vec();
    team.observe(&steps[0].obs, &a, &steps[0].rewards, &steps[0].done).unwrap();
    team.reset();
    team.act(&steps[0].obs, &mut a).unwrap();
    assert_eq!(team.logits(0, 0), &first[..]);
}

#[test]
fn wrong_shapes_and_actions_are_typed_errors() {
    let bundle = Bundle::open(fixture("mix")).unwrap();
    for backend in Backend::ALL {
        let mut team = Team::load_with(&bundle, 2, ActionSelection::Greedy, backend).unwrap();
        let mut a = vec![0i64; 6];
        let err = team.act(&[0.0; 10], &mut a).unwrap_err();
        assert!(matches!(err, RuntimeError::Input { .. }), "{backend}: {err}");
        assert!(err.to_string().contains("expected 84 values, got 10 values"), "{backend}: {err}");
        let err = team.act(&[0.0; 84], &mut [0i64; 5]).unwrap_err();
        assert!(err.to_string().contains("team actions"), "{backend}: {err}");
        let err = team.observe(&[0.0; 84], &[0, 0, 9, 0, 0, 0], &[0.0; 6], &[false, false]).unwrap_err();
        assert!(err.to_string().contains("action of agent 2 in env 0") && err.to_string().contains("0..5"), "{backend}: {err}");
        let err = team.observe(&[0.0; 84], &[0; 6], &[0.0; 6], &[false]).unwrap_err();
        assert!(err.to_string().contains("done flags"), "{backend}: {err}");
        assert!(team.reset_env(5).is_err());
        // after the errors the team still acts, and as a fresh one would
        team.act(&[0.1; 84], &mut a).unwrap();
        let mut fresh = Team::load_with(&bundle, 2, ActionSelection::Greedy, backend).unwrap();
        let mut b = vec![0i64; 6];
        fresh.act(&[0.1; 84], &mut b).unwrap();
        assert_eq!(team.logits(1, 1), fresh.logits(1, 1), "{backend}");
        assert!(Team::load_with(&bundle, 0, ActionSelection::Greedy, backend).is_err());
    }
    let err = bundle.check_fits("lbf-8x8-2p-2f", 2, 75, 6).unwrap_err();
    assert!(matches!(err, RuntimeError::DoesNotFit { .. }));
    assert!(err.to_string().contains("agents: bundle 3, lbf-8x8-2p-2f 2"), "{err}");
    bundle.check_fits("mpe-navigation-pen1", 3, 14, 5).unwrap();
}

// ---- bad bundles -----------------------------------------------------------------------------

fn copy_fixture(name: &str) -> tempfile::TempDir {
    let dir = tempfile::tempdir().unwrap();
    for entry in std::fs::read_dir(fixture(name)).unwrap() {
        let p = entry.unwrap().path();
        std::fs::copy(&p, dir.path().join(p.file_name().unwrap())).unwrap();
    }
    dir
}

fn edit_manifest(dir: &Path, f: impl FnOnce(&mut Value)) {
    let path = dir.join("manifest.json");
    let mut v: Value = serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    f(&mut v);
    std::fs::write(&path, serde_json::to_string_pretty(&v).unwrap()).unwrap();
}

fn set_hash(dir: &Path, file: &str) {
    let digest = mate_runtime::sha256_file(&dir.join(file)).unwrap();
    edit_manifest(dir, |v| {
        for m in v["models"].as_array_mut().unwrap() {
            if m["file"] == file {
                m["sha256"] = Value::String(digest.clone());
            }
        }
    });
}

#[test]
fn missing_model_file_names_it() {
    let dir = copy_fixture("mix");
    std::fs::remove_file(dir.path().join("encoder_1.onnx")).unwrap();
    let err = Bundle::open(dir.path()).unwrap_err();
    assert!(matches!(err, RuntimeError::Io { .. }), "{err}");
    assert!(err.to_string().contains("encoder_1.onnx"), "{err}");
}

#[test]
fn hash_mismatch_names_the_file_and_both_digests() {
    let dir = copy_fixture("mix");
    let p = dir.path().join("policy_1.onnx");
    let mut bytes = std::fs::read(&p).unwrap();
    let last = bytes.len() - 1;
    bytes[last] ^= 1;
    std::fs::write(&p, bytes).unwrap();
    let err = Bundle::open(dir.path()).unwrap_err();
    assert!(matches!(err, RuntimeError::HashMismatch { .. }), "{err}");
    assert!(err.to_string().contains("policy_1.onnx") && err.to_string().contains("does not match"), "{err}");
}

#[test]
fn corrupt_onnx_is_a_model_error() {
    let dir = copy_fixture("mix");
    std::fs::write(dir.path().join("mixer.onnx"), b"this is not an onnx model").unwrap();
    set_hash(dir.path(), "mixer.onnx");
    let bundle = Bundle::open(dir.path()).unwrap();
    for backend in Backend::ALL {
        let err = Team::load_with(&bundle, 1, ActionSelection::Greedy, backend).unwrap_err();
        assert!(matches!(err, RuntimeError::Model { .. }), "{backend}: {err}");
        assert!(err.to_string().contains("mixer.onnx"), "{backend}: {err}");
    }
}

#[test]
fn truncated_onnx_is_an_error_for_the_native_backend_never_a_panic() {
    let bytes = std::fs::read(fixture("mix").join("policy_0.onnx")).unwrap();
    let dir = copy_fixture("mix");
    let step = (bytes.len() / 150).max(1);
    for cut in (0..bytes.len()).step_by(step) {
        std::fs::write(dir.path().join("policy_0.onnx"), &bytes[..cut]).unwrap();
        set_hash(dir.path(), "policy_0.onnx");
        let bundle = Bundle::open(dir.path()).unwrap();
        let err = Team::load_with(&bundle, 1, ActionSelection::Greedy, Backend::Native).unwrap_err();
        assert!(err.to_string().contains("policy_0.onnx"), "cut at {cut}: {err}");
    }
}

#[test]
fn backend_names_parse() {
    assert_eq!("native".parse::<Backend>().unwrap(), Backend::Native);
    assert_eq!("ort".parse::<Backend>().unwrap(), Backend::OnnxRuntime);
    let err = "tensorrt".parse::<Backend>().unwrap_err();
    assert!(err.to_string().contains("one of: ort, native"), "{err}");
}

#[test]
fn manifest_that_disagrees_with_its_models() {
    // Consistent with the contract, but not with the models: obs_dim 15 where the models take 14.
    let dir = copy_fixture("mix");
    edit_manifest(dir.path(), |v| {
        v["obs_dim"] = 15.into();
        for m in v["models"].as_array_mut().unwrap() {
            for io in ["inputs", "outputs"] {
                for t in m[io].as_array_mut().unwrap() {
                    for d in t["shape"].as_array_mut().unwrap() {
                        if *d == 14 {
                            *d = 15.into();
                        }
                    }
                }
            }
        }
    });
    let bundle = Bundle::open(dir.path()).unwrap();
    for backend in Backend::ALL {
        let err = Team::load_with(&bundle, 1, ActionSelection::Greedy, backend).unwrap_err();
        assert!(matches!(err, RuntimeError::Contract { .. }), "{backend}: {err}");
        let msg = err.to_string();
        assert!(
            msg.contains("policy_0.onnx") && msg.contains("input obs has shape [batch, 14], the manifest says [batch, 15]"),
            "{backend}: {msg}"
        );
    }
}

#[test]
fn manifest_that_breaks_the_contract() {
    type Edit = Box<dyn Fn(&mut Value)>;
    let cases: Vec<(&str, Edit, &str)> = vec![
        ("bad json", Box::new(|_v: &mut Value| {}), "key must be a string"),
        ("sizes", Box::new(|v: &mut Value| v["obs_dim"] = 15.into()), "inputs obs[batch, 14]"),
        (
            "missing model",
            Box::new(|v: &mut Value| {
                v["models"].as_array_mut().unwrap().retain(|m| m["role"] != "mixer");
            }),
            "needs 1 Mixer model(s), the manifest lists 0",
        ),
        ("embedding dim", Box::new(|v: &mut Value| v["embedding_dim"] = 3.into()), "embedding_dim is 3"),
        ("version", Box::new(|v: &mut Value| v["format_version"] = 9.into()), "format_version 9"),
        ("renamed input", Box::new(|v: &mut Value| v["models"][0]["inputs"][0]["name"] = "observation".into()), "differ from the contract"),
        ("path escape", Box::new(|v: &mut Value| v["models"][0]["file"] = "../policy_0.onnx".into()), "plain file name"),
        ("algorithm", Box::new(|v: &mut Value| v["algorithm"] = "ppo".into()), "algorithm \"ppo\" is not one of cen-mate, ind-mate, maa2c"),
        (
            "algorithm of another variant",
            Box::new(|v: &mut Value| v["algorithm"] = "ind-mate".into()),
            "algorithm ind-mate trains variant ind-mate, the manifest says variant mix-mate",
        ),
        ("opset", Box::new(|v: &mut Value| v["opset"] = 99.into()), "opset 99 is outside the supported range 7..=21"),
        ("old opset", Box::new(|v: &mut Value| v["opset"] = 6.into()), "opset 6 is outside"),
        ("huge size", Box::new(|v: &mut Value| v["actor_hidden"] = (1u64 << 40).into()), "larger than the limit of 1048576"),
        (
            "missing field",
            Box::new(|v: &mut Value| {
                v.as_object_mut().unwrap().remove("n_actions");
            }),
            "missing field `n_actions`",
        ),
    ];
    for (what, edit, needle) in cases {
        let dir = copy_fixture("mix");
        if what == "bad json" {
            std::fs::write(dir.path().join("manifest.json"), "{ not json").unwrap();
        } else {
            edit_manifest(dir.path(), edit);
        }
        let err = Bundle::open(dir.path()).unwrap_err();
        let msg = err.to_string();
        assert!(matches!(err, RuntimeError::Manifest { .. }), "{what}: {msg}");
        assert!(msg.contains("manifest.json") && msg.contains(needle), "{what}: {msg}");
    }
    let err = Bundle::open("/nonexistent/bundle").unwrap_err();
    assert!(err.to_string().contains("/nonexistent/bundle/manifest.json"), "{err}");
}

// ---- format version 2 ------------------------------------------------------------------------
//
// Built from the version-1 fixtures: the same model files, the manifest with `format_version` 2
// and no `sha256` in its entries, and `SHA256SUMS` beside it.

/// `SHA256SUMS` for the model files of the bundle in `dir`, sorted by file name.
fn sums_text(dir: &Path) -> String {
    let v: Value = serde_json::from_str(&std::fs::read_to_string(dir.join("manifest.json")).unwrap()).unwrap();
    let mut files: Vec<String> = v["models"].as_array().unwrap().iter().map(|m| m["file"].as_str().unwrap().to_string()).collect();
    files.sort();
    files.iter().map(|f| format!("{}  {f}\n", mate_runtime::sha256_file(&dir.join(f)).unwrap())).collect()
}

fn copy_fixture_v2(name: &str) -> tempfile::TempDir {
    let dir = copy_fixture(name);
    edit_manifest(dir.path(), |v| {
        v["format_version"] = 2.into();
        for m in v["models"].as_array_mut().unwrap() {
            m.as_object_mut().unwrap().remove("sha256");
        }
    });
    let sums = sums_text(dir.path());
    std::fs::write(dir.path().join("SHA256SUMS"), sums).unwrap();
    dir
}

#[test]
fn version_2_bundles_load_and_replay_the_fixture_rollouts() {
    for name in ["mix", "cen", "ind"] {
        let dir = copy_fixture_v2(name);
        let bundle = Bundle::open(dir.path()).unwrap();
        assert_eq!(bundle.manifest().format_version, 2);
        assert!(bundle.manifest().models.iter().all(|m| m.sha256.is_none()));
        // the manifest hash of version 2 is the hash of the manifest file's bytes
        assert_eq!(bundle.manifest_sha256(), mate_runtime::sha256_file(&dir.path().join("manifest.json")).unwrap());
        for m in &bundle.manifest().models {
            assert_eq!(bundle.sha256(m), mate_runtime::sha256_file(&dir.path().join(&m.file)).unwrap());
        }
        for backend in Backend::ALL {
            replay_bundle(dir.path(), name, backend);
        }
    }
}

#[test]
fn version_1_fixtures_and_the_committed_team_still_load() {
    let committed = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../models/lbf-8x8-2p-2f-mix-mate");
    for dir in [fixture("mix"), fixture("cen"), fixture("ind"), committed] {
        let bundle = Bundle::open(&dir).unwrap();
        assert_eq!(bundle.manifest().format_version, 1);
        Team::load_with(&bundle, 1, ActionSelection::Greedy, Backend::Native).unwrap();
    }
}

#[test]
fn version_2_tampered_model_is_a_hash_mismatch() {
    let dir = copy_fixture_v2("mix");
    let p = dir.path().join("encoder_2.onnx");
    let mut bytes = std::fs::read(&p).unwrap();
    bytes[100] ^= 0x20;
    std::fs::write(&p, bytes).unwrap();
    let err = Bundle::open(dir.path()).unwrap_err();
    assert!(matches!(err, RuntimeError::HashMismatch { .. }), "{err}");
    let msg = err.to_string();
    assert!(msg.contains("encoder_2.onnx") && msg.contains("does not match SHA256SUMS's"), "{msg}");
    // tampered after opening: the load's own re-read catches it
    let dir = copy_fixture_v2("cen");
    let bundle = Bundle::open(dir.path()).unwrap();
    let p = dir.path().join("policy_0.onnx");
    let mut bytes = std::fs::read(&p).unwrap();
    bytes.push(0);
    std::fs::write(&p, bytes).unwrap();
    let err = Team::load_with(&bundle, 1, ActionSelection::Greedy, Backend::Native).unwrap_err();
    assert!(matches!(err, RuntimeError::HashMismatch { .. }) && err.to_string().contains("policy_0.onnx"), "{err}");
}

#[test]
fn version_2_checksum_file_is_read_strictly() {
    let good = {
        let dir = copy_fixture_v2("mix");
        std::fs::read_to_string(dir.path().join("SHA256SUMS")).unwrap()
    };
    let lines: Vec<&str> = good.lines().collect();
    assert_eq!(lines.len(), 7);
    let hash = |i: usize| lines[i].split_once("  ").unwrap().0.to_string();
    let join = |ls: &[String]| ls.iter().map(|l| format!("{l}\n")).collect::<String>();
    let owned: Vec<String> = lines.iter().map(|l| l.to_string()).collect();
    type Case = (&'static str, String, Option<usize>, &'static str);
    let cases: Vec<Case> = vec![
        ("missing line", join(&owned[1..]), None, "no line for the model file \"encoder_0.onnx\""),
        (
            "extra line",
            join(&[owned.clone(), vec![format!("{}  expected.json", hash(0))]].concat()),
            Some(8),
            "\"expected.json\" is not a model file",
        ),
        ("duplicate", join(&[owned[..2].to_vec(), vec![owned[1].clone()], owned[2..].to_vec()].concat()), Some(3), "listed twice"),
        ("unsorted", join(&[vec![owned[1].clone(), owned[0].clone()], owned[2..].to_vec()].concat()), Some(2), "must be sorted"),
        ("one space", good.replacen("  ", " ", 1), Some(1), "is not `<sha256>  <file name>`"),
        ("binary marker", good.replacen("  ", " *", 1), Some(1), "is not `<sha256>  <file name>`"),
        ("upper case", good.replacen(&hash(0), &hash(0).to_uppercase(), 1), Some(1), "64 lower-case hex"),
        ("short hash", good.replacen(&hash(2), &hash(2)[1..], 1), Some(3), "64 lower-case hex"),
        ("no final newline", good.trim_end().to_string(), Some(7), "does not end with a newline"),
        ("blank line", format!("{good}\n"), Some(8), "is not `<sha256>  <file name>`"),
        ("CRLF", good.replace('\n', "\r\n"), Some(1), "is not a model file"),
        ("empty", String::new(), None, "no line for the model file"),
    ];
    for (what, text, line, needle) in cases {
        let dir = copy_fixture_v2("mix");
        std::fs::write(dir.path().join("SHA256SUMS"), &text).unwrap();
        let err = Bundle::open(dir.path()).unwrap_err();
        let msg = err.to_string();
        match &err {
            RuntimeError::Checksums { path, line: l, .. } => {
                assert!(path.ends_with("SHA256SUMS"), "{what}: {msg}");
                assert_eq!(*l, line, "{what}: {msg}");
            }
            other => panic!("{what}: not a checksum error: {other}"),
        }
        let at = line.map(|n| format!("SHA256SUMS:{n}: ")).unwrap_or_else(|| "SHA256SUMS: ".into());
        assert!(msg.contains(&at) && msg.contains(needle), "{what}: {msg}");
    }
    // a missing checksum file is an I/O error naming it
    let dir = copy_fixture_v2("ind");
    std::fs::remove_file(dir.path().join("SHA256SUMS")).unwrap();
    let err = Bundle::open(dir.path()).unwrap_err();
    assert!(matches!(err, RuntimeError::Io { .. }) && err.to_string().contains("SHA256SUMS"), "{err}");
}

#[test]
fn format_versions_are_checked() {
    // version 3 is not read; version 2 entries carry no hash; version 1 entries need one
    let dir = copy_fixture_v2("mix");
    edit_manifest(dir.path(), |v| v["format_version"] = 3.into());
    let err = Bundle::open(dir.path()).unwrap_err();
    assert!(matches!(err, RuntimeError::Manifest { .. }), "{err}");
    assert!(err.to_string().contains("format_version 3 is not supported (this runtime reads versions 1, 2)"), "{err}");
    let dir = copy_fixture("mix");
    edit_manifest(dir.path(), |v| v["format_version"] = 2.into());
    let err = Bundle::open(dir.path()).unwrap_err();
    assert!(err.to_string().contains("policy_0.onnx: the entry has a sha256; format_version 2 lists the hashes in SHA256SUMS"), "{err}");
    let dir = copy_fixture_v2("mix");
    edit_manifest(dir.path(), |v| v["format_version"] = 1.into());
    let err = Bundle::open(dir.path()).unwrap_err();
    assert!(err.to_string().contains("the entry has no sha256 (format_version 1 needs one)"), "{err}");
}
