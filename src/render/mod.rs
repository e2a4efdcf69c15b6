//! Offscreen renders: the paper's three panels (belief | visibility | belief left after
//! observation) with trajectories, heading arrows, start/end markers and a colour bar;
//! optionally the belief blended over an RGB image, I = (1 - rho) I/255 + rho phi(B).

mod draw;

use image::{Rgb, RgbImage};

use crate::error::{Error, Result};
use crate::trajectory::TrajectorySet;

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
    /// RGB image already resized to width x height, and the blending rho.
    pub overlay: Option<(&'a RgbImage, f64)>,
    /// Flown paths in grid px (col, row), one per trajectory in the same order, drawn thin
    /// and darker over the planned ones.
    pub flown: Option<&'a [Vec<(f64, f64)>]>,
}

/// Size of one panel in output pixels: maps are scaled to between 256 and 768 px.
fn panel_scale(h: usize, w: usize) -> f64 {
    let m = h.max(w) as f64;
    if m < 256.0 {
        (256.0 / m).ceil()
    } else if m > 768.0 {
        768.0 / m
    } else {
        1.0
    }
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

/// Renders the three panels side by side plus a colour bar.
pub fn render_panels(inp: &RenderInput) -> Result<RgbImage> {
    let (h, w) = (inp.height, inp.width);
    if inp.belief.len() != h * w || inp.visibility.len() != h * w {
        return Err(Error::invalid("render", "belief / visibility sizes do not match the map"));
    }
    let bmax = inp.belief.iter().copied().filter(|v| !v.is_nan()).fold(0.0f32, f32::max);
    let norm = if bmax > 1.0 { bmax as f64 } else { 1.0 };
    let scale = panel_scale(h, w);
    let (pw, ph) = (((w as f64) * scale).round() as u32, ((h as f64) * scale).round() as u32);
    let margin = 8u32;
    let bar_w = 56u32;
    let title_h = 14u32;
    let (iw, ih) = (margin + 3 * (pw + margin) + bar_w, title_h + ph + 2 * margin);
    let mut canvas = Canvas::new(iw, ih, [255, 255, 255]);
    let panels: [(&str, Box<dyn Fn(usize) -> [u8; 3]>); 3] = [
        (
            if inp.overlay.is_some() { "belief over image" } else { "belief" },
            Box::new(|k: usize| {
                let b = inp.belief[k];
                match inp.overlay {
                    Some((img, rho)) => overlay_pixel(img.get_pixel((k % w) as u32, (k / w) as u32).0, b, norm, rho),
                    None if b.is_nan() => REMOVED,
                    None => to_u8(colormap(b as f64 / norm)),
                }
            }),
        ),
        ("visibility", Box::new(|k: usize| to_u8(colormap(inp.visibility[k] as f64)))),
        (
            "belief left",
            Box::new(|k: usize| {
                let b = inp.belief[k];
                if b.is_nan() {
                    REMOVED
                } else {
                    to_u8(colormap(b as f64 / norm * (1.0 - inp.visibility[k] as f64)))
                }
            }),
        ),
    ];
    for (n, (title, colour)) in panels.iter().enumerate() {
        let x0 = margin + n as u32 * (pw + margin);
        let y0 = title_h + margin;
        for py in 0..ph {
            let i = (((py as f64 + 0.5) / scale) as usize).min(h - 1);
            for px in 0..pw {
                let j = (((px as f64 + 0.5) / scale) as usize).min(w - 1);
                canvas.put(x0 + px, y0 + py, colour(i * w + j));
            }
        }
        draw_text(&mut canvas, x0, 3, title, [0, 0, 0]);
        let to_px = |x: f64, y: f64| (x0 as f64 + (x + 0.5) * scale, y0 as f64 + (y + 0.5) * scale);
        canvas.set_clip(x0, y0, x0 + pw, y0 + ph);
        draw_trajectories(&mut canvas, inp.trajectories, &to_px, scale);
        if let Some(flown) = inp.flown {
            for (n, path) in flown.iter().enumerate() {
                let col = traj_colour(n).map(|c| c / 2);
                let pts: Vec<(f64, f64)> = path.iter().map(|&(x, y)| to_px(x, y)).collect();
                for s in pts.windows(2) {
                    canvas.line(s[0], s[1], 1.0, col);
                }
            }
        }
        canvas.clear_clip();
    }
    // colour bar: value 1 (or the map maximum) at the top
    let bx = margin + 3 * (pw + margin);
    let by = title_h + margin;
    for py in 0..ph {
        let v = 1.0 - py as f64 / (ph - 1).max(1) as f64;
        let c = to_u8(colormap(v));
        for px in 0..14 {
            canvas.put(bx + px, by + py, c);
        }
    }
    let top = if norm > 1.0 { format!("{norm:.3}") } else { "1".into() };
    let mid = if norm > 1.0 { format!("{:.3}", norm / 2.0) } else { "0.5".into() };
    for (label, frac) in [(top.as_str(), 0.0), (mid.as_str(), 0.5), ("0", 1.0)] {
        let y = by + ((ph - 1) as f64 * frac) as u32;
        for px in 14..18 {
            canvas.put(bx + px, y, [0, 0, 0]);
        }
        draw_text(&mut canvas, bx + 20, y.saturating_sub(3), label, [0, 0, 0]);
    }
    Ok(canvas.into_image())
}

fn draw_trajectories(canvas: &mut Canvas, trajs: &TrajectorySet, to_px: &dyn Fn(f64, f64) -> (f64, f64), scale: f64) {
    let thick = (scale * 0.6).clamp(1.0, 2.5);
    for (n, t) in trajs.trajectories.iter().enumerate() {
        let col = traj_colour(n);
        let pts: Vec<(f64, f64)> = t.poses.iter().map(|p| to_px(p.x, p.y)).collect();
        for s in pts.windows(2) {
            canvas.line(s[0], s[1], thick, col);
        }
        // heading arrows at about eight evenly spaced poses
        let every = (t.poses.len() / 8).max(1);
        let len = 7.0 + 2.0 * scale;
        for (k, p) in t.poses.iter().enumerate().step_by(every) {
            let (x, y) = pts[k];
            let (c, s) = (p.theta.cos(), p.theta.sin());
            let tip = (x + c * len, y + s * len);
            canvas.line((x, y), tip, 1.0, col);
            for side in [-1.0f64, 1.0] {
                let a = p.theta + std::f64::consts::PI - side * 0.5;
                canvas.line(tip, (tip.0 + a.cos() * len * 0.45, tip.1 + a.sin() * len * 0.45), 1.0, col);
            }
        }
        if let (Some(&a), Some(&b)) = (pts.first(), pts.last()) {
            canvas.disc(a, 4.0, [255, 255, 255]);
            canvas.disc(a, 3.0, col);
            canvas.square(b, 4.0, [255, 255, 255]);
            canvas.square(b, 3.0, col);
        }
    }
}

pub(crate) type Pixel = Rgb<u8>;
