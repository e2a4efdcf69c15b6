//! Raster primitives for renders on `tiny-skia`: anti-aliased lines, polylines, discs and
//! squares, clipped to a rectangle, and text in the embedded DejaVu Sans through `ab_glyph`.
//! Deterministic: the same input draws the same pixels.

use ab_glyph::{Font, FontRef, PxScale, ScaleFont};
use image::RgbImage;
use tiny_skia::{FillRule, LineCap, LineJoin, Mask, Paint, PathBuilder, Pixmap, Rect, Stroke, Transform};

/// DejaVu Sans (Bitstream Vera / DejaVu licence: assets/fonts/LICENSE-DejaVu.txt), shared by
/// renders and plots.
pub(crate) static FONT: &[u8] = include_bytes!("../../assets/fonts/DejaVuSans.ttf");

pub struct Canvas {
    pix: Pixmap,
    clip: Option<Mask>,
    clip_rect: (u32, u32, u32, u32),
    font: Option<FontRef<'static>>,
}

fn paint(c: [u8; 3]) -> Paint<'static> {
    let mut p = Paint::default();
    p.set_color_rgba8(c[0], c[1], c[2], 255);
    p.anti_alias = true;
    p
}

impl Canvas {
    pub fn new(w: u32, h: u32, bg: [u8; 3]) -> Self {
        let mut pix = Pixmap::new(w.max(1), h.max(1)).expect("a positive canvas size");
        pix.fill(tiny_skia::Color::from_rgba8(bg[0], bg[1], bg[2], 255));
        let (w, h) = (pix.width(), pix.height());
        Canvas { pix, clip: None, clip_rect: (0, 0, w, h), font: FontRef::try_from_slice(FONT).ok() }
    }

    pub fn width(&self) -> u32 {
        self.pix.width()
    }

    pub fn height(&self) -> u32 {
        self.pix.height()
    }

    /// Drawing (but not `put`) is clipped to [x0, x1) x [y0, y1) until `clear_clip`.
    pub fn set_clip(&mut self, x0: u32, y0: u32, x1: u32, y1: u32) {
        let (x1, y1) = (x1.min(self.width()), y1.min(self.height()));
        self.clip_rect = (x0, y0, x1, y1);
        let mut m = Mask::new(self.width(), self.height()).expect("canvas size");
        if let Some(r) = Rect::from_ltrb(x0 as f32, y0 as f32, x1 as f32, y1 as f32) {
            m.fill_path(&PathBuilder::from_rect(r), FillRule::Winding, false, Transform::identity());
        }
        self.clip = Some(m);
    }

    pub fn clear_clip(&mut self) {
        self.clip = None;
        self.clip_rect = (0, 0, self.width(), self.height());
    }

    /// One opaque pixel (rasters: the maps), inside the clip rectangle.
    pub fn put(&mut self, x: u32, y: u32, c: [u8; 3]) {
        let (x0, y0, x1, y1) = self.clip_rect;
        if x >= x0 && x < x1 && y >= y0 && y < y1 {
            let i = ((y * self.width() + x) * 4) as usize;
            self.pix.data_mut()[i..i + 4].copy_from_slice(&[c[0], c[1], c[2], 255]);
        }
    }

    fn stroke(&mut self, pb: PathBuilder, thick: f64, c: [u8; 3]) {
        if let Some(path) = pb.finish() {
            let s = Stroke {
                width: thick as f32,
                line_cap: LineCap::Round,
                line_join: LineJoin::Round,
                ..Stroke::default()
            };
            self.pix.stroke_path(&path, &paint(c), &s, Transform::identity(), self.clip.as_ref());
        }
    }

    fn fill(&mut self, pb: PathBuilder, c: [u8; 3]) {
        if let Some(path) = pb.finish() {
            self.fill_path(&path, c);
        }
    }

    fn fill_path(&mut self, path: &tiny_skia::Path, c: [u8; 3]) {
        self.pix.fill_path(path, &paint(c), FillRule::Winding, Transform::identity(), self.clip.as_ref());
    }

    pub fn line(&mut self, a: (f64, f64), b: (f64, f64), thick: f64, c: [u8; 3]) {
        self.polyline(&[a, b], thick, c);
    }

