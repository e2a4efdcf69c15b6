//! The mission render: the image at its own resolution under the belief overlay, every
//! drone's planned (thick) and flown (thin, darker) path in its colour, the home, the
//! targets and the detection marked, a scale bar in metres, a north arrow, a labelled colour
//! bar, a legend and a title.

use image::RgbImage;

use super::{colour_bar, overlay_pixel, scale_bar, traj_colour, Canvas, BLACK, WHITE};
use crate::error::{Error, Result};
use crate::map::BeliefMap;
use crate::trajectory::Pose;
use crate::units::GridScale;

pub struct MissionView<'a> {
    pub image: &'a RgbImage,
    pub belief: &'a BeliefMap,
    /// Scale of the belief grid and of the image's pixels.
    pub grid: GridScale,
    pub image_scale: GridScale,
    /// Planned paths, grid poses, one per drone.
    pub planned: &'a [Vec<Pose>],
    /// Flown positions, ENU metres, one per drone.
    pub flown: &'a [Vec<[f64; 2]>],
    pub home: [f64; 2],
    pub targets: &'a [[f64; 2]],
    /// Where the detection happened and by which drone (0-based).
    pub detection: Option<([f64; 2], usize)>,
    pub title: String,
}

const TARGET: [u8; 3] = [230, 20, 20];

pub fn render(v: &MissionView) -> Result<RgbImage> {
    Ok(draw(v, false)?.into_image())
}

/// [`render`] as SVG: the image and belief one embedded raster, the rest vectors.
pub fn render_svg(v: &MissionView) -> Result<String> {
    draw(v, true)?.into_svg()
}

