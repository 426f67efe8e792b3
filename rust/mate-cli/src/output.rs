//! Files `mate-rt` writes, written atomically: into a temporary file in the destination's
//! folder, flushed and fsynced, then renamed over the destination (and the folder fsynced). A
//! run that is killed or fails leaves the old file, or none, never a truncated one; the
//! temporary file is removed on every error path that returns. The destination must be a
//! regular file or absent: a device (`/dev/full`), folder, FIFO or symlink is refused, both
//! before the work starts and again just before the rename.

use anyhow::{bail, Context, Result};
use mate_envs::Frame;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

/// Refuse a destination that exists and is not a regular file.
pub fn check_destination(dest: &Path) -> Result<()> {
    match std::fs::symlink_metadata(dest) {
        Ok(meta) if meta.file_type().is_file() => Ok(()),
        Ok(meta) => {
            let kind = if meta.file_type().is_dir() {
                "a folder"
            } else if meta.file_type().is_symlink() {
                "a symbolic link"
            } else {
                "not a regular file (a device, FIFO or socket)"
            };
            bail!("{} exists and is {kind}; refusing to replace it (give a path to a regular file)", dest.display())
        }
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(()),
        Err(e) => Err(e).with_context(|| format!("cannot check {}", dest.display())),
    }
}

/// A file being written to a temporary name next to its destination.
pub struct AtomicFile {
    dest: PathBuf,
    writer: BufWriter<tempfile::NamedTempFile>,
}

impl AtomicFile {
    /// Start writing `dest` (its folder is created if missing).
    pub fn create(dest: &Path) -> Result<AtomicFile> {
        check_destination(dest)?;
        let dir = match dest.parent().filter(|p| !p.as_os_str().is_empty()) {
            Some(dir) => {
                std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
                dir.to_path_buf()
            }
            None => PathBuf::from("."),
        };
        let name = dest.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
        remove_stale(&dir, &name);
        let tmp = tempfile::Builder::new()
            .prefix(&format!(".{name}."))
            .suffix(".tmp")
            .tempfile_in(&dir)
            .with_context(|| format!("cannot create a temporary file in {}", dir.display()))?;
        Ok(AtomicFile { dest: dest.to_path_buf(), writer: BufWriter::new(tmp) })
    }

    /// The buffered writer into the temporary file.
    pub fn writer(&mut self) -> &mut BufWriter<tempfile::NamedTempFile> {
        &mut self.writer
    }

    /// Flush, fsync, and rename over the destination.
    pub fn commit(self) -> Result<()> {
        let dest = self.dest;
        let what = || format!("cannot write {}", dest.display());
        let tmp = self.writer.into_inner().map_err(|e| e.into_error()).with_context(what)?;
        tmp.as_file().sync_all().with_context(what)?;
        set_readable(&tmp, &dest);
        check_destination(&dest)?;
        tmp.persist(&dest).map_err(|e| e.error).with_context(|| format!("cannot rename the finished file to {}", dest.display()))?;
        if let Some(dir) = dest.parent().filter(|p| !p.as_os_str().is_empty()) {
            // the rename itself is durable once the folder is synced; a failure here loses nothing
            if let Ok(d) = std::fs::File::open(dir) {
                let _ = d.sync_all();
            }
        }
        Ok(())
    }
}

/// Temporary files older than this are left over from a killed run, not from one in progress.
const STALE: std::time::Duration = std::time::Duration::from_secs(3600);

/// Remove the temporary files of killed runs for the same destination (`.NAME.*.tmp`, over an hour old).
fn remove_stale(dir: &Path, name: &str) {
    let Ok(entries) = std::fs::read_dir(dir) else { return };
    let prefix = format!(".{name}.");
    for entry in entries.flatten() {
        let file_name = entry.file_name().to_string_lossy().into_owned();
        if !(file_name.starts_with(&prefix) && file_name.ends_with(".tmp")) {
            continue;
        }
        let old = entry.metadata().ok().filter(|m| m.is_file()).and_then(|m| m.modified().ok()).and_then(|t| t.elapsed().ok());
        if old.is_some_and(|age| age > STALE) {
            let _ = std::fs::remove_file(entry.path());
        }
    }
}

/// Temporary files are created private (0600); give the result the permissions of the file it
/// replaces, or the usual 0644.
fn set_readable(tmp: &tempfile::NamedTempFile, dest: &Path) {
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        let mode = std::fs::metadata(dest).map(|m| m.permissions().mode() & 0o7777).unwrap_or(0o644);
        let _ = tmp.as_file().set_permissions(std::fs::Permissions::from_mode(mode));
    }
    #[cfg(not(unix))]
    let _ = (tmp, dest);
}

/// Encode `frames` as an endlessly looping GIF, `delay_cs` hundredths of a second per frame
/// (the encoder of `mate_envs::render`, into the caller's writer).
pub fn write_gif(out: impl Write, frames: &[Frame], delay_cs: u16) -> Result<()> {
    mate_envs::render::encode_gif(out, frames, delay_cs).map_err(anyhow::Error::msg)
}

/// Whether `err` comes from writing into a closed pipe (`mate-rt tasks | head -1`).
pub fn is_broken_pipe(err: &anyhow::Error) -> bool {
    err.chain().any(|e| e.downcast_ref::<std::io::Error>().is_some_and(|io| io.kind() == std::io::ErrorKind::BrokenPipe))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn commit_replaces_only_regular_files_and_drop_leaves_nothing() {
        let dir = tempfile::tempdir().unwrap();
        let dest = dir.path().join("sub/out.csv");
        let mut f = AtomicFile::create(&dest).unwrap();
        writeln!(f.writer(), "a,b").unwrap();
        assert!(!dest.exists(), "nothing appears before the commit");
        f.commit().unwrap();
        assert_eq!(std::fs::read_to_string(&dest).unwrap(), "a,b\n");
        // an abandoned write leaves the old file and no temporary file
        let mut f = AtomicFile::create(&dest).unwrap();
        writeln!(f.writer(), "half").unwrap();
        drop(f);
        assert_eq!(std::fs::read_to_string(&dest).unwrap(), "a,b\n");
        assert_eq!(std::fs::read_dir(dest.parent().unwrap()).unwrap().count(), 1);
        // folders and devices are refused
        let err = AtomicFile::create(dir.path()).err().unwrap().to_string();
        assert!(err.contains("a folder"), "{err}");
        #[cfg(unix)]
        {
            let err = check_destination(Path::new("/dev/null")).unwrap_err().to_string();
            assert!(err.contains("not a regular file"), "{err}");
        }
    }
}
