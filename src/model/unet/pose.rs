//! Pose features (config key `pose_grid`): the belief as each pose of the sample sees it,
//! beside the pose's own four channels at the network's input. The belief is box-filtered
//! to `pose_grid` cells on its longer side, divided by its maximum, and blurred at
//! [`SCALES`]; for each scale the features are the blurred value and its two central
//! differences times the scale (so that every feature is of order one), read bilinearly at
//! the pose's (x, y). They tell the network, at every pose and every noise level, how much
//! belief lies around it and which way more lies: the position-aligned signal that the
//! encoders' global embedding and position-free tokens give only weakly (docs/decisions.md
//! "Why the network ignores the belief"). The WGSL twin is shaders/nn_posefeat.wgsl.

use crate::map::{box_filter, gaussian_blur_axis, reduced_dims, Edge};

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
            // both passes rounded to f32, as the shipped network's features were made
            let pass = |src: &[f32], along_x: bool| -> Vec<f32> {
                let src: Vec<f64> = src.iter().map(|&v| v as f64).collect();
                gaussian_blur_axis(&src, gh, gw, s as f64, along_x, Edge::Drop).into_iter().map(|v| v as f32).collect()
            };
            let v = pass(&pass(&base, true), false);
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