fn draw(v: &MissionView, svg: bool) -> Result<Canvas> {
    let (iw, ih) = (v.image.width(), v.image.height());
    if iw == 0 || ih == 0 || v.belief.data.len() != v.belief.height * v.belief.width {
        return Err(Error::invalid("render", "empty image or a belief that does not match its size"));
    }
    // at the image's own resolution, at most 2048 px on the long side
    let scale = (2048.0 / iw.max(ih) as f64).min(1.0);
    let (pw, ph) = ((iw as f64 * scale).round() as u32, (ih as f64 * scale).round() as u32);
    let u = (pw.max(ph) as f64 / 512.0).clamp(0.75, 2.0);
    let font = 14.0 * u;
    let margin = (12.0 * u) as u32;
    let title_h = (font * 1.8) as u32;
    let bar_w = (90.0 * u) as u32;
    let legend_h = (font * 1.9) as u32 * 2;
    let (cw, ch) = (margin * 2 + pw + bar_w, title_h + ph + 2 * margin + legend_h);
    let mut c = if svg { Canvas::new_svg(cw, ch, WHITE) } else { Canvas::new(cw, ch, WHITE) };
    let (bh, bw) = (v.belief.height, v.belief.width);
    let bmax = v.belief.data.iter().copied().filter(|x| !x.is_nan()).fold(0.0f32, f32::max);
    let norm = if bmax > 1.0 { bmax as f64 } else { 1.0 };
    let (x0, y0) = (margin, title_h + margin);
    let m_img = v.image_scale.metres_per_px;
    // ENU -> output pixel
    let to_px = |e: f64, n: f64| {
        let col = (e - v.image_scale.origin[0]) / m_img + 0.5;
        let row = (v.image_scale.origin[1] - n) / m_img + 0.5;
        (x0 as f64 + col * scale, y0 as f64 + row * scale)
    };
    let (left, top) = (v.image_scale.origin[0] - m_img / 2.0, v.image_scale.origin[1] + m_img / 2.0);
    for py in 0..ph {
        let iy = ((py as f64 / scale) as u32).min(ih - 1);
        for px in 0..pw {
            let ix = ((px as f64 / scale) as u32).min(iw - 1);
            // the belief cell under this image pixel's centre
            let e = left + (ix as f64 + 0.5) * m_img;
            let n = top - (iy as f64 + 0.5) * m_img;
            let g = v.grid.to_grid(e, n, 0.0);
            let (i, j) =
                (g.y.round().clamp(0.0, (bh - 1) as f64) as usize, g.x.round().clamp(0.0, (bw - 1) as f64) as usize);
            c.put(x0 + px, y0 + py, overlay_pixel(v.image.get_pixel(ix, iy).0, v.belief.data[i * bw + j], norm, 0.45));
        }
    }
    c.set_clip(x0, y0, x0 + pw, y0 + ph);
    for (d, p) in v.planned.iter().enumerate() {
        let pts: Vec<(f64, f64)> = p
            .iter()
            .map(|q| {
                let e = v.grid.to_enu(*q);
                to_px(e[0], e[1])
            })
            .collect();
        c.polyline(&pts, 3.0 * u, WHITE);
        c.polyline(&pts, 2.0 * u, traj_colour(d));
    }
    for (d, f) in v.flown.iter().enumerate() {
        let pts: Vec<(f64, f64)> = f.iter().map(|q| to_px(q[0], q[1])).collect();
        c.polyline(&pts, 1.2 * u, traj_colour(d).map(|x| x / 2));
    }
    let h = to_px(v.home[0], v.home[1]);
    c.square(h, 7.0 * u, WHITE);
    c.square(h, 5.0 * u, BLACK);
    for t in v.targets {
        let p = to_px(t[0], t[1]);
        c.disc(p, 9.0 * u, WHITE);
        c.disc(p, 7.0 * u, TARGET);
    }
    if let Some((at, d)) = v.detection {
        let p = to_px(at[0], at[1]);
        c.triangle((p.0 - 8.0 * u, p.1 + 7.0 * u), (p.0 + 8.0 * u, p.1 + 7.0 * u), (p.0, p.1 - 9.0 * u), WHITE);
        c.triangle(
            (p.0 - 6.0 * u, p.1 + 5.0 * u),
            (p.0 + 6.0 * u, p.1 + 5.0 * u),
            (p.0, p.1 - 6.5 * u),
            traj_colour(d),
        );
    }
    c.clear_clip();
    scale_bar(&mut c, x0, y0, pw, ph, m_img / scale, font, u);
    colour_bar(&mut c, x0 + pw + margin, y0, ph, norm, font, u);
    c.text(x0 as f64, (margin / 2) as f64, font * 1.1, &v.title, BLACK);
    // legend: drones on the first row, markers on the second
    let mut x = x0 as f64;
    let (row1, row2) = ((y0 + ph + margin) as f64, (y0 + ph + margin) as f64 + font * 1.9);
    let gap = 16.0 * u;
    for d in 0..v.planned.len().min(16) {
        let mid = row1 + font * 0.55;
        c.line((x, mid), (x + 22.0 * u, mid), 2.5 * u, traj_colour(d));
        x += 26.0 * u;
        x += c.text(x, row1, font, &format!("drone {}", d + 1), BLACK) + gap;
    }
    let mid = row2 + font * 0.55;
    let mut x = x0 as f64;
    c.line((x, mid), (x + 22.0 * u, mid), 1.2 * u, [60, 60, 60]);
    x += 26.0 * u;
    x += c.text(x, row2, font, "flown (thin)", BLACK) + gap;
    c.square((x + 5.0 * u, mid), 5.0 * u, BLACK);
    x += 14.0 * u;
    x += c.text(x, row2, font, "home", BLACK) + gap;
    c.disc((x + 5.0 * u, mid), 6.0 * u, TARGET);
    x += 16.0 * u;
    x += c.text(x, row2, font, "target", BLACK) + gap;
    c.triangle((x, mid + 5.0 * u), (x + 12.0 * u, mid + 5.0 * u), (x + 6.0 * u, mid - 6.0 * u), BLACK);
    x += 16.0 * u;
    c.text(x, row2, font, "first detection", BLACK);
    Ok(c)
}

/// One drone's flown states for the animation: time (s), ENU position, ENU yaw.
pub type Track = Vec<(f64, [f64; 2], f64)>;

