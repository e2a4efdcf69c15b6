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
    /// In SVG mode ([`Canvas::new_svg`]) the vector ops (lines, shapes, text) are kept as
    /// SVG elements instead of being rasterised; `put` still paints the raster layer.
    svg: Option<Svg>,
}

/// The vector layer of an SVG canvas: elements in drawing order and the clip rectangles.
#[derive(Default)]
struct Svg {
    body: String,
    clips: Vec<(u32, u32, u32, u32)>,
    /// Index of the clip in force, if any.
    clip: Option<usize>,
}

fn hex(c: [u8; 3]) -> String {
    format!("#{:02x}{:02x}{:02x}", c[0], c[1], c[2])
}

fn xml_escape(s: &str) -> String {
    s.replace('&', "&amp;").replace('<', "&lt;").replace('>', "&gt;").replace('"', "&quot;")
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
        Canvas { pix, clip: None, clip_rect: (0, 0, w, h), font: FontRef::try_from_slice(FONT).ok(), svg: None }
    }

    /// A canvas whose vector ops become SVG elements over its raster layer ([`Canvas::into_svg`]).
    pub fn new_svg(w: u32, h: u32, bg: [u8; 3]) -> Self {
        Canvas { svg: Some(Svg::default()), ..Canvas::new(w, h, bg) }
    }

    /// In SVG mode: records `element` (its attributes end with the clip in force); true when
    /// recorded, so that the caller does not rasterise it.
    fn record(&mut self, element: impl FnOnce() -> String) -> bool {
        let Some(svg) = &mut self.svg else { return false };
        let mut e = element();
        if let Some(k) = svg.clip {
            e = e.replacen(' ', &format!(" clip-path=\"url(#clip{k})\" "), 1);
        }
        svg.body.push_str(&e);
        svg.body.push('\n');
        true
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
        if let Some(svg) = &mut self.svg {
            svg.clips.push((x0, y0, x1, y1));
            svg.clip = Some(svg.clips.len() - 1);
        }
        let mut m = Mask::new(self.width(), self.height()).expect("canvas size");
        if let Some(r) = Rect::from_ltrb(x0 as f32, y0 as f32, x1 as f32, y1 as f32) {
            m.fill_path(&PathBuilder::from_rect(r), FillRule::Winding, false, Transform::identity());
        }
        self.clip = Some(m);
    }

    pub fn clear_clip(&mut self) {
        if let Some(svg) = &mut self.svg {
            svg.clip = None;
        }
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
        let recorded = self.record(|| {
            let pts: Vec<String> = ok.iter().map(|p| format!("{:.2},{:.2}", p.0, p.1)).collect();
            format!(
                "<polyline points=\"{}\" fill=\"none\" stroke=\"{}\" stroke-width=\"{thick:.2}\" stroke-linecap=\"round\" stroke-linejoin=\"round\"/>",
                pts.join(" "),
                hex(c)
            )
        });
        if recorded {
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
        if self.record(|| format!("<circle cx=\"{cx:.2}\" cy=\"{cy:.2}\" r=\"{r:.2}\" fill=\"{}\"/>", hex(c))) {
            return;
        }
        let mut pb = PathBuilder::new();
        pb.push_circle(cx as f32, cy as f32, r as f32);
        self.fill(pb, c);
    }

    /// A square of half-side `r` centred on (cx, cy).
    pub fn square(&mut self, (cx, cy): (f64, f64), r: f64, c: [u8; 3]) {
        self.rect(cx - r, cy - r, 2.0 * r, 2.0 * r, c);
    }

    pub fn rect(&mut self, x: f64, y: f64, w: f64, h: f64, c: [u8; 3]) {
        let svg =
            || format!("<rect x=\"{x:.2}\" y=\"{y:.2}\" width=\"{w:.2}\" height=\"{h:.2}\" fill=\"{}\"/>", hex(c));
        if self.record(svg) {
            return;
        }
        if let Some(r) = Rect::from_xywh(x as f32, y as f32, w as f32, h as f32) {
            self.fill_path(&PathBuilder::from_rect(r), c);
        }
    }

    /// A filled triangle.
    pub fn triangle(&mut self, a: (f64, f64), b: (f64, f64), t: (f64, f64), c: [u8; 3]) {
        let svg = || {
            format!(
                "<polygon points=\"{:.2},{:.2} {:.2},{:.2} {:.2},{:.2}\" fill=\"{}\"/>",
                a.0,
                a.1,
                b.0,
                b.1,
                t.0,
                t.1,
                hex(c)
            )
        };
        if self.record(svg) {
            return;
        }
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
        let width = self.text_width(size, text);
        let svg = || {
            format!(
                "<text x=\"{x:.2}\" y=\"{base:.2}\" font-family=\"DejaVu Sans, Verdana, sans-serif\" font-size=\"{size:.2}\" fill=\"{}\">{}</text>",
                hex(c),
                xml_escape(text)
            )
        };
        if self.record(svg) {
            return width;
        }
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

    /// The SVG of a canvas made by [`Canvas::new_svg`]: the raster layer (maps, colour bar,
    /// background) as an embedded PNG, then every vector element in drawing order, clipped
    /// as drawn. A raster canvas gives its pixels as the one image.
    pub fn into_svg(self) -> crate::error::Result<String> {
        use base64::Engine as _;
        let (w, h) = (self.width(), self.height());
        let svg = self.svg.as_ref().map(|s| (s.body.clone(), s.clips.clone())).unwrap_or_default();
        let mut png = Vec::new();
        image::DynamicImage::ImageRgb8(self.into_image())
            .write_to(&mut std::io::Cursor::new(&mut png), image::ImageFormat::Png)
            .map_err(|e| crate::error::Error::invalid("svg", format!("encoding the raster layer: {e}")))?;
        let mut out = format!(
            "<?xml version=\"1.0\" encoding=\"UTF-8\"?>\n<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"{w}\" height=\"{h}\" viewBox=\"0 0 {w} {h}\">\n<defs>\n"
        );
        for (k, (x0, y0, x1, y1)) in svg.1.iter().enumerate() {
            out.push_str(&format!(
                "<clipPath id=\"clip{k}\"><rect x=\"{x0}\" y=\"{y0}\" width=\"{}\" height=\"{}\"/></clipPath>\n",
                x1.saturating_sub(*x0),
                y1.saturating_sub(*y0)
            ));
        }
        out.push_str("</defs>\n");
        out.push_str(&format!(
            "<image x=\"0\" y=\"0\" width=\"{w}\" height=\"{h}\" image-rendering=\"pixelated\" href=\"data:image/png;base64,{}\"/>\n",
            base64::engine::general_purpose::STANDARD.encode(&png)
        ));
        out.push_str(&svg.0);
        out.push_str("</svg>\n");
        Ok(out)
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
