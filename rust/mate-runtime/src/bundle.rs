//! A bundle folder on disk: its manifest, its model files and their hashes, and the checks
//! every read of them makes (a regular file of the folder itself, not a symbolic link, under a
//! size cap, with the recorded SHA-256).
//!
//! Two format versions are read (`models/README.md`):
//!
//! - **version 2** (what `mate export` writes): the model entries carry no hash; `SHA256SUMS`
//!   beside the manifest lists one `<sha256>  <file>` line per model file, and every model's
//!   `mate.manifest_sha256` is the SHA-256 of `manifest.json`'s exact bytes;
//! - **version 1** (legacy): each model entry carries its file's `sha256`, and the models'
//!   `mate.manifest_sha256` (a hash of Python's canonical JSON of the manifest) is only required
//!   to be the same in every model that carries one.

use crate::check;
use crate::contract::{contract, keys};
use crate::error::{Result, RuntimeError};
use crate::manifest::{Manifest, ModelEntry, FORMAT_V1};
use crate::onnx::{self, ModelInfo};
use sha2::{Digest, Sha256};
use std::collections::BTreeMap;
use std::io::Read;
use std::path::{Path, PathBuf};

/// Largest `manifest.json` (and `SHA256SUMS`) read (bytes); real ones are a few KiB.
pub const MAX_MANIFEST_BYTES: u64 = 16 << 20;
/// Largest model file read (bytes). Exported models are a few hundred KiB; the cap keeps a
/// hostile file (a link to `/dev/zero`, a huge sparse file) from being read into memory.
pub const MAX_MODEL_BYTES: u64 = 256 << 20;

/// A bundle folder whose manifest was read and validated and whose model files match their
/// recorded hashes. Opening one needs no ONNX Runtime; [`crate::Team::load`] builds the models.
#[derive(Debug, Clone)]
pub struct Bundle {
    dir: PathBuf,
    manifest: Manifest,
    /// Lower-case hex SHA-256 of every model file, by file name.
    hashes: BTreeMap<String, String>,
    /// Where `hashes` came from, for messages: `the manifest's` or `SHA256SUMS's`.
    recorded_in: String,
    manifest_sha256: String,
    /// Version 1 only: the hash is the one the models carry (not computed here).
    legacy_hash: bool,
}

/// A model file of a bundle, read, re-hashed, decoded and passed through [`check::check_file`].
pub(crate) struct CheckedModel {
    pub(crate) path: PathBuf,
    pub(crate) bytes: Vec<u8>,
    pub(crate) proto: onnx::pb::ModelProto,
}

impl Bundle {
    /// Read `dir/manifest.json`, validate it against the contract, and verify every model's
    /// SHA-256: against `SHA256SUMS` (version 2) or the manifest's entries (version 1).
    pub fn open(dir: impl AsRef<Path>) -> Result<Bundle> {
        let dir = dir.as_ref().to_path_buf();
        let c = contract();
        let path = dir.join(&c.manifest_file);
        let bytes = read_bundle_file(&dir, &c.manifest_file, MAX_MANIFEST_BYTES, "manifest")?;
        let bad = |message: String| RuntimeError::Manifest { path: path.clone(), message };
        let manifest: Manifest = serde_json::from_slice(&bytes).map_err(|e| bad(e.to_string()))?;
        manifest.validate(&path)?;
        let bytes_sha256 = sha256_hex(&bytes);
        let (hashes, recorded_in) = if manifest.format_version == FORMAT_V1 {
            let hashes = manifest.models.iter().map(|m| (m.file.clone(), m.sha256.clone().unwrap_or_default().to_ascii_lowercase()));
            (hashes.collect(), "the manifest's".to_string())
        } else {
            (read_checksums(&dir, &c.checksums_file, &manifest)?, format!("{}'s", c.checksums_file))
        };
        let mut bundle = Bundle { dir, manifest, hashes, recorded_in, manifest_sha256: bytes_sha256, legacy_hash: false };
        let mut carried = None;
        for m in &bundle.manifest.models {
            let bytes = bundle.read_verified(m)?;
            if bundle.manifest.format_version == FORMAT_V1 && carried.is_none() {
                // a file that does not decode is the loader's to report; here it carries nothing
                carried = onnx::decode(&bytes).ok().and_then(|p| ModelInfo::of(&p).get(keys::MANIFEST_SHA256).map(str::to_string));
            }
        }
        if let Some(hash) = carried {
            bundle.manifest_sha256 = hash;
            bundle.legacy_hash = true;
        }
        Ok(bundle)
    }

