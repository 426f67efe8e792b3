//! `mate-rt` on format-version-2 bundles (`SHA256SUMS` beside a manifest without model hashes),
//! built from the version-1 fixtures: they evaluate like the originals, `inspect` says which
//! version it read, and a damaged checksum file is a one-line error naming the file and line.

use assert_cmd::Command;
use predicates::prelude::*;
use std::path::Path;

mod common;
use common::{copy_fixture, fixture};

fn bin() -> Command {
    Command::cargo_bin("mate-rt").expect("binary built")
}

/// Rewrite the bundle in `dir` as format version 2.
fn to_v2(dir: &Path) {
    let path = dir.join("manifest.json");
    let mut v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    v["format_version"] = 2.into();
    let mut files = Vec::new();
    for m in v["models"].as_array_mut().unwrap() {
        m.as_object_mut().unwrap().remove("sha256");
        files.push(m["file"].as_str().unwrap().to_string());
    }
    std::fs::write(&path, serde_json::to_string_pretty(&v).unwrap()).unwrap();
    files.sort();
    let sums: String = files.iter().map(|f| format!("{}  {f}\n", mate_runtime::sha256_file(&dir.join(f)).unwrap())).collect();
    std::fs::write(dir.join("SHA256SUMS"), sums).unwrap();
}

#[test]
fn a_version_2_bundle_evaluates_like_its_version_1_original() {
    let dir = copy_fixture("cen");
    to_v2(dir.path());
    let eval = |bundle: &Path| {
        let out = bin().arg("eval").arg(bundle).args(["--episodes", "3", "--seed", "2", "--greedy", "--json"]).output().unwrap();
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        serde_json::from_slice::<serde_json::Value>(&out.stdout).unwrap()["returns"].clone()
    };
    assert_eq!(eval(dir.path()), eval(&fixture("cen")));
}

#[test]
fn inspect_prints_the_format_version() {
    let dir = copy_fixture("mix");
    to_v2(dir.path());
    let manifest_hash = mate_runtime::sha256_file(&dir.path().join("manifest.json")).unwrap();
    bin().arg("inspect").arg(dir.path()).assert().success().stdout(
        predicate::str::contains("format mate-team-bundle version 2 (model hashes in SHA256SUMS)")
            .and(predicate::str::contains(format!("manifest sha256 (of manifest.json's bytes) {manifest_hash}")))
            .and(predicate::str::contains("every model loads")),
    );
    let out = bin().arg("inspect").arg(dir.path()).args(["--no-load", "--json"]).output().unwrap();
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!((v["format_version"].as_u64(), v["manifest_sha256"].as_str()), (Some(2), Some(manifest_hash.as_str())));
    bin()
        .arg("inspect")
        .arg(fixture("ind"))
        .arg("--no-load")
        .assert()
        .success()
        .stdout(predicate::str::contains("format mate-team-bundle version 1 (legacy: model hashes in the manifest)"));
}

#[test]
fn a_damaged_checksum_file_is_a_one_line_error() {
    let dir = copy_fixture("ind");
    to_v2(dir.path());
    let sums = dir.path().join("SHA256SUMS");
    let text = std::fs::read_to_string(&sums).unwrap();
    std::fs::write(&sums, text.replacen("  ", " ", 2)).unwrap();
    let out = bin().arg("eval").arg(dir.path()).output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert_eq!(err.lines().count(), 1, "{err}");
    assert!(err.contains("SHA256SUMS:1: invalid checksum file") && !err.contains("panicked"), "{err}");
}
