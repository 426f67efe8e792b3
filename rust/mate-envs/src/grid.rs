//! Small helpers shared by the grid worlds (LBF, BPUSH): observation windows, state parsing.

use serde_json::{Map, Value};

/// Copy a `side × side` window whose top-left element is `src[0]` out of a row-major plane with
/// row stride `pw` into `dst` (row-major, `side * side`). The common sides get a fixed-size copy:
/// a `memcpy` call per short row would cost more than the copy itself.
#[inline]
pub(crate) fn copy_window(dst: &mut [f32], src: &[f32], pw: usize, side: usize) {
    #[inline(always)]
    fn fixed<const SIDE: usize>(dst: &mut [f32], src: &[f32], pw: usize) {
        for (r, row) in dst.chunks_exact_mut(SIDE).enumerate() {
            let s: &[f32; SIDE] = src[r * pw..r * pw + SIDE].try_into().expect("window row");
            let d: &mut [f32; SIDE] = row.try_into().expect("window row");
            *d = *s;
        }
    }
    match side {
        3 => fixed::<3>(dst, src, pw),
        5 => fixed::<5>(dst, src, pw),
        7 => fixed::<7>(dst, src, pw),
        9 => fixed::<9>(dst, src, pw),
        _ => {
            for (r, row) in dst.chunks_exact_mut(side).enumerate() {
                row.copy_from_slice(&src[r * pw..r * pw + side]);
            }
        }
    }
}

/// `[x, y]` inside an S×S grid.
pub(crate) fn parse_xy(v: &Value, what: &str, s: usize) -> std::result::Result<(i32, i32), String> {
    let arr = v.as_array().filter(|a| a.len() == 2).ok_or_else(|| format!("{what} must be [x, y], got {v}"))?;
    let mut xy = [0i32; 2];
    for (k, c) in arr.iter().enumerate() {
        let c = c.as_u64().ok_or_else(|| format!("{what} must hold non-negative integers, got {v}"))?;
        if c >= s as u64 {
            return Err(format!("{what} {v} is outside the {s}×{s} grid"));
        }
        xy[k] = c as i32;
    }
    Ok((xy[0], xy[1]))
}

/// Optional `width` / `height` fields of a state must equal the env's side `s` (`what` names the
/// grid in the message: "grid", "field").
pub(crate) fn check_square_size(obj: &Map<String, Value>, s: usize, what: &str) -> std::result::Result<(), String> {
    for key in ["width", "height"] {
        if let Some(v) = obj.get(key) {
            let v = v.as_u64().ok_or_else(|| format!("{key} must be a non-negative integer"))?;
            if v != s as u64 {
                return Err(format!("{key} is {v} but this env's {what} is {s}×{s}"));
            }
        }
    }
    Ok(())
}

/// The required `step` counter of a state, at most the episode limit.
pub(crate) fn parse_step(obj: &Map<String, Value>, limit: u32) -> std::result::Result<u32, String> {
    let step = obj
        .get("step")
        .ok_or_else(|| "missing field \"step\"".to_string())?
        .as_u64()
        .filter(|&v| v <= u32::MAX as u64)
        .ok_or_else(|| "step must be a non-negative integer".to_string())? as u32;
    if step > limit {
        return Err(format!("step {step} exceeds the episode limit {limit}"));
    }
    Ok(step)
}
