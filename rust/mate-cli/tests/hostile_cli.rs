//! `mate-rt` under hostile conditions: a closed or full standard output, outputs that are
//! devices or folders, killed writes, model files that are links (to devices) or FIFOs, and
//! counts too large to allocate. Each must end with exit code 0 or 2 and at most one line of
//! error, never a panic (exit code 101), a hang, or a destroyed device node.

use assert_cmd::Command;
use predicates::prelude::*;
use std::io::Read;
use std::path::{Path, PathBuf};
use std::process::Stdio;
use std::time::{Duration, Instant};

mod common;
use common::{copy_fixture, fixture};

fn bin() -> Command {
    Command::cargo_bin("mate-rt").expect("binary built")
}

fn bin_path() -> PathBuf {
    assert_cmd::cargo::cargo_bin("mate-rt")
}

/// Exit code 2, one line on stderr holding `needle`, no panic.
fn one_line_error(cmd: &mut Command, needle: &str) {
    let out = cmd.timeout(Duration::from_secs(60)).output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "stderr: {err}");
    assert_eq!(err.lines().count(), 1, "one line: {err}");
    assert!(err.starts_with("mate-rt: error:") && err.contains(needle) && !err.contains("panicked"), "{err}");
}

#[test]
fn a_closed_stdout_ends_quietly() {
    // `mate-rt tasks | head -1`: the reader is gone after one line
    for args in [vec!["tasks"], vec!["inspect", fixture("mix").to_str().unwrap(), "--no-load"]] {
        let mut child = std::process::Command::new(bin_path()).args(&args).stdout(Stdio::piped()).stderr(Stdio::piped()).spawn().unwrap();
        drop(child.stdout.take()); // close the read end before it writes
        let status = child.wait().unwrap();
        let mut err = String::new();
        child.stderr.take().unwrap().read_to_string(&mut err).unwrap();
        assert_eq!(status.code(), Some(0), "{args:?}: {err}");
        assert!(err.is_empty(), "{args:?}: {err}");
    }
}

#[cfg(target_os = "linux")]
#[test]
fn a_full_stdout_is_a_one_line_error() {
    // `mate-rt eval B --json > /dev/full`
    for args in [vec!["eval", fixture("mix").to_str().unwrap(), "--episodes", "2", "--json"], vec!["tasks"]] {
        let full = std::fs::OpenOptions::new().write(true).open("/dev/full").unwrap();
        let out = std::process::Command::new(bin_path()).args(&args).stdout(full).output().unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {err}");
        assert_eq!(err.lines().count(), 1, "{err}");
        assert!(err.contains("No space left on device") && !err.contains("panicked"), "{err}");
    }
}

#[cfg(target_os = "linux")]
#[test]
fn an_output_that_is_not_a_regular_file_is_refused_and_left_alone() {
    use std::os::unix::fs::FileTypeExt;
    for args in [
        vec!["embed", fixture("mix").to_str().unwrap(), "--episodes", "1", "--out", "/dev/full"],
        vec!["render", "--task", "lbf-8x8-2p-2f", "--steps", "3", "--out", "/dev/full"],
    ] {
        one_line_error(bin().args(&args), "/dev/full exists and is not a regular file");
        assert!(std::fs::metadata("/dev/full").unwrap().file_type().is_char_device(), "/dev/full must stay a device");
    }
    let dir = tempfile::tempdir().unwrap();
    std::fs::create_dir(dir.path().join("x.gif")).unwrap();
    one_line_error(bin().args(["render", "--steps", "2", "--out"]).arg(dir.path().join("x.gif")), "is a folder");
}

#[test]
fn outputs_appear_whole_or_not_at_all() {
    let dir = tempfile::tempdir().unwrap();
    for name in ["e.csv", "e.jsonl", "e.parquet", "r.gif"] {
        let out = dir.path().join(name);
        std::fs::write(&out, b"old contents").unwrap();
        let cmd = if name.ends_with(".gif") {
            bin().args(["render", "--task", "lbf-8x8-2p-2f", "--steps", "3", "--out"]).arg(&out).assert()
        } else {
            bin().arg("embed").arg(fixture("cen")).args(["--episodes", "2", "--out"]).arg(&out).assert()
        };
        cmd.success();
        let bytes = std::fs::read(&out).unwrap();
        assert_ne!(bytes, b"old contents", "{name} replaced");
        if name.ends_with(".parquet") {
            assert!(bytes.starts_with(b"PAR1") && bytes.ends_with(b"PAR1"));
        }
        #[cfg(unix)]
        {
            use std::os::unix::fs::PermissionsExt;
            assert_eq!(std::fs::metadata(&out).unwrap().permissions().mode() & 0o777, 0o644, "{name}: the old file's mode");
        }
    }
    // a failing run (a bundle that does not fit the task) leaves the old file and no temporary
    let out = dir.path().join("e.csv");
    let before = std::fs::read(&out).unwrap();
    one_line_error(bin().arg("embed").arg(fixture("cen")).args(["--task", "lbf-8x8-2p-2f", "--out"]).arg(&out), "does not fit");
    assert_eq!(std::fs::read(&out).unwrap(), before);
    let names: Vec<String> =
        std::fs::read_dir(dir.path()).unwrap().map(|e| e.unwrap().file_name().to_string_lossy().into_owned()).collect();
    assert!(names.iter().all(|n| !n.starts_with('.')), "no temporary files: {names:?}");
}