    /// The bundle folder.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// The validated manifest.
    pub fn manifest(&self) -> &Manifest {
        &self.manifest
    }

    /// The manifest hash every self-describing model must carry (`mate.manifest_sha256`).
    ///
    /// Version 2: the SHA-256 of `manifest.json`'s exact bytes. Version 1 (legacy): the value
    /// the first self-describing model (in manifest order) carries, so that every other must
    /// carry the same; the SHA-256 of the manifest's bytes when no model describes itself.
    pub fn manifest_sha256(&self) -> &str {
        &self.manifest_sha256
    }

    /// What [`Bundle::manifest_sha256`] is a hash of, for people: `of manifest.json's bytes`,
    /// or, for a version-1 bundle whose models describe themselves, `without the models' hashes`
    /// (Python's canonical JSON of the manifest less the entries' `sha256`, taken on trust).
    pub fn manifest_sha256_of(&self) -> String {
        if self.legacy_hash {
            "without the models' hashes".to_string()
        } else {
            format!("of {}'s bytes", contract().manifest_file)
        }
    }

    /// The recorded lower-case hex SHA-256 of a model file of this bundle.
    pub fn sha256(&self, entry: &ModelEntry) -> &str {
        self.hashes.get(&entry.file).map_or("", String::as_str)
    }

    /// Path of a model file.
    pub fn file(&self, entry: &ModelEntry) -> PathBuf {
        self.dir.join(&entry.file)
    }

    /// The description a model file carries of itself (doc strings, `metadata_props`), read
    /// from the file without loading it in either backend, after the checks every load makes
    /// (hash, opset, no NaN weights, its metadata against the manifest).
    pub fn model_info(&self, entry: &ModelEntry) -> Result<ModelInfo> {
        Ok(ModelInfo::of(&self.read_model(entry)?.proto))
    }

    /// Check that the team fits an environment with these sizes (`target` names it in errors).
    pub fn check_fits(&self, target: &str, n_agents: usize, obs_dim: usize, n_actions: usize) -> Result<()> {
        let m = &self.manifest;
        let mut problems = Vec::new();
        for (what, bundle, env) in
            [("agents", m.n_agents, n_agents), ("observation size", m.obs_dim, obs_dim), ("actions", m.n_actions, n_actions)]
        {
            if bundle != env {
                problems.push(format!("{what}: bundle {bundle}, {target} {env}"));
            }
        }
        if problems.is_empty() {
            Ok(())
        } else {
            Err(RuntimeError::DoesNotFit { bundle: self.dir.clone(), target: target.into(), message: problems.join("; ") })
        }
    }

    /// Read a model file (a regular file, size-capped) and check that it has its recorded SHA-256.
    fn read_verified(&self, entry: &ModelEntry) -> Result<Vec<u8>> {
        let path = self.file(entry);
        let bytes = read_bundle_file(&self.dir, &entry.file, MAX_MODEL_BYTES, "model file")?;
        let actual = sha256_hex(&bytes);
        let expected = self.sha256(entry);
        if actual != expected {
            return Err(RuntimeError::HashMismatch { path, recorded_in: self.recorded_in.clone(), expected: expected.into(), actual });
        }
        Ok(bytes)
    }

    /// Read a model file once more (it must still have its recorded hash), decode it and pass
    /// [`check::check_file`]: what both backends build from.
    pub(crate) fn read_model(&self, entry: &ModelEntry) -> Result<CheckedModel> {
        let bytes = self.read_verified(entry)?;
        let path = self.file(entry);
        let proto = onnx::decode(&bytes).map_err(|message| RuntimeError::Model { path: path.clone(), message })?;
        let source = if self.legacy_hash { "the bundle's first self-describing model carries" } else { "the manifest gives" };
        check::check_file(&self.manifest, (&self.manifest_sha256, source), entry, &path, &proto)?;
        Ok(CheckedModel { path, bytes, proto })
    }
}

