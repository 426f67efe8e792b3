//! Integration tests of the `mate-rt` team commands against the committed fixture bundles
//! (`tests/fixtures/tiny_bundle`), including every kind of bad bundle: non-zero exit and a
//! message naming the file and the mismatch, never a panic.

use assert_cmd::Command;
use predicates::prelude::*;
use std::path::Path;

mod common;
use common::{copy_fixture, fixture};

fn bin() -> Command {
    Command::cargo_bin("mate-rt").expect("binary built")
}

/// Exit code 2 (a handled error, not a panic's 101) with `needle` in the message.
fn fails_with(cmd: &mut Command, needle: &str) {
    cmd.assert().code(2).stderr(
        predicate::str::contains("mate-rt: error:").and(predicate::str::contains(needle)).and(predicate::str::contains("panicked").not()),
    );
}

#[test]
fn eval_prints_summary_and_json() {
    bin()
        .arg("eval")
        .arg(fixture("mix"))
        .args(["--episodes", "4", "--seed", "1"])
        .assert()
        .success()
        .stdout(predicate::str::contains("IQM").and(predicate::str::contains("95% CI")));
    let out = bin().arg("eval").arg(fixture("cen")).args(["--episodes", "3", "--seed", "2", "--greedy", "--json"]).output().unwrap();
    assert!(out.status.success());
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["returns"].as_array().unwrap().len(), 3);
    assert_eq!(v["task"], "mpe-navigation-pen1");
    assert!(v["ci95"][0].as_f64().unwrap() <= v["mean"].as_f64().unwrap());
    // same seed, same greedy returns
    let again = bin().arg("eval").arg(fixture("cen")).args(["--episodes", "3", "--seed", "2", "--greedy", "--json"]).output().unwrap();
    let w: serde_json::Value = serde_json::from_slice(&again.stdout).unwrap();
    assert_eq!(v["returns"], w["returns"]);
}

#[test]
fn embed_writes_csv_and_jsonl() {
    let dir = tempfile::tempdir().unwrap();
    let csv = dir.path().join("emb.csv");
    bin()
        .arg("embed")
        .arg(fixture("mix"))
        .args(["--episodes", "2", "--out"])
        .arg(&csv)
        .assert()
        .success()
        .stdout(predicate::str::contains("150 rows"));
    let text = std::fs::read_to_string(&csv).unwrap();
    let mut lines = text.lines();
    assert_eq!(lines.next().unwrap(), "episode,step,agent,variant,action,mu_0,mu_1,logvar_0,logvar_1,mixing_weight");
    assert_eq!(lines.count(), 2 * 25 * 3);
    let jsonl = dir.path().join("emb.jsonl");
    bin().arg("embed").arg(fixture("cen")).args(["--episodes", "1", "--out"]).arg(&jsonl).assert().success();
    let first: serde_json::Value = serde_json::from_str(std::fs::read_to_string(&jsonl).unwrap().lines().nth(5).unwrap()).unwrap();
    assert_eq!(first["mu"].as_array().unwrap().len(), 2);
    assert!(first.get("mixing_weight").is_none());
}

