//! Offscreen renders: the paper's three panels (belief | visibility | belief left after
//! observation) with trajectories, heading arrows, start/end markers, a labelled colour bar,
//! a legend and (with a scale) a scale bar and north arrow, anti-aliased (tiny-skia) with
//! real text (DejaVu Sans); optionally the belief blended over an RGB image at the image's
//! resolution, I = (1 - rho) I/255 + rho phi(B).

mod draw;
pub mod mission;

use image::{Rgb, RgbImage};

use crate::error::{Error, Result};
use crate::trajectory::TrajectorySet;

pub(crate) use draw::FONT;
pub use draw::{draw_text, Canvas};

/// Colour map phi: [0, 1] -> RGB in [0, 1] (viridis).
pub fn colormap(v: f64) -> [f64; 3] {
    let c = colorous::VIRIDIS.eval_continuous(v.clamp(0.0, 1.0));
    [c.r as f64 / 255.0, c.g as f64 / 255.0, c.b as f64 / 255.0]
}

/// Distinct trajectory colours (Tableau 10), cycling for large teams.
pub fn traj_colour(i: usize) -> [u8; 3] {
    let c = colorous::CATEGORY10[i % colorous::CATEGORY10.len()];
    [c.r, c.g, c.b]
}

const REMOVED: [u8; 3] = [96, 96, 96];

#[derive(Debug, Clone)]
pub struct RenderInput<'a> {
    pub height: usize,
    pub width: usize,
    /// Belief, NaN = removed.
    pub belief: &'a [f32],
    /// V_union per cell.
    pub visibility: &'a [f32],
    pub trajectories: &'a TrajectorySet,
    /// RGB image over the same extent as the map (any resolution: the first panel shows it
    /// at its own, up to 1024 px), and the blending rho.
    pub overlay: Option<(&'a RgbImage, f64)>,
    /// Flown paths in grid px (col, row), one per trajectory in the same order, drawn thin
    /// and darker over the planned ones.
    pub flown: Option<&'a [Vec<(f64, f64)>]>,
    /// Metres per grid cell: a scale bar and a north arrow when given.
    pub metres_per_px: Option<f64>,
    /// Size factor of the whole figure (1: panels of 256-1024 px).
    pub scale: f64,
}

/// Output pixels per grid cell: panels are between 256 and 1024 px on their long side, at
/// the overlay image's own resolution when there is one (up to 1024 px), times `scale`.
fn panel_scale(h: usize, w: usize, image: Option<(u32, u32)>, scale: f64) -> f64 {
    let m = h.max(w) as f64;
    let want = match image {
        Some((iw, ih)) => (iw.max(ih) as f64).clamp(256.0, 1024.0),
        None if m < 256.0 => (256.0 / m).ceil() * m,
        None => m.clamp(256.0, 1024.0),
    };
    want / m * scale
}

/// The paper's overlay of one pixel: (1 - rho) I / 255 + rho phi(B); removed cells show the
/// image.
pub fn overlay_pixel(px: [u8; 3], b: f32, norm: f64, rho: f64) -> [u8; 3] {
    if b.is_nan() {
        return px;
    }
    let i = px.map(|c| c as f64 / 255.0);
    let phi = colormap(b as f64 / norm);
    to_u8([0, 1, 2].map(|c| (1.0 - rho) * i[c] + rho * phi[c]))
}

/// The belief (h x w) overlaid on `img` at the image's resolution (belief cells sampled
/// nearest), the paper's overlay equation with blending `rho`.
pub fn overlay_image(img: &RgbImage, belief: &[f32], h: usize, w: usize, rho: f64) -> RgbImage {
    let (iw, ih) = (img.width() as usize, img.height() as usize);
    RgbImage::from_fn(iw as u32, ih as u32, |x, y| {
        let i = ((y as usize * h) / ih).min(h - 1);
        let j = ((x as usize * w) / iw).min(w - 1);
        Rgb(overlay_pixel(img.get_pixel(x, y).0, belief[i * w + j], 1.0, rho))
    })
}