/// The flight as animation frames: the belief over the image at `side` px, every drone's
/// trail and position at `frames` instants over the mission, the cells its camera has seen
/// (ground range `range_m`, field of view `fov_deg`) cleared of the belief as it flies.
pub fn animate(
    v: &MissionView,
    tracks: &[Track],
    range_m: f64,
    fov_deg: f64,
    frames: usize,
    side: u32,
) -> Result<Vec<RgbImage>> {
    let (iw, ih) = (v.image.width(), v.image.height());
    if iw == 0 || ih == 0 || frames == 0 || side < 32 {
        return Err(Error::invalid("gif", "an empty image, no frames or a side under 32 px"));
    }
    let scale = side as f64 / iw.max(ih) as f64;
    let (pw, ph) = (((iw as f64) * scale).round().max(1.0) as u32, ((ih as f64) * scale).round().max(1.0) as u32);
    let (bh, bw) = (v.belief.height, v.belief.width);
    let bmax = v.belief.data.iter().copied().filter(|x| !x.is_nan()).fold(0.0f32, f32::max);
    let norm = if bmax > 1.0 { bmax as f64 } else { 1.0 };
    let m_img = v.image_scale.metres_per_px;
    let (left, top) = (v.image_scale.origin[0] - m_img / 2.0, v.image_scale.origin[1] + m_img / 2.0);
    // per output pixel: the image's colour and its belief cell
    let mut base = Vec::with_capacity((pw * ph) as usize);
    for py in 0..ph {
        let iy = ((py as f64 / scale) as u32).min(ih - 1);
        for px in 0..pw {
            let ix = ((px as f64 / scale) as u32).min(iw - 1);
            let g = v.grid.to_grid(left + (ix as f64 + 0.5) * m_img, top - (iy as f64 + 0.5) * m_img, 0.0);
            let cell = g.y.round().clamp(0.0, (bh - 1) as f64) as usize * bw
                + g.x.round().clamp(0.0, (bw - 1) as f64) as usize;
            base.push((v.image.get_pixel(ix, iy).0, cell));
        }
    }
    let end = tracks.iter().filter_map(|t| t.last().map(|s| s.0)).fold(0.0, f64::max);
    let to_px = |e: f64, n: f64| ((e - left) / m_img * scale, (top - n) / m_img * scale);
    let half = (fov_deg / 2.0).to_radians();
    let r_cells = v.grid.px(range_m);
    let mut seen = vec![false; bh * bw];
    let mut next = vec![0usize; tracks.len()];
    let u = (side as f64 / 512.0).clamp(0.5, 2.0);
    let mut out = Vec::with_capacity(frames);
    for f in 0..frames {
        let t = end * (f + 1) as f64 / frames as f64;
        // the cells seen up to t
        for (d, tr) in tracks.iter().enumerate() {
            while next[d] < tr.len() && tr[next[d]].0 <= t {
                let (_, p, yaw) = tr[next[d]];
                let g = v.grid.to_grid(p[0], p[1], yaw);
                let (i0, i1) =
                    ((g.y - r_cells).floor().max(0.0) as usize, ((g.y + r_cells).ceil() as usize).min(bh - 1));
                let (j0, j1) =
                    ((g.x - r_cells).floor().max(0.0) as usize, ((g.x + r_cells).ceil() as usize).min(bw - 1));
                for i in i0..=i1 {
                    for j in j0..=j1 {
                        let (dx, dy) = (j as f64 - g.x, i as f64 - g.y);
                        let off = (dy.atan2(dx) - g.theta + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU)
                            - std::f64::consts::PI;
                        if dx.hypot(dy) <= r_cells && off.abs() <= half {
                            seen[i * bw + j] = true;
                        }
                    }
                }
                next[d] += 1;
            }
        }
        let mut c = Canvas::new(pw, ph, WHITE);
        for (k, &(px, cell)) in base.iter().enumerate() {
            let b = if seen[cell] { f32::NAN } else { v.belief.data[cell] };
            c.put(k as u32 % pw, k as u32 / pw, overlay_pixel(px, b, norm, 0.5));
        }
        for (d, tr) in tracks.iter().enumerate() {
            let pts: Vec<(f64, f64)> = tr[..next[d]].iter().step_by(5).map(|s| to_px(s.1[0], s.1[1])).collect();
            c.polyline(&pts, 1.5 * u, traj_colour(d));
            if let Some(s) = tr[..next[d]].last() {
                let p = to_px(s.1[0], s.1[1]);
                c.disc(p, 5.0 * u, WHITE);
                c.disc(p, 3.5 * u, traj_colour(d));
            }
        }
        for tg in v.targets {
            let p = to_px(tg[0], tg[1]);
            c.disc(p, 4.5 * u, WHITE);
            c.disc(p, 3.5 * u, TARGET);
        }
        let h = to_px(v.home[0], v.home[1]);
        c.square(h, 4.0 * u, BLACK);
        let label = format!("t = {t:.0} s");
        c.rect(2.0 * u, 2.0 * u, c.text_width(13.0 * u, &label) + 8.0 * u, 19.0 * u, BLACK);
        c.text(6.0 * u, 4.0 * u, 13.0 * u, &label, WHITE);
        out.push(c.into_image());
    }
    Ok(out)
}
