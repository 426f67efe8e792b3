//! Integration tests of the `mate-rt` binary.

use assert_cmd::Command;
use predicates::prelude::*;

fn bin() -> Command {
    Command::cargo_bin("mate-rt").expect("binary built")
}

#[test]
fn tasks_lists_the_registry() {
    bin()
        .arg("tasks")
        .assert()
        .success()
        .stdout(predicate::str::contains("rware-tiny-2ag").and(predicate::str::contains("mpe-navigation-pen50")));
}

#[test]
fn render_writes_a_gif_for_every_family() {
    let dir = tempfile::tempdir().unwrap();
    for task in ["rware-tiny-2ag", "lbf-8x8-2p-2f", "bpush-small-2ag", "mpe-navigation-pen1"] {
        let out = dir.path().join(format!("{task}.gif"));
        bin()
            .args(["render", "--task", task, "--steps", "5", "--text", "--out"])
            .arg(&out)
            .assert()
            .success()
            .stdout(predicate::str::contains("wrote"));
        let bytes = std::fs::read(&out).unwrap();
        assert!(bytes.starts_with(b"GIF89a"), "{task}");
    }
}

#[test]
fn bad_input_exits_2_with_a_message() {
    bin()
        .args(["render", "--task", "nope"])
        .assert()
        .code(2)
        .stderr(predicate::str::contains("unknown task id").and(predicate::str::contains("rware-tiny-2ag")));
    bin().args(["render", "--task", "rware-tiny-2ag", "--variant", "8"]).assert().code(2).stderr(predicate::str::contains("variant 8"));
    bin().args(["--tasks-file", "/nonexistent.toml", "tasks"]).assert().code(2).stderr(predicate::str::contains("cannot read"));
}