fn to_u8(c: [f64; 3]) -> [u8; 3] {
    c.map(|v| (v.clamp(0.0, 1.0) * 255.0).round() as u8)
}

/// A round length for a scale bar of at most `max` metres (1, 2 or 5 times a power of ten).
fn nice_length(max: f64) -> f64 {
    let p = 10f64.powf(max.log10().floor());
    [5.0, 2.0, 1.0].iter().map(|m| m * p).find(|&l| l <= max).unwrap_or(p)
}

const BLACK: [u8; 3] = [0, 0, 0];
const WHITE: [u8; 3] = [255, 255, 255];

/// Renders the three panels side by side, a labelled colour bar, a legend of the drones and
/// markers, and (with a scale) a scale bar in metres and a north arrow.
pub fn render_panels(inp: &RenderInput) -> Result<RgbImage> {
    Ok(draw_panels(inp, false)?.into_image())
}

/// [`render_panels`] as SVG: the maps as one embedded raster, the paths, markers, text, scale
/// bar and legend as vector elements (text in DejaVu Sans, laid out with its metrics).
pub fn render_panels_svg(inp: &RenderInput) -> Result<String> {
    draw_panels(inp, true)?.into_svg()
}

fn draw_panels(inp: &RenderInput, svg: bool) -> Result<Canvas> {
    let (h, w) = (inp.height, inp.width);
    if inp.belief.len() != h * w || inp.visibility.len() != h * w {
        return Err(Error::invalid("render", "belief / visibility sizes do not match the map"));
    }
    if !(inp.scale.is_finite() && (0.25..=4.0).contains(&inp.scale)) {
        return Err(Error::invalid("scale", format!("{} is not in [0.25, 4]", inp.scale)));
    }
    let bmax = inp.belief.iter().copied().filter(|v| !v.is_nan()).fold(0.0f32, f32::max);
    let norm = if bmax > 1.0 { bmax as f64 } else { 1.0 };
    let img_dims = inp.overlay.map(|(i, _)| (i.width(), i.height()));
    let scale = panel_scale(h, w, img_dims, inp.scale);
    let (pw, ph) = (((w as f64) * scale).round() as u32, ((h as f64) * scale).round() as u32);
    let u = (pw.max(ph) as f64 / 512.0).clamp(0.75, 2.0); // text and marker unit
    let font = 14.0 * u;
    let margin = (12.0 * u) as u32;
    let title_h = (font * 1.6) as u32;
    let bar_w = (90.0 * u) as u32;
    let legend_h = (font * 1.9) as u32;
    let (iw, ih) = (margin + 3 * (pw + margin) + bar_w, title_h + ph + 2 * margin + legend_h);
    let mut canvas = if svg { Canvas::new_svg(iw, ih, WHITE) } else { Canvas::new(iw, ih, WHITE) };
    let any_removed = inp.belief.iter().any(|v| v.is_nan());
    // the image's pixel under output pixel (px, py) of a panel
    let image_px = |img: &RgbImage, px: u32, py: u32| {
        let x = ((px as u64 * img.width() as u64) / pw as u64).min(img.width() as u64 - 1) as u32;
        let y = ((py as u64 * img.height() as u64) / ph as u64).min(img.height() as u64 - 1) as u32;
        img.get_pixel(x, y).0
    };
    type Colour<'a> = Box<dyn Fn(usize, u32, u32) -> [u8; 3] + 'a>;
    let panels: [(&str, Colour); 3] = [
        (
            if inp.overlay.is_some() { "belief over the image" } else { "belief" },
            Box::new(|k: usize, px: u32, py: u32| {
                let b = inp.belief[k];
                match inp.overlay {
                    Some((img, rho)) => overlay_pixel(image_px(img, px, py), b, norm, rho),
                    None if b.is_nan() => REMOVED,
                    None => to_u8(colormap(b as f64 / norm)),
                }
            }),
        ),
        ("visibility of the team", Box::new(|k: usize, _, _| to_u8(colormap(inp.visibility[k] as f64)))),
        (
            "belief left after observation",
            Box::new(|k: usize, _, _| {
                let b = inp.belief[k];
                if b.is_nan() {
                    REMOVED
                } else {
                    to_u8(colormap(b as f64 / norm * (1.0 - inp.visibility[k] as f64)))
                }
            }),
        ),
    ];
    let y0 = title_h + margin;
    for (n, (title, colour)) in panels.iter().enumerate() {
        let x0 = margin + n as u32 * (pw + margin);
        for py in 0..ph {
            let i = (((py as f64 + 0.5) / scale) as usize).min(h - 1);
            for px in 0..pw {
                let j = (((px as f64 + 0.5) / scale) as usize).min(w - 1);
                canvas.put(x0 + px, y0 + py, colour(i * w + j, px, py));
            }
        }
        canvas.text(x0 as f64, (margin / 2) as f64, font, title, BLACK);
        let to_px = |x: f64, y: f64| (x0 as f64 + (x + 0.5) * scale, y0 as f64 + (y + 0.5) * scale);
        canvas.set_clip(x0, y0, x0 + pw, y0 + ph);
        draw_trajectories(&mut canvas, inp.trajectories, &to_px, u);
        if let Some(flown) = inp.flown {
            for (n, path) in flown.iter().enumerate() {
                let col = traj_colour(n).map(|c| c / 2);
                let pts: Vec<(f64, f64)> = path.iter().map(|&(x, y)| to_px(x, y)).collect();
                canvas.polyline(&pts, 1.2 * u, col);
            }
        }
        canvas.clear_clip();
        if n == 0 {
            if let Some(m) = inp.metres_per_px {
                scale_bar(&mut canvas, x0, y0, pw, ph, m / scale, font, u);
            }
        }
    }
    colour_bar(&mut canvas, margin + 3 * (pw + margin), y0, ph, norm, font, u);
    legend(&mut canvas, inp, margin, y0 + ph + margin, font, u, any_removed && inp.overlay.is_none());
    Ok(canvas)
}