/// Parse `SHA256SUMS` (`sha256sum` text format, strictly): one line per model file of the
/// manifest, `<64 lower-case hex><two spaces><file name>\n`, sorted by file name, no other
/// lines. Returns the hashes by file name.
fn read_checksums(dir: &Path, name: &str, manifest: &Manifest) -> Result<BTreeMap<String, String>> {
    let path = &dir.join(name);
    let bytes = read_bundle_file(dir, name, MAX_MANIFEST_BYTES, "checksum file")?;
    let fail = |line: Option<usize>, message: String| RuntimeError::Checksums { path: path.to_path_buf(), line, message };
    let text = std::str::from_utf8(&bytes).map_err(|e| fail(None, format!("not UTF-8 text ({e})")))?;
    let files: std::collections::BTreeSet<&str> = manifest.models.iter().map(|m| m.file.as_str()).collect();
    let mut hashes = BTreeMap::new();
    let mut previous: Option<&str> = None;
    let mut rest = text;
    let mut n = 0;
    while !rest.is_empty() {
        n += 1;
        let Some((line, after)) = rest.split_once('\n') else {
            return Err(fail(Some(n), "the last line does not end with a newline".into()));
        };
        rest = after;
        let Some((hash, file)) = line.split_once("  ") else {
            return Err(fail(Some(n), format!("{line:?} is not `<sha256>  <file name>` (two spaces)")));
        };
        if hash.len() != 64 || !hash.bytes().all(|b| b.is_ascii_digit() || (b'a'..=b'f').contains(&b)) {
            return Err(fail(Some(n), format!("{hash:?} is not 64 lower-case hex digits")));
        }
        if !files.contains(file) {
            return Err(fail(Some(n), format!("{file:?} is not a model file of the manifest")));
        }
        if hashes.contains_key(file) {
            return Err(fail(Some(n), format!("{file:?} is listed twice")));
        }
        if let Some(before) = previous.filter(|&p| p > file) {
            return Err(fail(Some(n), format!("{file:?} comes after {before:?}: lines must be sorted by file name")));
        }
        previous = Some(file);
        hashes.insert(file.to_string(), hash.to_string());
    }
    if let Some(missing) = files.iter().find(|f| !hashes.contains_key(**f)) {
        return Err(fail(None, format!("no line for the model file {missing:?}")));
    }
    Ok(hashes)
}

/// Lower-case hex SHA-256 of bytes.
pub(crate) fn sha256_hex(bytes: &[u8]) -> String {
    Sha256::digest(bytes).iter().map(|b| format!("{b:02x}")).collect()
}

/// Lower-case hex SHA-256 of a file: a regular file of at most [`MAX_MODEL_BYTES`].
pub fn sha256_file(path: &Path) -> Result<String> {
    Ok(sha256_hex(&read_capped(path, MAX_MODEL_BYTES, "model file", false)?))
}

/// Read file `name` of the bundle folder `dir` ([`read_capped`]), which must be the folder's
/// own file: not a symbolic link (to a file elsewhere, or even to another file of the bundle),
/// and resolving inside the folder. What a bundle holds is then exactly what its folder holds:
/// its hashes vouch for the files there, and copying or archiving the folder copies the team.
/// The folder itself may be reached through a link.
fn read_bundle_file(dir: &Path, name: &str, limit: u64, what: &str) -> Result<Vec<u8>> {
    let path = dir.join(name);
    let io = |source: std::io::Error| RuntimeError::Io { path: path.clone(), source };
    let refuse = |message: String| RuntimeError::NotInBundle { path: path.clone(), message };
    if std::fs::symlink_metadata(&path).map_err(io)?.file_type().is_symlink() {
        let target = std::fs::read_link(&path).map(|t| format!(" (to {})", t.display())).unwrap_or_default();
        return Err(refuse(format!(
            "the {what} is a symbolic link{target}; every file of a bundle must be a regular file inside the bundle folder: replace the link with a copy of the file"
        )));
    }
    // `name` is one plain file name (the manifest's validation, the contract's file names), so
    // this holds unless a folder on the way was swapped; checked all the same
    let folder = std::fs::canonicalize(dir).map_err(|source| RuntimeError::Io { path: dir.to_path_buf(), source })?;
    let resolved = std::fs::canonicalize(&path).map_err(io)?;
    if !resolved.starts_with(&folder) {
        return Err(refuse(format!(
            "the {what} resolves to {}, outside the bundle folder {}; copy the file into the bundle folder",
            resolved.display(),
            folder.display()
        )));
    }
    // opened without following a link, so a file swapped for one since the check is refused too
    read_capped(&path, limit, what, true)
}