/// Parquet (by extension, and by `--format`) read back with the `parquet` crate's reader: the
/// CSV's columns with their types, and the CSV's values row for row.
#[test]
fn embed_writes_parquet_with_the_csv_values() {
    use parquet::file::reader::{FileReader, SerializedFileReader};
    use parquet::record::RowAccessor;

    let dir = tempfile::tempdir().unwrap();
    let (csv, pq) = (dir.path().join("emb.csv"), dir.path().join("emb.parquet"));
    for out in [&csv, &pq] {
        bin().arg("embed").arg(fixture("mix")).args(["--episodes", "2", "--seed", "3", "--out"]).arg(out).assert().success();
    }
    let text = std::fs::read_to_string(&csv).unwrap();
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let rows: Vec<Vec<&str>> = lines.map(|l| l.split(',').collect()).collect();

    let reader = SerializedFileReader::new(std::fs::File::open(&pq).unwrap()).unwrap();
    let schema = reader.metadata().file_metadata().schema_descr();
    let names: Vec<&str> = schema.columns().iter().map(|c| c.name()).collect();
    assert_eq!(names, header);
    assert_eq!(reader.metadata().file_metadata().num_rows() as usize, rows.len());
    let mut n = 0;
    for (row, want) in reader.get_row_iter(None).unwrap().zip(&rows) {
        let row = row.unwrap();
        for j in 0..5 {
            assert_eq!(row.get_long(j).unwrap().to_string(), want[j], "row {n} column {}", header[j]);
        }
        for j in 5..header.len() {
            // the CSV prints the shortest text that reads back as the same f32
            assert_eq!(row.get_float(j).unwrap(), want[j].parse::<f32>().unwrap(), "row {n} column {}", header[j]);
        }
        n += 1;
    }
    assert_eq!(n, 2 * 25 * 3);

    // --format wins over the extension; no mixing weight without a mixer
    let forced = dir.path().join("emb.out");
    bin().arg("embed").arg(fixture("ind")).args(["--episodes", "1", "--format", "parquet", "--out"]).arg(&forced).assert().success();
    let reader = SerializedFileReader::new(std::fs::File::open(&forced).unwrap()).unwrap();
    let names: Vec<String> = reader.metadata().file_metadata().schema_descr().columns().iter().map(|c| c.name().to_string()).collect();
    assert_eq!(names, ["episode", "step", "agent", "variant", "action", "mu_0", "mu_1", "logvar_0", "logvar_1"]);
    assert_eq!(reader.metadata().file_metadata().num_rows(), 25 * 3);
}

#[test]
fn render_plays_a_trained_team() {
    let dir = tempfile::tempdir().unwrap();
    let gif = dir.path().join("team.gif");
    bin()
        .args(["render", "--greedy", "--bundle"])
        .arg(fixture("ind"))
        .arg("--out")
        .arg(&gif)
        .assert()
        .success()
        .stdout(predicate::str::contains("ind-mate team"));
    assert!(std::fs::read(&gif).unwrap().starts_with(b"GIF89a"));
}

#[test]
fn inspect_shows_manifest_and_checks() {
    bin()
        .arg("inspect")
        .arg(fixture("cen"))
        .assert()
        .success()
        .stdout(predicate::str::contains("NOT decentralised").and(predicate::str::contains("every model loads")));
    bin().arg("inspect").arg(fixture("mix")).arg("--no-load").assert().success().stdout(predicate::str::contains("mixer.onnx"));
    let out = bin().arg("inspect").arg(fixture("ind")).arg("--json").output().unwrap();
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["manifest"]["variant"], "ind-mate");
    assert_eq!(v["checks"]["models"], "ok");
}

#[test]
fn bench_prints_latency_and_throughput() {
    let out = bin().arg("bench").arg(fixture("mix")).args(["--steps", "50", "--batch", "8", "--json"]).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert!(v["batch1"]["per_agent_step_us"]["p50"].as_f64().unwrap() > 0.0);
    assert!(v["batched"]["agent_steps_per_s"].as_f64().unwrap() > 0.0);
    bin()
        .arg("bench")
        .arg(fixture("ind"))
        .args(["--steps", "20", "--batch", "4"])
        .assert()
        .success()
        .stdout(predicate::str::contains("per agent-step"));
}

#[test]
fn missing_bundle_or_model() {
    fails_with(bin().args(["eval", "/nonexistent/bundle"]), "/nonexistent/bundle/manifest.json");
    let dir = copy_fixture("mix");
    std::fs::remove_file(dir.path().join("policy_2.onnx")).unwrap();
    for sub in ["eval", "inspect", "bench"] {
        fails_with(bin().arg(sub).arg(dir.path()), "policy_2.onnx");
    }
}

fn rewrite_manifest(dir: &Path, f: impl FnOnce(&mut serde_json::Value)) {
    let p = dir.join("manifest.json");
    let mut v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&p).unwrap()).unwrap();
    f(&mut v);
    std::fs::write(&p, serde_json::to_string(&v).unwrap()).unwrap();
}

#[test]
fn corrupt_onnx_with_matching_hash() {
    let dir = copy_fixture("ind");
    std::fs::write(dir.path().join("encoder_0.onnx"), b"\x08\x07garbage").unwrap();
    let digest = mate_runtime_sha(&dir.path().join("encoder_0.onnx"));
    rewrite_manifest(dir.path(), |v| {
        for m in v["models"].as_array_mut().unwrap() {
            if m["file"] == "encoder_0.onnx" {
                m["sha256"] = digest.clone().into();
            }
        }
    });
    fails_with(bin().arg("eval").arg(dir.path()).args(["--episodes", "1"]), "encoder_0.onnx: not a loadable ONNX model");
    fails_with(bin().arg("inspect").arg(dir.path()), "encoder_0.onnx");
    // --no-load checks the hashes only, so it passes, and says the file cannot be described
    bin()
        .arg("inspect")
        .arg(dir.path())
        .arg("--no-load")
        .assert()
        .success()
        .stdout(predicate::str::contains("cannot read its description").and(predicate::str::contains("not an ONNX model")));
}