/// A scale bar in metres (`m_per_out_px` metres per output pixel) at the panel's lower
/// left, and a north arrow (grid north: up) at its upper right.
#[allow(clippy::too_many_arguments)]
fn scale_bar(c: &mut Canvas, x0: u32, y0: u32, pw: u32, ph: u32, m_per_out_px: f64, font: f64, u: f64) {
    if !(m_per_out_px.is_finite() && m_per_out_px > 0.0) {
        return;
    }
    let len_m = nice_length(pw as f64 * 0.3 * m_per_out_px);
    let len = len_m / m_per_out_px;
    let (bx, by) = (x0 as f64 + 10.0 * u, (y0 + ph) as f64 - 12.0 * u);
    let label = if len_m >= 1000.0 { format!("{} km", len_m / 1000.0) } else { format!("{len_m} m") };
    let tw = c.text_width(font, &label);
    c.rect(bx - 4.0 * u, by - font - 10.0 * u, len.max(tw) + 8.0 * u, font + 16.0 * u, WHITE);
    c.rect(bx, by - 3.0 * u, len, 6.0 * u, BLACK);
    c.rect(bx + len / 2.0, by - 3.0 * u + 1.0, len / 2.0 - 1.0, 6.0 * u - 2.0, WHITE);
    c.text(bx, by - font - 7.0 * u, font, &label, BLACK);
    // north arrow
    let (nx, ny) = ((x0 + pw) as f64 - 18.0 * u, y0 as f64 + 10.0 * u);
    c.rect(nx - 12.0 * u, ny - 4.0 * u, 24.0 * u, font + 26.0 * u, WHITE);
    c.triangle((nx - 7.0 * u, ny + 20.0 * u), (nx + 7.0 * u, ny + 20.0 * u), (nx, ny), BLACK);
    let tw = c.text_width(font, "N");
    c.text(nx - tw / 2.0, ny + 21.0 * u, font, "N", BLACK);
}