    /// A path through `pts` with round joins.
    pub fn polyline(&mut self, pts: &[(f64, f64)], thick: f64, c: [u8; 3]) {
        let ok: Vec<&(f64, f64)> = pts.iter().filter(|p| p.0.is_finite() && p.1.is_finite()).collect();
        if ok.len() < 2 {
            return;
        }
        let mut pb = PathBuilder::new();
        pb.move_to(ok[0].0 as f32, ok[0].1 as f32);
        for p in &ok[1..] {
            pb.line_to(p.0 as f32, p.1 as f32);
        }
        self.stroke(pb, thick, c);
    }

    pub fn disc(&mut self, (cx, cy): (f64, f64), r: f64, c: [u8; 3]) {
        let mut pb = PathBuilder::new();
        pb.push_circle(cx as f32, cy as f32, r as f32);
        self.fill(pb, c);
    }

    /// A square of half-side `r` centred on (cx, cy).
    pub fn square(&mut self, (cx, cy): (f64, f64), r: f64, c: [u8; 3]) {
        self.rect(cx - r, cy - r, 2.0 * r, 2.0 * r, c);
    }

    pub fn rect(&mut self, x: f64, y: f64, w: f64, h: f64, c: [u8; 3]) {
        if let Some(r) = Rect::from_xywh(x as f32, y as f32, w as f32, h as f32) {
            self.fill_path(&PathBuilder::from_rect(r), c);
        }
    }

    /// A filled triangle.
    pub fn triangle(&mut self, a: (f64, f64), b: (f64, f64), t: (f64, f64), c: [u8; 3]) {
        let mut pb = PathBuilder::new();
        pb.move_to(a.0 as f32, a.1 as f32);
        pb.line_to(b.0 as f32, b.1 as f32);
        pb.line_to(t.0 as f32, t.1 as f32);
        pb.close();
        self.fill(pb, c);
    }

    /// Width in px of `text` at `size` px.
    pub fn text_width(&self, size: f64, text: &str) -> f64 {
        let Some(font) = &self.font else { return 0.0 };
        let f = font.as_scaled(PxScale::from(size as f32));
        let mut w = 0.0f32;
        let mut prev = None;
        for ch in text.chars() {
            let id = f.glyph_id(ch);
            if let Some(p) = prev {
                w += f.kern(p, id);
            }
            w += f.h_advance(id);
            prev = Some(id);
        }
        w as f64
    }

    /// Draws `text` with its top-left corner at (x, y), `size` px high; returns its width.
    pub fn text(&mut self, x: f64, y: f64, size: f64, text: &str, c: [u8; 3]) -> f64 {
        let Some(font) = self.font.clone() else { return 0.0 };
        let f = font.as_scaled(PxScale::from(size as f32));
        let base = y as f32 + f.ascent();
        let mut pen = x as f32;
        let mut prev = None;
        let (cx0, cy0, cx1, cy1) = self.clip_rect;
        let (w, h) = (self.width(), self.height());
        for ch in text.chars() {
            let id = f.glyph_id(ch);
            if let Some(p) = prev {
                pen += f.kern(p, id);
            }
            let g = id.with_scale_and_position(PxScale::from(size as f32), ab_glyph::point(pen, base));
            if let Some(o) = font.outline_glyph(g) {
                let b = o.px_bounds();
                let data = self.pix.data_mut();
                o.draw(|gx, gy, cov| {
                    let (px, py) = (b.min.x as i64 + gx as i64, b.min.y as i64 + gy as i64);
                    if px < cx0 as i64 || py < cy0 as i64 || px >= cx1.min(w) as i64 || py >= cy1.min(h) as i64 {
                        return;
                    }
                    let i = ((py as u32 * w + px as u32) * 4) as usize;
                    let a = cov.clamp(0.0, 1.0);
                    for k in 0..3 {
                        let d = data[i + k] as f32;
                        data[i + k] = (d + (c[k] as f32 - d) * a).round() as u8;
                    }
                });
            }
            pen += f.h_advance(id);
            prev = Some(id);
        }
        (pen - x as f32) as f64
    }

    pub fn into_image(self) -> RgbImage {
        let (w, h) = (self.pix.width(), self.pix.height());
        let rgb: Vec<u8> = self.pix.data().chunks_exact(4).flat_map(|p| [p[0], p[1], p[2]]).collect();
        RgbImage::from_raw(w, h, rgb).expect("sizes agree")
    }
}

/// Draws `text` at (x, y), 12 px high (labels of galleries and the like).
pub fn draw_text(canvas: &mut Canvas, x: u32, y: u32, text: &str, c: [u8; 3]) {
    canvas.text(x as f64, y as f64, 12.0, text, c);
}
