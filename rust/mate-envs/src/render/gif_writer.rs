//! Animated GIF output for rendered episodes.

use super::Frame;
use crate::error::{EnvError, Result};
use std::fs::File;
use std::io::BufWriter;
use std::path::Path;

/// Write `frames` (all the same size) as a looping GIF with `delay_cs` hundredths of a second per
/// frame. The file is written to a temporary name and renamed, so a failure leaves no half file.
pub fn write_gif(path: &Path, frames: &[Frame], delay_cs: u16) -> Result<()> {
    let io_err = |e: &dyn std::fmt::Display| EnvError::Io { path: path.display().to_string(), message: e.to_string() };
    let first = frames.first().ok_or_else(|| io_err(&"no frames to write"))?;
    let (w, h) = (first.width, first.height);
    if w > u16::MAX as usize || h > u16::MAX as usize {
        return Err(io_err(&format!("frame {w}x{h} is too large for GIF")));
    }
    if let Some(bad) = frames.iter().position(|f| f.width != w || f.height != h) {
        return Err(io_err(&format!("frame {bad} is {}x{}, expected {w}x{h}", frames[bad].width, frames[bad].height)));
    }
    let tmp = path.with_extension("gif.tmp");
    {
        let file = File::create(&tmp).map_err(|e| io_err(&e))?;
        let mut enc = gif::Encoder::new(BufWriter::new(file), w as u16, h as u16, &[]).map_err(|e| io_err(&e))?;
        enc.set_repeat(gif::Repeat::Infinite).map_err(|e| io_err(&e))?;
        for f in frames {
            let mut gf = gif::Frame::from_rgb_speed(w as u16, h as u16, &f.data, 10);
            gf.delay = delay_cs;
            enc.write_frame(&gf).map_err(|e| io_err(&e))?;
        }
    }
    std::fs::rename(&tmp, path).map_err(|e| io_err(&e))
}
