//! A bundle is the files in its folder: a manifest, checksum file or model file that is a
//! symbolic link (to a file outside the folder, or even to one inside it) is refused with
//! [`RuntimeError::NotInBundle`] naming the file, when the bundle is opened and again when a
//! backend loads the models. The folder itself may be reached through a link.
#![cfg(unix)]

use mate_runtime::{ActionSelection, Backend, Bundle, RuntimeError, Team};
use serde_json::Value;
use std::os::unix::fs::symlink;
use std::path::{Path, PathBuf};

fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../tests/fixtures/tiny_bundle").join(name)
}

fn copy_into(name: &str, dir: &Path) {
    std::fs::create_dir_all(dir).unwrap();
    for entry in std::fs::read_dir(fixture(name)).unwrap() {
        let p = entry.unwrap().path();
        std::fs::copy(&p, dir.join(p.file_name().unwrap())).unwrap();
    }
}

/// The fixture rewritten as format version 2 (hashes in `SHA256SUMS`), in `dir`.
fn copy_v2_into(name: &str, dir: &Path) {
    copy_into(name, dir);
    let path = dir.join("manifest.json");
    let mut v: Value = serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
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

/// Move `dir/name` to `elsewhere/name` and leave a symbolic link to it in its place: the same
/// bytes, so every hash still matches.
fn link_out(dir: &Path, name: &str, elsewhere: &Path) -> PathBuf {
    std::fs::create_dir_all(elsewhere).unwrap();
    let target = elsewhere.join(name);
    std::fs::rename(dir.join(name), &target).unwrap();
    symlink(&target, dir.join(name)).unwrap();
    target
}

fn assert_refused(err: RuntimeError, file: &str) {
    let msg = err.to_string();
    assert!(matches!(err, RuntimeError::NotInBundle { .. }), "{msg}");
    assert!(msg.contains(file) && msg.contains("symbolic link") && msg.contains("replace the link with a copy"), "{msg}");
}

#[test]
fn a_linked_manifest_is_refused() {
    let root = tempfile::tempdir().unwrap();
    let dir = root.path().join("team");
    copy_into("mix", &dir);
    link_out(&dir, "manifest.json", &root.path().join("elsewhere"));
    assert_refused(Bundle::open(&dir).unwrap_err(), "team/manifest.json");
}

#[test]
fn a_linked_checksum_file_is_refused() {
    let root = tempfile::tempdir().unwrap();
    let dir = root.path().join("team");
    copy_v2_into("ind", &dir);
    Bundle::open(&dir).unwrap();
    link_out(&dir, "SHA256SUMS", &root.path().join("elsewhere"));
    assert_refused(Bundle::open(&dir).unwrap_err(), "team/SHA256SUMS");
}

#[test]
fn a_linked_model_file_is_refused_inside_or_outside_the_folder() {
    for v2 in [false, true] {
        let root = tempfile::tempdir().unwrap();
        let dir = root.path().join("team");
        if v2 {
            copy_v2_into("mix", &dir);
        } else {
            copy_into("mix", &dir);
        }
        link_out(&dir, "policy_1.onnx", &root.path().join("elsewhere"));
        assert_refused(Bundle::open(&dir).unwrap_err(), "team/policy_1.onnx");

        // a link to a file of the bundle folder itself is still a link
        let dir = root.path().join("team2");
        if v2 {
            copy_v2_into("mix", &dir);
        } else {
            copy_into("mix", &dir);
        }
        std::fs::rename(dir.join("mixer.onnx"), dir.join("mixer.copy")).unwrap();
        symlink("mixer.copy", dir.join("mixer.onnx")).unwrap();
        assert_refused(Bundle::open(&dir).unwrap_err(), "team2/mixer.onnx");
    }
}

#[test]
fn a_model_file_swapped_for_a_link_after_open_is_refused_by_both_backends() {
    let root = tempfile::tempdir().unwrap();
    let dir = root.path().join("team");
    copy_into("cen", &dir);
    let bundle = Bundle::open(&dir).unwrap();
    link_out(&dir, "encoder.onnx", &root.path().join("elsewhere"));
    for backend in Backend::ALL {
        let err = Team::load_with(&bundle, 1, ActionSelection::Greedy, backend).unwrap_err();
        assert_refused(err, "team/encoder.onnx");
    }
    let entry = bundle.manifest().models.iter().find(|e| e.file == "encoder.onnx").unwrap().clone();
    assert_refused(bundle.model_info(&entry).unwrap_err(), "team/encoder.onnx");
}

#[test]
fn a_bundle_folder_reached_through_a_link_loads_on_both_backends() {
    let root = tempfile::tempdir().unwrap();
    let dir = root.path().join("team");
    copy_v2_into("mix", &dir);
    let link = root.path().join("latest");
    symlink(&dir, &link).unwrap();
    let bundle = Bundle::open(&link).unwrap();
    let m = bundle.manifest().clone();
    for backend in Backend::ALL {
        let mut team = Team::load_with(&bundle, 1, ActionSelection::Greedy, backend).unwrap();
        let mut actions = vec![0i64; m.n_agents];
        team.act(&vec![0.25f32; m.n_agents * m.obs_dim], &mut actions).unwrap();
    }
}