/// Read a whole file that must be a regular file of at most `limit` bytes.
///
/// The type is checked before opening (a FIFO would block `open`, a device could be endless),
/// opened without blocking where the platform allows (and, with `no_follow`, without following
/// a symbolic link), checked again on the open handle (the path may have been swapped), and at
/// most `limit + 1` bytes are read.
fn read_capped(path: &Path, limit: u64, what: &str, no_follow: bool) -> Result<Vec<u8>> {
    let io = |source: std::io::Error| RuntimeError::Io { path: path.to_path_buf(), source };
    let refuse = |message: String| RuntimeError::Io { path: path.to_path_buf(), source: std::io::Error::other(message) };
    let meta = std::fs::metadata(path).map_err(io)?;
    if !meta.is_file() {
        return Err(refuse(format!("the {what} must be a regular file, this is {}", file_kind(&meta))));
    }
    if meta.len() > limit {
        return Err(refuse(format!("the {what} is {} bytes, more than the limit of {limit}", meta.len())));
    }
    let mut options = std::fs::OpenOptions::new();
    options.read(true);
    #[cfg(unix)]
    {
        use std::os::unix::fs::OpenOptionsExt;
        options.custom_flags(libc::O_NONBLOCK | if no_follow { libc::O_NOFOLLOW } else { 0 });
    }
    #[cfg(not(unix))]
    let _ = no_follow;
    let file = options.open(path).map_err(io)?;
    let meta = file.metadata().map_err(io)?;
    if !meta.is_file() {
        return Err(refuse(format!("the {what} must be a regular file, this is {}", file_kind(&meta))));
    }
    let mut bytes = Vec::with_capacity(meta.len().min(limit) as usize);
    file.take(limit + 1).read_to_end(&mut bytes).map_err(io)?;
    if bytes.len() as u64 > limit {
        return Err(refuse(format!("the {what} is larger than the limit of {limit} bytes")));
    }
    Ok(bytes)
}

fn file_kind(meta: &std::fs::Metadata) -> &'static str {
    let t = meta.file_type();
    #[cfg(unix)]
    {
        use std::os::unix::fs::FileTypeExt;
        if t.is_fifo() {
            return "a FIFO";
        }
        if t.is_char_device() || t.is_block_device() {
            return "a device";
        }
        if t.is_socket() {
            return "a socket";
        }
    }
    if t.is_dir() {
        "a folder"
    } else {
        "not a regular file"
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reads_are_capped_and_regular_files_only() {
        let dir = tempfile::tempdir().unwrap();
        let f = dir.path().join("m.onnx");
        std::fs::write(&f, [1u8; 100]).unwrap();
        assert_eq!(read_capped(&f, 100, "model", false).unwrap().len(), 100);
        let err = read_capped(&f, 99, "model", false).unwrap_err().to_string();
        assert!(err.contains("100 bytes, more than the limit of 99"), "{err}");
        let err = read_capped(dir.path(), 99, "model", false).unwrap_err().to_string();
        assert!(err.contains("a folder"), "{err}");
        #[cfg(unix)]
        {
            let link = dir.path().join("zero.onnx");
            std::os::unix::fs::symlink("/dev/zero", &link).unwrap();
            let err = read_capped(&link, MAX_MODEL_BYTES, "model", false).unwrap_err().to_string();
            assert!(err.contains("a device"), "{err}");
        }
    }
}
