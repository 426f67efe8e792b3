//! Helpers shared by the `mate-rt` integration tests: the committed tiny team bundles.

use std::path::{Path, PathBuf};

/// A committed tiny team bundle (`tests/fixtures/tiny_bundle/<name>`).
pub fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../tests/fixtures/tiny_bundle").join(name)
}

/// A copy of a tiny bundle in a fresh temporary folder, for tests that edit or damage it.
pub fn copy_fixture(name: &str) -> tempfile::TempDir {
    let dir = tempfile::tempdir().unwrap();
    for entry in std::fs::read_dir(fixture(name)).unwrap() {
        let p = entry.unwrap().path();
        std::fs::copy(&p, dir.path().join(p.file_name().unwrap())).unwrap();
    }
    dir
}
