//! Files `mate-rt` writes, written atomically: into a temporary file in the destination's
//! folder, flushed and fsynced, then renamed over the destination (and the folder fsynced). A
//! run that is killed or fails leaves the old file, or none, never a truncated one; the
//! temporary file is removed on every error path that returns. The destination must be a
//! regular file or absent: a device (`/dev/full`), folder, FIFO or symlink is refused; and it
//! must lie outside every input folder (the bundle being read): `embed --out BUNDLE/manifest.json`
//! would otherwise replace the bundle's manifest. Both are checked before the work starts and
//! again just before the rename.

use anyhow::{bail, Context, Result};
use mate_envs::Frame;
use std::io::{BufWriter, Write};
use std::path::{Component, Path, PathBuf};

/// Refuse a destination that exists and is not a regular file, or that lies in one of the
/// folders `inputs` (or is one of them).
pub fn check_destination(dest: &Path, inputs: &[&Path]) -> Result<()> {
    for input in inputs {
        check_outside(dest, input)?;
    }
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

/// Refuse a destination inside the input folder `input` (or equal to it), wherever either path
/// leads: both are compared resolved (symbolic links followed, `..` applied), so neither
/// `BUNDLE/manifest.json` nor `link-to-bundle/x.csv` nor `BUNDLE/sub/../x.csv` gets through.
fn check_outside(dest: &Path, input: &Path) -> Result<()> {
    let folder = std::fs::canonicalize(input).with_context(|| format!("cannot resolve {}", input.display()))?;
    let resolved = resolve(dest).with_context(|| format!("cannot resolve {}", dest.display()))?;
    if resolved.starts_with(&folder) {
        let shown = if resolved.as_path() == dest { String::new() } else { format!(" (it resolves to {})", resolved.display()) };
        bail!(
            "{} is inside the bundle folder {}{shown}; mate-rt never writes into a bundle it reads (the output would replace or add              one of its files): give an output path outside that folder",
            dest.display(),
            input.display()
        );
    }
    Ok(())
}

/// `path` made absolute with every symbolic link of its longest existing prefix resolved and
/// the rest applied lexically (the missing folders are created as plain folders, so `..` after
/// one of them means its parent).
fn resolve(path: &Path) -> std::io::Result<PathBuf> {
    let abs = if path.is_absolute() { path.to_path_buf() } else { std::env::current_dir()?.join(path) };
    let parts: Vec<Component> = abs.components().collect();
    for k in (1..=parts.len()).rev() {
        let Ok(mut out) = std::fs::canonicalize(parts[..k].iter().collect::<PathBuf>()) else { continue };
        for part in &parts[k..] {
            match part {
                Component::ParentDir => {
                    out.pop();
                }
                Component::Normal(name) => out.push(name),
                Component::CurDir | Component::RootDir | Component::Prefix(_) => {}
            }
        }
        return Ok(out);
    }
    Ok(abs)
}

/// A file being written to a temporary name next to its destination.
pub struct AtomicFile {
    dest: PathBuf,
    /// The input folders the destination must stay out of (checked again at the rename).
    inputs: Vec<PathBuf>,
    writer: BufWriter<tempfile::NamedTempFile>,
}

impl AtomicFile {
    /// Start writing `dest` (its folder is created if missing), which must lie outside every
    /// folder of `inputs` (see [`check_destination`]).
    pub fn create(dest: &Path, inputs: &[&Path]) -> Result<AtomicFile> {
        check_destination(dest, inputs)?;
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
        Ok(AtomicFile { dest: dest.to_path_buf(), inputs: inputs.iter().map(|p| p.to_path_buf()).collect(), writer: BufWriter::new(tmp) })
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
        let inputs: Vec<&Path> = self.inputs.iter().map(PathBuf::as_path).collect();
        check_destination(&dest, &inputs)?;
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
        let mut f = AtomicFile::create(&dest, &[]).unwrap();
        writeln!(f.writer(), "a,b").unwrap();
        assert!(!dest.exists(), "nothing appears before the commit");
        f.commit().unwrap();
        assert_eq!(std::fs::read_to_string(&dest).unwrap(), "a,b\n");
        // an abandoned write leaves the old file and no temporary file
        let mut f = AtomicFile::create(&dest, &[]).unwrap();
        writeln!(f.writer(), "half").unwrap();
        drop(f);
        assert_eq!(std::fs::read_to_string(&dest).unwrap(), "a,b\n");
        assert_eq!(std::fs::read_dir(dest.parent().unwrap()).unwrap().count(), 1);
        // folders and devices are refused
        let err = AtomicFile::create(dir.path(), &[]).err().unwrap().to_string();
        assert!(err.contains("a folder"), "{err}");
        #[cfg(unix)]
        {
            let err = check_destination(Path::new("/dev/null"), &[]).unwrap_err().to_string();
            assert!(err.contains("not a regular file"), "{err}");
        }
    }

    #[test]
    fn destinations_inside_an_input_folder_are_refused_however_they_are_spelled() {
        let root = tempfile::tempdir().unwrap();
        let bundle = root.path().join("team");
        std::fs::create_dir_all(bundle.join("sub")).unwrap();
        std::fs::write(bundle.join("manifest.json"), "{}").unwrap();
        let inside = [
            bundle.join("manifest.json"),
            bundle.join("new.csv"),
            bundle.join("sub/../x.csv"),
            bundle.join("missing/deeper/x.csv"),
            root.path().join("elsewhere/../team/x.csv"),
            bundle.clone(),
        ];
        for dest in &inside {
            let err = check_destination(dest, &[&bundle]).unwrap_err().to_string();
            assert!(err.contains("inside the bundle folder") && err.contains(&bundle.display().to_string()), "{}: {err}", dest.display());
        }
        #[cfg(unix)]
        {
            std::os::unix::fs::symlink(&bundle, root.path().join("link")).unwrap();
            let err = check_destination(&root.path().join("link/x.csv"), &[&bundle]).unwrap_err().to_string();
            assert!(err.contains("resolves to"), "{err}");
            // the bundle named through the link, the destination through its real path
            assert!(check_destination(&bundle.join("x.csv"), &[&root.path().join("link")]).is_err());
        }
        for dest in [root.path().join("x.csv"), root.path().join("team2/x.csv"), root.path().join("team.csv")] {
            check_destination(&dest, &[&bundle]).unwrap();
        }
        // a destination folder swapped for a link into the bundle while the output is written:
        // refused at the rename, the bundle untouched
        #[cfg(unix)]
        {
            let out = root.path().join("out");
            let mut f = AtomicFile::create(&out.join("manifest.json"), &[&bundle]).unwrap();
            writeln!(f.writer(), "x").unwrap();
            std::fs::rename(&out, root.path().join("out.old")).unwrap();
            std::os::unix::fs::symlink(&bundle, &out).unwrap();
            let err = f.commit().unwrap_err().to_string();
            assert!(err.contains("inside the bundle folder"), "{err}");
            assert_eq!(std::fs::read_to_string(bundle.join("manifest.json")).unwrap(), "{}");
        }
    }
}
