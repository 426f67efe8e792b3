//! Small helpers shared by the grid worlds (LBF, BPUSH): observation windows, state parsing.

use serde_json::Value;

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
