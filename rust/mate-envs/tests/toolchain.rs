//! One Rust version, stated in two files that cannot refer to each other: the pinned toolchain
//! (`rust-toolchain.toml`, what every build and test runs) and the workspace's `rust-version`
//! (`Cargo.toml`, the minimum the crates claim). The pinned toolchain is the oldest one tested, so
//! the two must be the same release, and every crate must inherit the workspace's value.
//!
//! (It lives in `mate-envs` because this crate already depends on `toml`.)

use std::path::{Path, PathBuf};

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

fn read_toml(path: &Path) -> toml::Table {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    text.parse().unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// `major.minor` of a version such as `1.95` or `1.95.0`.
fn major_minor(v: &str) -> String {
    v.split('.').take(2).collect::<Vec<_>>().join(".")
}

#[test]
fn the_pinned_toolchain_is_the_workspace_rust_version() {
    let toolchain = read_toml(&root().join("rust-toolchain.toml"));
    let channel = toolchain["toolchain"]["channel"].as_str().expect("rust-toolchain.toml: toolchain.channel is a string");
    let workspace = read_toml(&root().join("Cargo.toml"));
    let msrv = workspace["workspace"]["package"]["rust-version"].as_str().expect("Cargo.toml: workspace.package.rust-version");
    assert!(
        channel.split('.').count() == 3 && channel.split('.').all(|p| p.parse::<u32>().is_ok()),
        "rust-toolchain.toml pins {channel:?}; pin a release (x.y.z) so that the version is one fact"
    );
    assert_eq!(
        major_minor(channel),
        major_minor(msrv),
        "rust-toolchain.toml pins {channel}, Cargo.toml says rust-version {msrv}: change both together"
    );
}

#[test]
fn every_crate_inherits_the_workspace_rust_version() {
    let crates = std::fs::read_dir(root().join("rust")).unwrap();
    let mut seen = 0;
    for entry in crates {
        let manifest = entry.unwrap().path().join("Cargo.toml");
        if !manifest.is_file() {
            continue;
        }
        let package = read_toml(&manifest)["package"].clone();
        let inherited = package.get("rust-version").and_then(|v| v.get("workspace")).and_then(toml::Value::as_bool);
        assert_eq!(inherited, Some(true), "{}: write `rust-version.workspace = true`", manifest.display());
        seen += 1;
    }
    assert!(seen >= 4, "found {seen} crates under rust/");
}