#[cfg(unix)]
#[test]
fn a_killed_embed_leaves_no_partial_file() {
    // kill -9 at several moments of a long embed: the destination never exists half-written
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("emb.csv");
    for delay_ms in [5u64, 40, 150] {
        let mut child = std::process::Command::new(bin_path())
            .arg("embed")
            .arg(fixture("mix"))
            .args(["--episodes", "60000", "--backend", "native", "--out"])
            .arg(&out)
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap();
        std::thread::sleep(Duration::from_millis(delay_ms));
        assert!(child.try_wait().unwrap().is_none(), "the embed must still be running after {delay_ms} ms");
        child.kill().unwrap();
        child.wait().unwrap();
        assert!(!out.exists(), "killed after {delay_ms} ms: {} exists", out.display());
    }
}

#[cfg(unix)]
#[test]
fn model_files_that_are_devices_fifos_or_huge_are_refused_quickly() {
    let start = Instant::now();
    // a link to /dev/zero used to be read until memory ran out; no bundle file may be a link
    let dir = copy_fixture("mix");
    std::fs::remove_file(dir.path().join("policy_0.onnx")).unwrap();
    std::os::unix::fs::symlink("/dev/zero", dir.path().join("policy_0.onnx")).unwrap();
    one_line_error(bin().arg("inspect").arg(dir.path()), "policy_0.onnx: refused: the model file is a symbolic link (to /dev/zero)");
    // a FIFO used to hang the reader forever
    let dir = copy_fixture("mix");
    std::fs::remove_file(dir.path().join("mixer.onnx")).unwrap();
    let made = std::process::Command::new("mkfifo").arg(dir.path().join("mixer.onnx")).status();
    if made.is_ok_and(|s| s.success()) {
        one_line_error(bin().arg("eval").arg(dir.path()), "this is a FIFO");
    }
    let dir = copy_fixture("mix");
    std::fs::remove_file(dir.path().join("manifest.json")).unwrap();
    std::os::unix::fs::symlink("/dev/zero", dir.path().join("manifest.json")).unwrap();
    one_line_error(bin().arg("inspect").arg(dir.path()), "manifest.json: refused: the manifest is a symbolic link (to /dev/zero)");
    // sizes are checked before reading: a sparse file of 257 MiB costs nothing to refuse
    let dir = copy_fixture("mix");
    std::fs::File::create(dir.path().join("encoder_0.onnx")).unwrap().set_len(mate_runtime::MAX_MODEL_BYTES + 1).unwrap();
    one_line_error(bin().arg("inspect").arg(dir.path()), "more than the limit of 268435456");
    let dir = copy_fixture("mix");
    std::fs::File::options()
        .append(true)
        .open(dir.path().join("manifest.json"))
        .unwrap()
        .set_len(mate_runtime::MAX_MANIFEST_BYTES + 1)
        .unwrap();
    one_line_error(bin().arg("inspect").arg(dir.path()), "more than the limit of 16777216");
    assert!(start.elapsed() < Duration::from_secs(30), "took {:?}", start.elapsed());
}

#[test]
fn counts_are_capped_before_allocation() {
    let mix = fixture("mix");
    one_line_error(bin().arg("eval").arg(&mix).args(["--episodes", "100000000"]), "--episodes must be between 1 and 65536");
    one_line_error(bin().arg("embed").arg(&mix).args(["--episodes", "0", "--out", "x.csv"]), "--episodes must be between 1");
    one_line_error(bin().arg("bench").arg(&mix).args(["--batch", "1000000"]), "--batch must be between 1 and 65536");
    one_line_error(bin().arg("bench").arg(&mix).args(["--steps", "100000000000"]), "--steps must be between 1 and 1000000");
    one_line_error(bin().args(["render", "--steps", "4000000000", "--out", "x.gif"]), "--steps must be between 1 and 10000");
}

#[test]
fn inspect_prints_what_each_model_says_of_itself() {
    // the committed team describes itself; the 3-D fixtures predate that and say so
    let team = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../models/lbf-8x8-2p-2f-mix-mate");
    bin().arg("inspect").arg(&team).arg("--no-load").assert().success().stdout(
        predicate::str::contains("manifest sha256 (without the models' hashes)")
            .and(predicate::str::contains("Agent 1's recurrent policy"))
            .and(predicate::str::contains("in obs: the agent's observation"))
            .and(predicate::str::contains("mate.role=encoder"))
            .and(predicate::str::contains("mate.agent=1"))
            .and(predicate::str::contains("mate.task=lbf-8x8-2p-2f")),
    );
    let out = bin().arg("inspect").arg(&team).args(["--no-load", "--json"]).output().unwrap();
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let hash = v["manifest_sha256"].as_str().unwrap();
    for f in v["files"].as_array().unwrap() {
        assert_eq!(f["metadata"]["mate.manifest_sha256"], hash, "{}", f["file"]);
        assert_eq!(f["metadata"]["mate.format_version"], "1");
    }
    bin()
        .arg("inspect")
        .arg(fixture("cen"))
        .arg("--no-load")
        .assert()
        .success()
        .stdout(predicate::str::contains("no description in the file"));
}
