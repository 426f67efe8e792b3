//! Animated GIF output for rendered episodes: one encoder (`encode_gif`, into any writer) and an
//! atomic file writer on top of it (`write_gif`).

use super::Frame;
use crate::error::{EnvError, Result};
use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

/// Encode `frames` (all the same size) as an endlessly looping GIF into `out`, `delay_cs`
/// hundredths of a second per frame. Errors are plain messages; the caller names the file.
pub fn encode_gif(out: impl Write, frames: &[Frame], delay_cs: u16) -> std::result::Result<(), String> {
    let first = frames.first().ok_or("no frames to write")?;
    let (w, h) = (first.width, first.height);
    let (Ok(w16), Ok(h16)) = (u16::try_from(w), u16::try_from(h)) else {
        return Err(format!("frame {w}x{h} is too large for GIF"));
    };
    if let Some(bad) = frames.iter().position(|f| f.width != w || f.height != h) {
        return Err(format!("frame {bad} is {}x{}, expected {w}x{h}", frames[bad].width, frames[bad].height));
    }
    let mut enc = gif::Encoder::new(out, w16, h16, &[]).map_err(|e| e.to_string())?;
    enc.set_repeat(gif::Repeat::Infinite).map_err(|e| e.to_string())?;
    for f in frames {
        let mut gf = gif::Frame::from_rgb_speed(w16, h16, &f.data, 10);
        gf.delay = delay_cs;
        enc.write_frame(&gf).map_err(|e| e.to_string())?;
    }
    Ok(())
}

/// Write `frames` as a GIF file, atomically: into a temporary file in the same folder, flushed and
/// fsynced, then renamed over `path`. A failure leaves the old file (or none) and no temporary
/// file. `path` must be a regular file or absent: a device (`/dev/full`), folder, FIFO or symbolic
/// link is refused, never replaced.
pub fn write_gif(path: &Path, frames: &[Frame], delay_cs: u16) -> Result<()> {
    let io_err = |e: &dyn std::fmt::Display| EnvError::Io { path: path.display().to_string(), message: e.to_string() };
    if let Ok(meta) = std::fs::symlink_metadata(path) {
        if !meta.file_type().is_file() {
            return Err(io_err(&"exists and is not a regular file (a device, folder, FIFO or link); refusing to replace it"));
        }
    }
    let name = path.file_name().ok_or_else(|| io_err(&"is not a file path"))?.to_string_lossy().into_owned();
    let dir = path.parent().filter(|p| !p.as_os_str().is_empty()).map(Path::to_path_buf).unwrap_or_else(|| PathBuf::from("."));
    let tmp = dir.join(format!(".{name}.{}.tmp", std::process::id()));
    let result = (|| -> std::result::Result<(), String> {
        let file = File::options().write(true).create_new(true).open(&tmp).map_err(|e| e.to_string())?;
        let mut out = BufWriter::new(file);
        encode_gif(&mut out, frames, delay_cs)?;
        let file = out.into_inner().map_err(|e| e.to_string())?;
        file.sync_all().map_err(|e| e.to_string())?;
        std::fs::rename(&tmp, path).map_err(|e| e.to_string())
    })();
    if let Err(message) = result {
        let _ = std::fs::remove_file(&tmp);
        return Err(io_err(&message));
    }
    if let Ok(d) = File::open(&dir) {
        let _ = d.sync_all();
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frames(n: usize) -> Vec<Frame> {
        (0..n).map(|i| Frame { width: 4, height: 3, data: vec![(i * 40) as u8; 4 * 3 * 3] }).collect()
    }

    #[test]
    fn writes_a_gif_and_leaves_no_temporary_file() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("a.gif");
        write_gif(&path, &frames(3), 5).unwrap();
        assert!(std::fs::read(&path).unwrap().starts_with(b"GIF89a"));
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 1);
    }

    #[test]
    fn failures_keep_the_old_file_and_refuse_non_regular_destinations() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("a.gif");
        std::fs::write(&path, b"old").unwrap();
        let mut bad = frames(2);
        bad[1].width = 5;
        assert!(write_gif(&path, &bad, 5).is_err());
        assert_eq!(std::fs::read(&path).unwrap(), b"old");
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 1);
        let folder = dir.path().join("sub");
        std::fs::create_dir(&folder).unwrap();
        let err = write_gif(&folder, &frames(1), 5).unwrap_err().to_string();
        assert!(err.contains("not a regular file"), "{err}");
        assert!(folder.is_dir());
        #[cfg(unix)]
        {
            let err = write_gif(Path::new("/dev/null"), &frames(1), 5).unwrap_err().to_string();
            assert!(err.contains("not a regular file"), "{err}");
        }
    }
}
