//! An owned RGB8 image (H×W×3, row-major) with anti-alias-free drawing primitives.

/// An RGB colour.
pub type Color = [u8; 3];

/// An RGB frame: `data` holds `height * width * 3` bytes, row-major, channel-last.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Frame {
    /// Width in pixels.
    pub width: usize,
    /// Height in pixels.
    pub height: usize,
    /// Pixel bytes, `[y][x][rgb]`.
    pub data: Vec<u8>,
}

/// 3×5 bitmaps for the glyphs the renderers use (digits and a few letters); each row is 3 bits.
fn glyph(c: char) -> Option<[u8; 5]> {
    Some(match c {
        '0' => [7, 5, 5, 5, 7],
        '1' => [2, 6, 2, 2, 7],
        '2' => [7, 1, 7, 4, 7],
        '3' => [7, 1, 7, 1, 7],
        '4' => [5, 5, 7, 1, 1],
        '5' => [7, 4, 7, 1, 7],
        '6' => [7, 4, 7, 5, 7],
        '7' => [7, 1, 1, 1, 1],
        '8' => [7, 5, 7, 5, 7],
        '9' => [7, 5, 7, 1, 7],
        'G' => [7, 4, 5, 5, 7],
        'A' => [2, 5, 7, 5, 5],
        '-' => [0, 0, 7, 0, 0],
        _ => return None,
    })
}

impl Frame {
    /// A frame filled with `bg`.
    pub fn new(width: usize, height: usize, bg: Color) -> Self {
        let mut data = Vec::with_capacity(width * height * 3);
        for _ in 0..width * height {
            data.extend_from_slice(&bg);
        }
        Frame { width, height, data }
    }

    /// Set one pixel, ignoring coordinates outside the frame.
    #[inline]
    pub fn put(&mut self, x: i64, y: i64, c: Color) {
        if x >= 0 && y >= 0 && (x as usize) < self.width && (y as usize) < self.height {
            let i = (y as usize * self.width + x as usize) * 3;
            self.data[i..i + 3].copy_from_slice(&c);
        }
    }

    /// Blend `c` over one pixel with opacity `alpha` in [0, 1].
    #[inline]
    pub fn blend(&mut self, x: i64, y: i64, c: Color, alpha: f32) {
        if x >= 0 && y >= 0 && (x as usize) < self.width && (y as usize) < self.height {
            let i = (y as usize * self.width + x as usize) * 3;
            for (px, &ck) in self.data[i..i + 3].iter_mut().zip(&c) {
                let old = *px as f32;
                *px = (old + (ck as f32 - old) * alpha).round().clamp(0.0, 255.0) as u8;
            }
        }
    }

    /// Read one pixel (None outside the frame).
    pub fn get(&self, x: usize, y: usize) -> Option<Color> {
        (x < self.width && y < self.height).then(|| {
            let i = (y * self.width + x) * 3;
            [self.data[i], self.data[i + 1], self.data[i + 2]]
        })
    }

    /// Fill the axis-aligned rectangle `[x0, x0+w) × [y0, y0+h)`.
    pub fn fill_rect(&mut self, x0: i64, y0: i64, w: i64, h: i64, c: Color) {
        for y in y0..y0 + h {
            for x in x0..x0 + w {
                self.put(x, y, c);
            }
        }
    }

    /// Fill a circle centred at (cx, cy), blended with opacity `alpha`.
    pub fn fill_circle(&mut self, cx: f64, cy: f64, r: f64, c: Color, alpha: f32) {
        let (x0, x1) = ((cx - r).floor() as i64, (cx + r).ceil() as i64);
        let (y0, y1) = ((cy - r).floor() as i64, (cy + r).ceil() as i64);
        for y in y0..=y1 {
            for x in x0..=x1 {
                let (dx, dy) = (x as f64 + 0.5 - cx, y as f64 + 0.5 - cy);
                if dx * dx + dy * dy <= r * r {
                    self.blend(x, y, c, alpha);
                }
            }
        }
    }

    /// Fill a convex polygon given by its vertices in order.
    pub fn fill_convex_polygon(&mut self, pts: &[(f64, f64)], c: Color) {
        if pts.len() < 3 {
            return;
        }
        let y0 = pts.iter().map(|p| p.1).fold(f64::INFINITY, f64::min).floor() as i64;
        let y1 = pts.iter().map(|p| p.1).fold(f64::NEG_INFINITY, f64::max).ceil() as i64;
        for y in y0..=y1 {
            let yc = y as f64 + 0.5;
            let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
            for i in 0..pts.len() {
                let (a, b) = (pts[i], pts[(i + 1) % pts.len()]);
                if (a.1 <= yc && b.1 > yc) || (b.1 <= yc && a.1 > yc) {
                    let x = a.0 + (yc - a.1) * (b.0 - a.0) / (b.1 - a.1);
                    lo = lo.min(x);
                    hi = hi.max(x);
                }
            }
            if lo <= hi {
                for x in (lo - 0.5).ceil() as i64..=(hi - 0.5).floor() as i64 {
                    self.put(x, y, c);
                }
            }
        }
    }

    /// Draw a line segment `thickness` pixels wide.
    pub fn line(&mut self, (xa, ya): (f64, f64), (xb, yb): (f64, f64), thickness: f64, c: Color) {
        let steps = ((xb - xa).abs().max((yb - ya).abs()) * 2.0).ceil().max(1.0) as usize;
        for s in 0..=steps {
            let t = s as f64 / steps as f64;
            let (x, y) = (xa + (xb - xa) * t, ya + (yb - ya) * t);
            self.fill_circle(x, y, thickness / 2.0, c, 1.0);
        }
    }

    /// Draw `text` with the 3×5 font scaled by `scale`, top-left at (x, y). Unknown glyphs are
    /// skipped (left blank).
    pub fn text(&mut self, x: i64, y: i64, text: &str, scale: i64, c: Color) {
        for (k, ch) in text.chars().enumerate() {
            if let Some(rows) = glyph(ch) {
                let ox = x + k as i64 * 4 * scale;
                for (ry, bits) in rows.iter().enumerate() {
                    for rx in 0..3 {
                        if bits & (4 >> rx) != 0 {
                            self.fill_rect(ox + rx * scale, y + ry as i64 * scale, scale, scale, c);
                        }
                    }
                }
            }
        }
    }

    /// Width in pixels of `text` drawn at `scale`.
    pub fn text_width(text: &str, scale: i64) -> i64 {
        (text.chars().count() as i64 * 4 - 1).max(0) * scale
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn primitives_touch_the_expected_pixels() {
        let mut f = Frame::new(20, 10, [255, 255, 255]);
        f.fill_rect(2, 2, 3, 3, [1, 2, 3]);
        assert_eq!(f.get(3, 3), Some([1, 2, 3]));
        assert_eq!(f.get(6, 3), Some([255, 255, 255]));
        f.fill_circle(15.0, 5.0, 3.0, [0, 0, 0], 1.0);
        assert_eq!(f.get(15, 5), Some([0, 0, 0]));
        f.put(-1, 100, [9, 9, 9]); // ignored, no panic
        assert_eq!(f.data.len(), 20 * 10 * 3);
    }
}
