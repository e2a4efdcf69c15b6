//! Minimal PNG plots for benchmark reports: points (or lines) per series with axes, tick
//! labels and a legend, drawn with the render module's canvas and bitmap font.

use image::RgbImage;

use crate::render::{draw_text, traj_colour, Canvas};

fn nice_range(lo: f64, hi: f64) -> (f64, f64) {
    if !(lo.is_finite() && hi.is_finite()) {
        return (0.0, 1.0);
    }
    if hi - lo < 1e-12 {
        return (lo - 0.5, hi + 0.5);
    }
    let pad = (hi - lo) * 0.05;
    (lo - pad, hi + pad)
}

fn label(v: f64) -> String {
    if v.abs() >= 100.0 {
        format!("{v:.0}")
    } else if v.abs() >= 1.0 {
        format!("{v:.1}")
    } else {
        format!("{v:.2}")
    }
}

/// A 640 x 420 plot of `series` (name, points); `lines` joins each series' points in order.
pub fn scatter(title: &str, series: &[(String, Vec<(f64, f64)>)], lines: bool) -> RgbImage {
    let (w, h) = (640u32, 420u32);
    let (l, r, t, b) = (60u32, 150u32, 30u32, 40u32);
    let mut c = Canvas::new(w, h, [255, 255, 255]);
    let pts = series.iter().flat_map(|s| s.1.iter()).filter(|p| p.0.is_finite() && p.1.is_finite());
    let (mut x0, mut x1, mut y0, mut y1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
    for &(x, y) in pts {
        (x0, x1, y0, y1) = (x0.min(x), x1.max(x), y0.min(y), y1.max(y));
    }
    let (x0, x1) = nice_range(x0, x1);
    let (y0, y1) = nice_range(y0, y1);
    let (pw, ph) = ((w - l - r) as f64, (h - t - b) as f64);
    let to = |x: f64, y: f64| (l as f64 + (x - x0) / (x1 - x0) * pw, t as f64 + (1.0 - (y - y0) / (y1 - y0)) * ph);
    draw_text(&mut c, l, 8, title, [0, 0, 0]);
    c.line((l as f64, t as f64), (l as f64, (h - b) as f64), 1.0, [0, 0, 0]);
    c.line((l as f64, (h - b) as f64), ((w - r) as f64, (h - b) as f64), 1.0, [0, 0, 0]);
    for k in 0..=4 {
        let f = k as f64 / 4.0;
        let (xv, yv) = (x0 + f * (x1 - x0), y0 + f * (y1 - y0));
        let (px, _) = to(xv, y0);
        let (_, py) = to(x0, yv);
        c.line((px, (h - b) as f64), (px, (h - b + 4) as f64), 1.0, [0, 0, 0]);
        draw_text(&mut c, (px as u32).saturating_sub(12), h - b + 8, &label(xv), [0, 0, 0]);
        c.line(((l - 4) as f64, py), (l as f64, py), 1.0, [0, 0, 0]);
        draw_text(&mut c, 4, (py as u32).saturating_sub(5), &label(yv), [0, 0, 0]);
    }
    for (n, (name, p)) in series.iter().enumerate() {
        let col = traj_colour(n);
        let ok: Vec<(f64, f64)> =
            p.iter().copied().filter(|q| q.0.is_finite() && q.1.is_finite()).map(|(x, y)| to(x, y)).collect();
        if lines {
            for s in ok.windows(2) {
                c.line(s[0], s[1], 2.0, col);
            }
        }
        for &q in &ok {
            c.disc(q, 2.5, col);
        }
        let ly = t + 10 + n as u32 * 16;
        c.square(((w - r + 14) as f64, ly as f64 + 4.0), 4.0, col);
        draw_text(&mut c, w - r + 24, ly, name, [0, 0, 0]);
    }
    c.into_image()
}
