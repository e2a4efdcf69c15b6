//! Coverage-gradient refinement of a planned path: projected gradient ascent (Adam) of the
//! detection objective J (the metric the benchmark scores) over the poses, with the start
//! fixed, every segment kept at its length (so the path keeps its length, less where the edge
//! of the map cuts it), and headings either along the path (their dependence on the positions
//! chained in) or free. Any single-agent planner's output can be refined; J and its gradient
//! come from the f64 twin ([`crate::reference::visibility::objective_grad`]).

use crate::reference::visibility::{objective_grad, LocalScratch};
use crate::sensor::Sensor;
use crate::trajectory::Pose;

use super::set_headings;

/// Refinement settings: `iterations` = 0 switches it off.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Refine {
    pub iterations: usize,
    /// Adam step, px.
    pub step: f64,
    /// Headings are free parameters (Adam step `step / 10` rad) instead of following the path.
    pub free_heading: bool,
}

impl Default for Refine {
    fn default() -> Self {
        Refine { iterations: 0, step: 1.0, free_heading: false }
    }
}

/// Keeps p[0], then walks the chain so that segment i is `len[i]` long (shorter only where the
/// map's edge cuts it) and every pose stays on the map.
fn project(p: &mut [Pose], len: &[f64], h: usize, w: usize) {
    for i in 1..p.len() {
        let (dx, dy) = (p[i].x - p[i - 1].x, p[i].y - p[i - 1].y);
        let l = dx.hypot(dy);
        if l > 1e-9 {
            let s = len[i] / l;
            p[i].x = p[i - 1].x + dx * s;
            p[i].y = p[i - 1].y + dy * s;
        }
        p[i].x = p[i].x.clamp(0.0, (w - 1) as f64);
        p[i].y = p[i].y.clamp(0.0, (h - 1) as f64);
    }
}

/// dJ/d(x, y) of every pose when theta_k = atan2 of the central difference of positions
/// (as [`set_headings`] sets it), from dJ/d(x, y, theta) `g`: the theta part moved onto the
/// neighbours.
pub fn path_gradient(p: &[Pose], g: &[[f64; 3]]) -> Vec<[f64; 2]> {
    let n = p.len();
    let mut out: Vec<[f64; 2]> = g.iter().map(|v| [v[0], v[1]]).collect();
    for (k, gk) in g.iter().enumerate() {
        let (a, b) = (k.saturating_sub(1), (k + 1).min(n - 1));
        let (dx, dy) = (p[b].x - p[a].x, p[b].y - p[a].y);
        let d2 = dx * dx + dy * dy;
        if d2 < 1e-12 || a == b {
            continue;
        }
        // d theta / d(dx, dy) = (-dy, dx) / d2; dx = x_b - x_a
        let (tx, ty) = (-dy / d2 * gk[2], dx / d2 * gk[2]);
        out[b][0] += tx;
        out[b][1] += ty;
        out[a][0] -= tx;
        out[a][1] -= ty;
    }
    out
}

/// The refined path (the best J seen; `poses` itself if nothing beat it). `belief` is the
/// remaining belief, row-major `h` x `w`.
pub fn refine(poses: &[Pose], belief: &[f64], h: usize, w: usize, sensor: &Sensor, r: &Refine) -> Vec<Pose> {
    let n = poses.len();
    if r.iterations == 0 || n < 3 {
        return poses.to_vec();
    }
    let len: Vec<f64> = (0..n)
        .map(|i| if i == 0 { 0.0 } else { (poses[i].x - poses[i - 1].x).hypot(poses[i].y - poses[i - 1].y) })
        .collect();
    let first = poses[0].theta;
    let mut cur = poses.to_vec();
    let mut best = (f64::NEG_INFINITY, cur.clone());
    let (b1, b2, eps) = (0.9, 0.999, 1e-12);
    let mut m = vec![[0.0f64; 3]; n];
    let mut v = vec![[0.0f64; 3]; n];
    let mut scratch = LocalScratch::default();
    for it in 0..=r.iterations {
        let (j, g3) = objective_grad(belief, h, w, &cur, sensor, &mut scratch);
        if j > best.0 {
            best = (j, cur.clone());
        }
        if it == r.iterations {
            break;
        }
        let g: Vec<[f64; 3]> =
            if r.free_heading { g3 } else { path_gradient(&cur, &g3).into_iter().map(|[x, y]| [x, y, 0.0]).collect() };
        let t = (it + 1) as i32;
        let nc = if r.free_heading { 3 } else { 2 };
        for i in 1..n {
            for c in 0..nc {
                m[i][c] = b1 * m[i][c] + (1.0 - b1) * g[i][c];
                v[i][c] = b2 * v[i][c] + (1.0 - b2) * g[i][c] * g[i][c];
                let mh = m[i][c] / (1.0 - b1.powi(t));
                let vh = v[i][c] / (1.0 - b2.powi(t));
                let d = r.step * mh / (vh.sqrt() + eps);
                match c {
                    0 => cur[i].x += d,
                    1 => cur[i].y += d,
                    _ => cur[i].theta += d / 10.0,
                }
            }
        }
        project(&mut cur, &len, h, w);
        if !r.free_heading {
            set_headings(&mut cur, first);
        }
        cur[0] = poses[0];
    }
    let mut out = best.1;
    for p in &mut out {
        p.theta = p.theta.sin().atan2(p.theta.cos());
    }
    out
}