/// The colour bar, labelled, value 1 (or the map's maximum) at the top.
fn colour_bar(c: &mut Canvas, bx: u32, by: u32, ph: u32, norm: f64, font: f64, u: f64) {
    let bw = (16.0 * u) as u32;
    for py in 0..ph {
        let v = 1.0 - py as f64 / (ph - 1).max(1) as f64;
        let col = to_u8(colormap(v));
        for px in 0..bw {
            c.put(bx + px, by + py, col);
        }
    }
    let fmt = |v: f64| if norm > 1.0 { format!("{v:.3}") } else { format!("{v}") };
    for k in 0..=4 {
        let f = k as f64 / 4.0;
        let y = by as f64 + (ph - 1) as f64 * f;
        c.line(((bx + bw) as f64, y), ((bx + bw) as f64 + 5.0 * u, y), 1.0, BLACK);
        c.text((bx + bw) as f64 + 8.0 * u, y - font * 0.6, font * 0.9, &fmt(norm * (1.0 - f)), BLACK);
    }
    c.text(bx as f64, (by as f64 - font * 1.5).max(0.0), font * 0.9, "value", BLACK);
}

/// The legend row: one swatch per drone, the markers, the flown paths and removed cells.
fn legend(c: &mut Canvas, inp: &RenderInput, x0: u32, y: u32, font: f64, u: f64, removed: bool) {
    let mut x = x0 as f64;
    let mid = y as f64 + font * 0.55;
    let gap = 16.0 * u;
    let k = inp.trajectories.trajectories.len();
    for n in 0..k.min(16) {
        let col = traj_colour(n);
        c.line((x, mid), (x + 22.0 * u, mid), 2.5 * u, col);
        x += 26.0 * u;
        x += c.text(x, y as f64, font, &format!("drone {}", n + 1), BLACK) + gap;
    }
    if k > 16 {
        x += c.text(x, y as f64, font, &format!("... {k} drones"), BLACK) + gap;
    }
    c.disc((x + 5.0 * u, mid), 4.0 * u, BLACK);
    x += 14.0 * u;
    x += c.text(x, y as f64, font, "start", BLACK) + gap;
    c.square((x + 5.0 * u, mid), 4.0 * u, BLACK);
    x += 14.0 * u;
    x += c.text(x, y as f64, font, "end", BLACK) + gap;
    if inp.flown.is_some() {
        c.line((x, mid), (x + 22.0 * u, mid), 1.2 * u, [60, 60, 60]);
        x += 26.0 * u;
        x += c.text(x, y as f64, font, "flown (thin, darker)", BLACK) + gap;
    }
    if removed {
        c.rect(x, mid - 6.0 * u, 12.0 * u, 12.0 * u, REMOVED);
        x += 16.0 * u;
        c.text(x, y as f64, font, "removed cells", BLACK);
    }
}

fn draw_trajectories(canvas: &mut Canvas, trajs: &TrajectorySet, to_px: &dyn Fn(f64, f64) -> (f64, f64), u: f64) {
    let thick = 2.2 * u;
    for (n, t) in trajs.trajectories.iter().enumerate() {
        let col = traj_colour(n);
        let pts: Vec<(f64, f64)> = t.poses.iter().map(|p| to_px(p.x, p.y)).collect();
        canvas.polyline(&pts, thick, col);
        // heading arrows at about eight evenly spaced poses
        let every = (t.poses.len() / 8).max(1);
        let len = 9.0 * u;
        for (k, p) in t.poses.iter().enumerate().step_by(every) {
            let (x, y) = pts[k];
            let (c, s) = (p.theta.cos(), p.theta.sin());
            let tip = (x + c * len, y + s * len);
            canvas.line((x, y), tip, 1.2 * u, col);
            let back = |side: f64| {
                let a = p.theta + std::f64::consts::PI - side * 0.45;
                (tip.0 + a.cos() * len * 0.5, tip.1 + a.sin() * len * 0.5)
            };
            canvas.triangle(back(-1.0), back(1.0), tip, col);
        }
        if let (Some(&a), Some(&b)) = (pts.first(), pts.last()) {
            canvas.disc(a, 5.0 * u, WHITE);
            canvas.disc(a, 3.8 * u, col);
            canvas.square(b, 5.0 * u, WHITE);
            canvas.square(b, 3.8 * u, col);
        }
    }
}
