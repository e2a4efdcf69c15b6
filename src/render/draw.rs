//! Minimal raster primitives for renders: thick lines, discs, squares, and a 3 x 5 bitmap
//! font for titles and colour-bar labels. Deterministic (no anti-aliasing).

use image::RgbImage;

use super::Pixel;

pub struct Canvas {
    img: RgbImage,
    clip: (u32, u32, u32, u32),
}

impl Canvas {
    pub fn new(w: u32, h: u32, bg: [u8; 3]) -> Self {
        Canvas { img: RgbImage::from_pixel(w, h, Pixel::from(bg)), clip: (0, 0, w, h) }
    }

    pub fn set_clip(&mut self, x0: u32, y0: u32, x1: u32, y1: u32) {
        self.clip = (x0, y0, x1.min(self.img.width()), y1.min(self.img.height()));
    }

    pub fn clear_clip(&mut self) {
        self.clip = (0, 0, self.img.width(), self.img.height());
    }

    pub fn put(&mut self, x: u32, y: u32, c: [u8; 3]) {
        let (x0, y0, x1, y1) = self.clip;
        if x >= x0 && x < x1 && y >= y0 && y < y1 {
            self.img.put_pixel(x, y, Pixel::from(c));
        }
    }

    fn put_f(&mut self, x: f64, y: f64, c: [u8; 3]) {
        if x >= 0.0 && y >= 0.0 && x < u32::MAX as f64 && y < u32::MAX as f64 {
            self.put(x as u32, y as u32, c);
        }
    }

    pub fn disc(&mut self, (cx, cy): (f64, f64), r: f64, c: [u8; 3]) {
        let n = r.ceil() as i64;
        for dy in -n..=n {
            for dx in -n..=n {
                if ((dx * dx + dy * dy) as f64) <= r * r {
                    self.put_f(cx + dx as f64, cy + dy as f64, c);
                }
            }
        }
    }

    pub fn square(&mut self, (cx, cy): (f64, f64), r: f64, c: [u8; 3]) {
        let n = r.round() as i64;
        for dy in -n..=n {
            for dx in -n..=n {
                self.put_f(cx + dx as f64, cy + dy as f64, c);
            }
        }
    }

    /// A line of the given thickness, stamped at half-pixel steps.
    pub fn line(&mut self, a: (f64, f64), b: (f64, f64), thick: f64, c: [u8; 3]) {
        let len = (b.0 - a.0).hypot(b.1 - a.1);
        if !len.is_finite() || len > 1e5 {
            return;
        }
        let steps = (len * 2.0).ceil().max(1.0) as usize;
        for k in 0..=steps {
            let t = k as f64 / steps as f64;
            let (x, y) = (a.0 + (b.0 - a.0) * t, a.1 + (b.1 - a.1) * t);
            if thick <= 1.0 {
                self.put_f(x, y, c);
            } else {
                self.disc((x, y), thick * 0.5, c);
            }
        }
    }

    pub fn into_image(self) -> RgbImage {
        self.img
    }
}

/// 3 x 5 glyphs, one row per 3-bit number (bit 2 = left column).
fn glyph(ch: char) -> [u8; 5] {
    match ch.to_ascii_lowercase() {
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
        '.' => [0, 0, 0, 0, 2],
        '-' => [0, 0, 7, 0, 0],
        'a' => [2, 5, 7, 5, 5],
        'c' => [7, 4, 4, 4, 7],
        'd' => [6, 5, 5, 5, 6],
        'h' => [5, 5, 7, 5, 5],
        'k' => [5, 5, 6, 5, 5],
        'n' => [6, 5, 5, 5, 5],
        'p' => [7, 5, 7, 4, 4],
        'u' => [5, 5, 5, 5, 7],
        'w' => [5, 5, 7, 7, 5],
        'x' => [5, 5, 2, 5, 5],
        '=' => [0, 7, 0, 7, 0],
        '_' => [0, 0, 0, 0, 7],
        'b' => [6, 5, 6, 5, 6],
        'e' => [7, 4, 6, 4, 7],
        'f' => [7, 4, 6, 4, 4],
        'g' => [7, 4, 5, 5, 7],
        'i' => [7, 2, 2, 2, 7],
        'l' => [4, 4, 4, 4, 7],
        'm' => [5, 7, 7, 5, 5],
        'o' => [7, 5, 5, 5, 7],
        'r' => [6, 5, 6, 5, 5],
        's' => [7, 4, 7, 1, 7],
        't' => [7, 2, 2, 2, 2],
        'v' => [5, 5, 5, 5, 2],
        'y' => [5, 5, 2, 2, 2],
        _ => [0; 5],
    }
}

/// Draws `text` at (x, y), each font pixel 2 x 2.
pub fn draw_text(canvas: &mut Canvas, x: u32, y: u32, text: &str, c: [u8; 3]) {
    for (n, ch) in text.chars().enumerate() {
        let g = glyph(ch);
        let gx = x + n as u32 * 8;
        for (row, bits) in g.iter().enumerate() {
            for col in 0..3 {
                if bits & (4 >> col) != 0 {
                    for (dx, dy) in [(0, 0), (1, 0), (0, 1), (1, 1)] {
                        canvas.put(gx + col * 2 + dx, y + row as u32 * 2 + dy, c);
                    }
                }
            }
        }
    }
}
