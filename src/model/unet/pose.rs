//! Pose features (config key `pose_grid`): the belief as each pose of the sample sees it,
//! beside the pose's own four channels at the network's input. The belief is box-filtered
//! to `pose_grid` cells on its longer side, divided by its maximum, and blurred at
//! [`SCALES`]; for each scale the features are the blurred value and its two central
//! differences times the scale (so that every feature is of order one), read bilinearly at
//! the pose's (x, y). They tell the network, at every pose and every noise level, how much
//! belief lies around it and which way more lies: the position-aligned signal that the
//! encoders' global embedding and position-free tokens give only weakly (docs/decisions.md
//! "Why the network ignores the belief"). The WGSL twin is shaders/nn_posefeat.wgsl.

/// Gaussian blur widths, in cells of the pose grid.
pub const SCALES: [f32; 3] = [1.0, 3.0, 8.0];

/// Features per scale: value, d/dx, d/dy.
pub const PER_SCALE: usize = 3;

/// Features per pose.
pub const COUNT: usize = SCALES.len() * PER_SCALE;

/// The feature planes of one belief: [`COUNT`] planes of `height` x `width`, plane-major.
#[derive(Debug, Clone, PartialEq)]
pub struct PoseMaps {
    pub height: usize,
    pub width: usize,
    pub data: Vec<f32>,
}

/// `weights` (row-major h x w) box-filtered to `oh` x `ow` (each output cell the mean of the
/// input cells it covers); unchanged where the sizes agree.
pub fn box_filter(weights: &[f32], h: usize, w: usize, oh: usize, ow: usize) -> Vec<f32> {
    if (oh, ow) == (h, w) {
        return weights.to_vec();
    }
    let mut out = vec![0f32; oh * ow];
    for (i, row) in out.chunks_mut(ow).enumerate() {
        let (y0, y1) = (i * h / oh, ((i + 1) * h / oh).max(i * h / oh + 1));
        for (j, o) in row.iter_mut().enumerate() {
            let (x0, x1) = (j * w / ow, ((j + 1) * w / ow).max(j * w / ow + 1));
            let mut s = 0f64;
            for y in y0..y1 {
                s += weights[y * w + x0..y * w + x1].iter().map(|&v| v as f64).sum::<f64>();
            }
            *o = (s / ((y1 - y0) * (x1 - x0)) as f64) as f32;
        }
    }
    out
}

/// The size a map of h x w takes when its longer side is brought down to `side` (unchanged
/// when already no longer, or when `side` is 0).
pub fn reduced_dims(h: usize, w: usize, side: usize) -> (usize, usize) {
    let long = h.max(w);
    if side == 0 || side >= long {
        return (h, w);
    }
    ((h * side).div_ceil(long).max(1), (w * side).div_ceil(long).max(1))
}

/// One axis of a Gaussian blur of width `sigma` (taps to 3 sigma), the weights renormalised
/// over the taps inside the map so that borders are not darkened.
fn blur_axis(src: &[f32], h: usize, w: usize, sigma: f32, along_x: bool) -> Vec<f32> {
    let r = (3.0 * sigma).ceil() as isize;
    let taps: Vec<f64> = (-r..=r).map(|d| (-0.5 * (d as f64 / sigma as f64).powi(2)).exp()).collect();
    let mut out = vec![0f32; h * w];
    for y in 0..h {
        for x in 0..w {
            let (mut s, mut n) = (0f64, 0f64);
            for (i, d) in (-r..=r).enumerate() {
                let (yy, xx) = if along_x { (y as isize, x as isize + d) } else { (y as isize + d, x as isize) };
                if yy >= 0 && xx >= 0 && (yy as usize) < h && (xx as usize) < w {
                    s += taps[i] * src[yy as usize * w + xx as usize] as f64;
                    n += taps[i];
                }
            }
            out[y * w + x] = (s / n) as f32;
        }
    }
    out
}

impl PoseMaps {
    /// The planes of a belief (row-major h x w, removed cells 0) on a grid of `grid` cells
    /// on its longer side.
    pub fn new(weights: &[f32], h: usize, w: usize, grid: usize) -> Self {
        let (gh, gw) = reduced_dims(h, w, grid);
        let clean: Vec<f32> = weights.iter().map(|v| if v.is_finite() { *v } else { 0.0 }).collect();
        let mut base = box_filter(&clean, h, w, gh, gw);
        let top = base.iter().fold(0f32, |m, &v| m.max(v));
        if top > 0.0 {
            base.iter_mut().for_each(|v| *v /= top);
        }
        let mut data = Vec::with_capacity(COUNT * gh * gw);
        for &s in &SCALES {
            let v = blur_axis(&blur_axis(&base, gh, gw, s, true), gh, gw, s, false);
            let at = |y: usize, x: usize| v[y * gw + x];
            data.extend_from_slice(&v);
            for y in 0..gh {
                for x in 0..gw {
                    let (l, r) = (x.saturating_sub(1), (x + 1).min(gw - 1));
                    data.push(s * (at(y, r) - at(y, l)) / (r - l).max(1) as f32);
                }
            }
            for y in 0..gh {
                for x in 0..gw {
                    let (u, d) = (y.saturating_sub(1), (y + 1).min(gh - 1));
                    data.push(s * (at(d, x) - at(u, x)) / (d - u).max(1) as f32);
                }
            }
        }
        PoseMaps { height: gh, width: gw, data }
    }

    /// The [`COUNT`] features at an encoded position (cx, cy) = (x/W - 0.5, y/H - 0.5):
    /// bilinear between cell centres, clamped to the border cells.
    pub fn at(&self, cx: f32, cy: f32) -> [f32; COUNT] {
        let (gh, gw) = (self.height, self.width);
        let axis = |c: f32, n: usize| -> (usize, usize, f32) {
            let u = ((c + 0.5) * n as f32 - 0.5).clamp(0.0, (n - 1) as f32);
            let u = if u.is_finite() { u } else { 0.0 };
            let i0 = (u.floor() as usize).min(n.saturating_sub(2));
            let i1 = (i0 + 1).min(n - 1);
            (i0, i1, u - i0 as f32)
        };
        let (x0, x1, fx) = axis(cx, gw);
        let (y0, y1, fy) = axis(cy, gh);
        let mut out = [0f32; COUNT];
        for (f, o) in out.iter_mut().enumerate() {
            let p = &self.data[f * gh * gw..(f + 1) * gh * gw];
            let top = p[y0 * gw + x0] * (1.0 - fx) + p[y0 * gw + x1] * fx;
            let bot = p[y1 * gw + x0] * (1.0 - fx) + p[y1 * gw + x1] * fx;
            *o = top * (1.0 - fy) + bot * fy;
        }
        out
    }

    /// The features of a sample (T poses of `c` channels, time-major), (T, COUNT) time-major.
    pub fn sample(&self, x: &[f32], c: usize) -> Vec<f32> {
        x.chunks(c).flat_map(|p| self.at(p[0], p[1])).collect()
    }
}