fn mate_runtime_sha(path: &Path) -> String {
    mate_runtime::sha256_file(path).unwrap()
}

#[test]
fn hash_mismatch() {
    let dir = copy_fixture("cen");
    let p = dir.path().join("encoder.onnx");
    let mut bytes = std::fs::read(&p).unwrap();
    bytes.push(0);
    std::fs::write(&p, bytes).unwrap();
    fails_with(bin().arg("eval").arg(dir.path()), "encoder.onnx: SHA-256");
    fails_with(bin().arg("embed").arg(dir.path()).args(["--out", "/tmp/never.csv"]), "does not match the manifest");
}

#[test]
fn manifest_disagreeing_with_models_or_contract() {
    let dir = copy_fixture("mix");
    rewrite_manifest(dir.path(), |v| v["actor_hidden"] = 32.into());
    fails_with(
        bin().arg("inspect").arg(dir.path()),
        "state_in[batch, 16] differ from the contract obs[batch, 14], task_embedding[batch, 4], state_in[batch, 32]",
    );
    let dir = copy_fixture("mix");
    rewrite_manifest(dir.path(), |v| {
        v["n_actions"] = 6.into();
        for m in v["models"].as_array_mut().unwrap() {
            for io in ["inputs", "outputs"] {
                for t in m[io].as_array_mut().unwrap() {
                    let name = t["name"].as_str().unwrap().to_string();
                    if name == "logits" || name == "action" {
                        let last = t["shape"].as_array().unwrap().len() - 1;
                        t["shape"][last] = 6.into();
                    }
                }
            }
        }
    });
    fails_with(
        bin().arg("inspect").arg(dir.path()),
        "the model disagrees with the manifest: output logits has shape [batch, 5], the manifest says [batch, 6]",
    );
}

#[test]
fn bundle_that_does_not_fit_the_task() {
    fails_with(bin().arg("eval").arg(fixture("mix")).args(["--task", "lbf-8x8-2p-2f"]), "does not fit task lbf-8x8-2p-2f: agents: bundle 3, task lbf-8x8-2p-2f 2; observation size: bundle 14, task lbf-8x8-2p-2f 75; actions: bundle 5, task lbf-8x8-2p-2f 6");
    fails_with(bin().args(["render", "--task", "rware-tiny-2ag", "--bundle"]).arg(fixture("cen")), "does not fit");
    fails_with(bin().arg("bench").arg(fixture("ind")).args(["--task", "bpush-small-2ag"]), "does not fit");
    fails_with(bin().arg("eval").arg(fixture("ind")).args(["--task", "nope"]), "unknown task id");
    fails_with(bin().arg("eval").arg(fixture("ind")).args(["--episodes", "0"]), "--episodes must be between 1 and 65536, got 0");
}

#[test]
fn missing_onnx_runtime_library() {
    fails_with(
        bin().env("ORT_DYLIB_PATH", "/nonexistent/libonnxruntime.so").arg("eval").arg(fixture("mix")),
        "ORT_DYLIB_PATH=/nonexistent/libonnxruntime.so is not a file",
    );
    let dir = tempfile::tempdir().unwrap();
    let fake = dir.path().join("libonnxruntime.so");
    std::fs::write(&fake, b"not a library").unwrap();
    fails_with(bin().env("ORT_DYLIB_PATH", &fake).arg("inspect").arg(fixture("mix")), "cannot load ONNX Runtime from");
}

#[test]
fn committed_trained_team_evaluates_out_of_the_box() {
    let bundle = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../models/lbf-8x8-2p-2f-mix-mate");
    let out = bin().arg("eval").arg(&bundle).args(["--episodes", "16", "--seed", "0", "--greedy", "--json"]).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert!(v["mean"].as_f64().unwrap() > 0.5, "the trained team collects most food: {}", v["mean"]);
}

