//! `mate-rt` never writes into the bundle it reads: `embed --out` and `render --out` inside the
//! bundle folder (or the folder itself, however the path is spelled) end with exit code 2, one
//! line of error and the bundle byte for byte as it was, with no stray file. Outputs elsewhere
//! are written whole, as regular files; a destination that is a symbolic link is refused and
//! its target left alone.

use assert_cmd::Command;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Duration;

mod common;
use common::copy_fixture;

fn bin() -> Command {
    Command::cargo_bin("mate-rt").expect("binary built")
}

/// Every file of a folder and its bytes.
fn snapshot(dir: &Path) -> BTreeMap<PathBuf, Vec<u8>> {
    std::fs::read_dir(dir).unwrap().map(|e| e.unwrap().path()).map(|p| (p.clone(), std::fs::read(&p).unwrap())).collect()
}

/// Exit code 2 and one line on stderr holding every needle.
fn refused(cmd: &mut Command, needles: &[&str]) {
    let out = cmd.timeout(Duration::from_secs(60)).output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "stderr: {err}");
    assert_eq!(err.lines().count(), 1, "one line: {err}");
    assert!(err.starts_with("mate-rt: error:") && !err.contains("panicked"), "{err}");
    for needle in needles {
        assert!(err.contains(needle), "{needle:?} not in: {err}");
    }
}

fn embed(bundle: &Path, out: &Path) -> Command {
    let mut cmd = bin();
    cmd.arg("embed").arg(bundle).args(["--episodes", "1", "--backend", "native", "--out"]).arg(out);
    cmd
}

fn render(bundle: &Path, out: &Path) -> Command {
    let mut cmd = bin();
    cmd.args(["render", "--steps", "2", "--backend", "native", "--bundle"]).arg(bundle).arg("--out").arg(out);
    cmd
}

#[test]
fn embed_and_render_never_write_into_the_bundle() {
    let team = copy_fixture("mix");
    let dir = team.path().to_path_buf();
    let root = tempfile::tempdir().unwrap();
    let before = snapshot(&dir);
    #[cfg(unix)]
    std::os::unix::fs::symlink(&dir, root.path().join("link")).unwrap();
    let name = dir.file_name().unwrap();
    let mut outs = vec![
        dir.join("manifest.json"),
        dir.join("policy_0.onnx"),
        dir.join("embeddings.csv"),
        dir.join("sub/deeper/e.csv"),
        dir.parent().unwrap().join("other").join("..").join(name).join("manifest.json"),
        dir.clone(),
    ];
    #[cfg(unix)]
    outs.push(root.path().join("link/manifest.json"));
    for out in &outs {
        refused(&mut embed(&dir, out), &["inside the bundle folder", &dir.display().to_string()]);
        let gif = if *out == dir { dir.clone() } else { out.with_extension("gif") };
        refused(&mut render(&dir, &gif), &["inside the bundle folder"]);
        assert_eq!(snapshot(&dir), before, "{} changed the bundle", out.display());
    }
    assert!(!dir.join("sub").exists(), "no folder is created inside the bundle");
    // the bundle named through a link, the output through the real path
    #[cfg(unix)]
    {
        refused(&mut embed(&root.path().join("link"), &dir.join("manifest.json")), &["inside the bundle folder"]);
        assert_eq!(snapshot(&dir), before);
    }
    // the bundle still works, and outputs beside it are written
    let out = root.path().join("embeddings.csv");
    embed(&dir, &out).timeout(Duration::from_secs(60)).assert().success();
    assert!(std::fs::read_to_string(&out).unwrap().starts_with("episode,step,agent"));
    let gif = root.path().join("team.gif");
    render(&dir, &gif).timeout(Duration::from_secs(60)).assert().success();
    assert!(std::fs::read(&gif).unwrap().starts_with(b"GIF89a"));
    assert_eq!(snapshot(&dir), before);
}

#[cfg(unix)]
#[test]
fn an_output_that_is_a_symbolic_link_is_refused_and_its_target_kept() {
    let team = copy_fixture("mix");
    let dir = team.path();
    let root = tempfile::tempdir().unwrap();
    let target = root.path().join("precious.txt");
    std::fs::write(&target, "keep me").unwrap();
    let link = root.path().join("out.csv");
    std::os::unix::fs::symlink(&target, &link).unwrap();
    refused(&mut embed(dir, &link), &["out.csv exists and is a symbolic link"]);
    let gif = root.path().join("out.gif");
    std::os::unix::fs::symlink(&target, &gif).unwrap();
    refused(bin().args(["render", "--task", "lbf-8x8-2p-2f", "--steps", "2", "--out"]).arg(&gif), &["is a symbolic link"]);
    assert_eq!(std::fs::read_to_string(&target).unwrap(), "keep me");
    assert!(std::fs::symlink_metadata(&link).unwrap().file_type().is_symlink());
}