fn eval_json(bundle: &Path, backend: &str, extra: &[&str]) -> serde_json::Value {
    let out = bin()
        .arg("eval")
        .arg(bundle)
        .args(["--episodes", "6", "--seed", "3", "--json", "--backend", backend])
        .args(extra)
        .output()
        .unwrap();
    assert!(out.status.success(), "{backend}: {}", String::from_utf8_lossy(&out.stderr));
    serde_json::from_slice(&out.stdout).unwrap()
}

#[test]
fn native_backend_plays_the_same_episodes_as_onnxruntime() {
    let committed = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../models/lbf-8x8-2p-2f-mix-mate");
    for bundle in [fixture("mix"), fixture("cen"), fixture("ind"), committed] {
        for extra in [&["--greedy"][..], &[][..]] {
            let (ort, native) = (eval_json(&bundle, "ort", extra), eval_json(&bundle, "native", extra));
            assert_eq!(native["backend"], "native");
            // the same actions every step (no logit differs by more than 1e-5, and sampling
            // draws from the same seeded streams), hence the same episodes
            assert_eq!(ort["returns"], native["returns"], "{} {extra:?}", bundle.display());
            assert_eq!(ort["lengths"], native["lengths"], "{} {extra:?}", bundle.display());
        }
    }
}

#[test]
fn native_backend_needs_no_onnx_runtime() {
    // with the ONNX Runtime library pointed at nothing, the native backend still runs every command
    let dir = tempfile::tempdir().unwrap();
    let no_ort = ("ORT_DYLIB_PATH", "/nonexistent/libonnxruntime.so");
    bin().env(no_ort.0, no_ort.1).arg("eval").arg(fixture("mix")).args(["--episodes", "2", "--backend", "native"]).assert().success();
    let csv = dir.path().join("e.csv");
    bin()
        .env(no_ort.0, no_ort.1)
        .arg("embed")
        .arg(fixture("mix"))
        .args(["--episodes", "2", "--backend", "native", "--out"])
        .arg(&csv)
        .assert()
        .success();
    assert!(std::fs::read_to_string(&csv).unwrap().lines().count() > 2);
    let gif = dir.path().join("t.gif");
    bin()
        .env(no_ort.0, no_ort.1)
        .args(["render", "--backend", "native", "--steps", "5", "--bundle"])
        .arg(fixture("ind"))
        .arg("--out")
        .arg(&gif)
        .assert()
        .success();
    bin()
        .env(no_ort.0, no_ort.1)
        .arg("inspect")
        .arg(fixture("cen"))
        .args(["--backend", "native"])
        .assert()
        .success()
        .stdout(predicate::str::contains("(native backend)"));
    let out = bin()
        .env(no_ort.0, no_ort.1)
        .arg("bench")
        .arg(fixture("mix"))
        .args(["--steps", "30", "--batch", "4", "--json", "--backend", "native"])
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["backend"], "native");
    assert!(v["batch1"]["per_agent_step_us"]["p50"].as_f64().unwrap() > 0.0);
    // and the ONNX Runtime backend fails with the library's error
    fails_with(bin().env(no_ort.0, no_ort.1).arg("eval").arg(fixture("mix")).args(["--backend", "ort"]), "ORT_DYLIB_PATH");
}

#[test]
fn inspect_reports_both_backends_and_bad_backend_names_fail() {
    bin().arg("inspect").arg(fixture("mix")).assert().success().stdout(predicate::str::contains("native backend: ok"));
    bin().arg("eval").arg(fixture("mix")).args(["--backend", "tensorrt"]).assert().code(2).stderr(predicate::str::contains("native"));
    // a corrupt model fails the native backend with the file named
    let dir = copy_fixture("mix");
    std::fs::write(dir.path().join("encoder_0.onnx"), b"\x0a\x05garbage").unwrap();
    let digest = mate_runtime::sha256_file(&dir.path().join("encoder_0.onnx")).unwrap();
    let mpath = dir.path().join("manifest.json");
    let mut v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&mpath).unwrap()).unwrap();
    for m in v["models"].as_array_mut().unwrap() {
        if m["file"] == "encoder_0.onnx" {
            m["sha256"] = digest.clone().into();
        }
    }
    std::fs::write(&mpath, serde_json::to_string_pretty(&v).unwrap()).unwrap();
    fails_with(bin().arg("eval").arg(dir.path()).args(["--backend", "native"]), "encoder_0.onnx");
}
