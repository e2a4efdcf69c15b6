//! CPU twin (f64) of the visibility kernels (shaders/vis_*.wgsl, shaders/common/sensor.wgsl).
//! The per pose-cell math reads like sensor.wgsl; the tile binning of vis_bin becomes a
//! per-row filter of the poses whose row distance is within r_cut, which selects the same
//! pose-cell pairs after the per-cell cut.

use rayon::prelude::*;

use crate::map::BeliefMap;
use crate::sensor::{Sensor, D2_MIN, EPS_J, V_MAX};
use crate::trajectory::Pose;

/// Belief-weighted and plain sums of one forward pass.
#[derive(Debug, Clone, PartialEq)]
pub struct VisSums {
    /// Per trajectory: (sum B V_b, sum V_b).
    pub per_traj: Vec<(f64, f64)>,
    pub union_bv: f64,
    pub union_v: f64,
    pub belief: f64,
}

impl VisSums {
    /// The joint coverage objective J = sum(B V_union) / (sum B + eps).
    pub fn objective(&self) -> f64 {
        self.union_bv / (self.belief + EPS_J)
    }
}

fn sigmoid(z: f64) -> f64 {
    1.0 / (1.0 + (-z.clamp(-80.0, 80.0)).exp())
}

fn sign0(x: f64) -> f64 {
    if x > 0.0 {
        1.0
    } else if x < 0.0 {
        -1.0
    } else {
        0.0
    }
}

/// Pose prepared as vis_poses does: position and heading vector.
#[derive(Clone, Copy)]
struct P4 {
    x: f64,
    y: f64,
    c: f64,
    s: f64,
}

fn prep(p: &Pose) -> P4 {
    P4 { x: p.x, y: p.y, c: p.theta.cos(), s: p.theta.sin() }
}

/// The sensor constants as the kernels see them.
#[derive(Clone, Copy)]
struct S {
    r_max: f64,
    half_fov: f64,
    k_r: f64,
    k_theta: f64,
    r_cut: f64,
}

impl From<&Sensor> for S {
    fn from(s: &Sensor) -> Self {
        S { r_max: s.r_max, half_fov: s.half_fov(), k_r: s.k_r, k_theta: s.k_theta, r_cut: s.r_cut() }
    }
}

/// V_t of the cell centred at (cx, cy) seen from `q` (twin of `pose_miss` in
/// shaders/common/sensor.wgsl, which gives 1 - V_t).
fn pose_visibility(s: &S, cx: f64, cy: f64, q: &P4) -> f64 {
    pose_visibility_grad(s, cx, cy, q)[0]
}

/// [V, dV/dx, dV/dy, dV/dtheta] (twin of `pose_grad_weighted`, which gives the derivatives
/// times B Q / (1 - V_t)).
fn pose_visibility_grad(s: &S, cx: f64, cy: f64, q: &P4) -> [f64; 4] {
    let dx = cx - q.x;
    let dy = cy - q.y;
    let d2 = dx * dx + dy * dy;
    if d2 > s.r_cut * s.r_cut {
        return [0.0; 4];
    }
    let d = d2.sqrt();
    let r = sigmoid(s.k_r * (s.r_max - d));
    let cr = q.c * dy - q.s * dx;
    let dt = q.c * dx + q.s * dy;
    let tiny = d2 < D2_MIN;
    let ang = if tiny { 0.0 } else { cr.atan2(dt) };
    let a = sigmoid(s.k_theta * (s.half_fov - ang.abs()));
    let v = r * a;
    if v >= V_MAX {
        return [V_MAX, 0.0, 0.0, 0.0];
    }
    let dv_dd = -a * s.k_r * r * (1.0 - r);
    let dv_dang = -r * s.k_theta * a * (1.0 - a) * sign0(ang);
    let (inv_d, inv_d2) = if tiny { (0.0, 0.0) } else { (1.0 / d, 1.0 / d2) };
    [v, dv_dd * (-dx * inv_d) + dv_dang * (dy * inv_d2), dv_dd * (-dy * inv_d) + dv_dang * (-dx * inv_d2), -dv_dang]
}

/// Forward result of the twin.
#[derive(Debug, Clone)]
pub struct RefForward {
    pub height: usize,
    pub width: usize,
    /// V_b, K x H x W.
    pub traj_maps: Vec<f64>,
    /// log(1 - V_union) per cell.
    pub logq: Vec<f64>,
    pub sums: VisSums,
}

impl RefForward {
    pub fn union_map(&self) -> Vec<f64> {
        self.logq.iter().map(|l| -l.exp_m1()).collect()
    }
    pub fn objective(&self) -> f64 {
        self.sums.objective()
    }
}

/// Per-trajectory and union visibility with their sums (twin of vis_forward + vis_reduce).
pub fn forward(belief: &BeliefMap, trajs: &[Vec<Pose>], sensor: &Sensor) -> RefForward {
    let s = S::from(sensor);
    let (h, w, k) = (belief.height, belief.width, trajs.len());
    let weights: Vec<f64> = belief.weights().into_iter().map(f64::from).collect();
    let prepared: Vec<Vec<P4>> = trajs.iter().map(|t| t.iter().map(prep).collect()).collect();
    // rows[i] = (per-traj V_b of the row, logq of the row)
    let rows: Vec<(Vec<f64>, Vec<f64>)> = (0..h)
        .into_par_iter()
        .map(|i| {
            let cy = i as f64;
            let mut vb = vec![0.0; k * w];
            let mut lq = vec![0.0; w];
            for (b, traj) in prepared.iter().enumerate() {
                let near: Vec<&P4> = traj.iter().filter(|q| (q.y - cy).abs() <= s.r_cut).collect();
                for j in 0..w {
                    let cx = j as f64;
                    let mut lb = 0.0;
                    for q in &near {
                        lb += (-pose_visibility(&s, cx, cy, q)).ln_1p();
                    }
                    vb[b * w + j] = -lb.exp_m1();
                    lq[j] += lb;
                }
            }
            (vb, lq)
        })
        .collect();
    let mut traj_maps = vec![0.0; k * h * w];
    let mut logq = vec![0.0; h * w];
    for (i, (vb, lq)) in rows.into_iter().enumerate() {
        for b in 0..k {
            traj_maps[b * h * w + i * w..b * h * w + (i + 1) * w].copy_from_slice(&vb[b * w..(b + 1) * w]);
        }
        logq[i * w..(i + 1) * w].copy_from_slice(&lq);
    }
    let per_traj = (0..k)
        .map(|b| {
            let m = &traj_maps[b * h * w..(b + 1) * h * w];
            (m.iter().zip(&weights).map(|(v, bw)| v * bw).sum(), m.iter().sum())
        })
        .collect();
    let union: Vec<f64> = logq.iter().map(|l| -l.exp_m1()).collect();
    let sums = VisSums {
        per_traj,
        union_bv: union.iter().zip(&weights).map(|(v, bw)| v * bw).sum(),
        union_v: union.iter().sum(),
        belief: weights.iter().sum(),
    };
    RefForward { height: h, width: w, traj_maps, logq, sums }
}

/// dJ/d(x, y, theta) for every pose, trajectories concatenated (twin of vis_grad).
pub fn gradient(belief: &BeliefMap, trajs: &[Vec<Pose>], sensor: &Sensor, fwd: &RefForward) -> Vec<[f64; 3]> {
    let s = S::from(sensor);
    let (h, w) = (belief.height as i64, belief.width as i64);
    let weights = belief.weights();
    let win = sensor.r_cut().ceil() as i64;
    let scale = 1.0 / (fwd.sums.belief + EPS_J);
    let poses: Vec<P4> = trajs.iter().flatten().map(prep).collect();
    // B * Q = B (1 - V_union), as vis_forward stores it in logq[cell].y
    let bq: Vec<f64> = fwd.logq.iter().zip(&weights).map(|(l, &b)| b as f64 * l.exp()).collect();
    poses
        .par_iter()
        .map(|q| {
            let mut g = [0.0f64; 3];
            let fx = q.x.clamp(-1e7, 1e7).floor() as i64;
            let fy = q.y.clamp(-1e7, 1e7).floor() as i64;
            for row in (fy - win).max(0)..=(fy + win + 1).min(h - 1) {
                for col in (fx - win).max(0)..=(fx + win + 1).min(w - 1) {
                    let cell = (row * w + col) as usize;
                    let pc = pose_visibility_grad(&s, col as f64, row as f64, q);
                    let wgt = bq[cell] / (1.0 - pc[0]);
                    g[0] += wgt * pc[1];
                    g[1] += wgt * pc[2];
                    g[2] += wgt * pc[3];
                }
            }
            g.map(|v| v * scale)
        })
        .collect()
}

/// J alone, for finite differences.
pub fn objective(belief: &BeliefMap, trajs: &[Vec<Pose>], sensor: &Sensor) -> f64 {
    forward(belief, trajs, sensor).objective()
}

/// The exact model without the r_cut cut (every pose-cell pair), for testing the cut's error.
pub fn objective_uncut(belief: &BeliefMap, trajs: &[Vec<Pose>], sensor: &Sensor) -> f64 {
    let mut s = S::from(sensor);
    s.r_cut = f64::INFINITY;
    let weights = belief.weights();
    let (h, w) = (belief.height, belief.width);
    let poses: Vec<P4> = trajs.iter().flatten().map(prep).collect();
    let num: f64 = (0..h * w)
        .into_par_iter()
        .map(|cell| {
            let (cx, cy) = ((cell % w) as f64, (cell / w) as f64);
            let l: f64 = poses.iter().map(|q| (-pose_visibility(&s, cx, cy, q)).ln_1p()).sum();
            weights[cell] as f64 * -l.exp_m1()
        })
        .sum();
    let den: f64 = weights.iter().map(|&v| v as f64).sum();
    num / (den + EPS_J)
}

/// Calls `f(cell, value)` for every cell of an `h` x `w` map within r_cut of `pose` where
/// `eval(sensor, x, y, pose)` gives a value.
fn walk_disc<T>(
    h: usize,
    w: usize,
    pose: &Pose,
    sensor: &Sensor,
    eval: impl Fn(&S, f64, f64, &P4) -> Option<T>,
    mut f: impl FnMut(usize, T),
) {
    let s = S::from(sensor);
    let q = prep(pose);
    let r = s.r_cut;
    let (i0, i1) = ((q.y - r).floor().max(0.0), (q.y + r).ceil().min(h as f64 - 1.0));
    let (j0, j1) = ((q.x - r).floor().max(0.0), (q.x + r).ceil().min(w as f64 - 1.0));
    if i1 < i0 || j1 < j0 {
        return;
    }
    for i in i0 as usize..=i1 as usize {
        for j in j0 as usize..=j1 as usize {
            if let Some(v) = eval(&s, j as f64, i as f64, &q) {
                f(i * w + j, v);
            }
        }
    }
}

/// Calls `f(cell, V_t)` for every cell of an `h` x `w` map within r_cut of `pose` where V_t > 0.
fn for_disc(h: usize, w: usize, pose: &Pose, sensor: &Sensor, f: impl FnMut(usize, f64)) {
    let eval = |s: &S, x, y, q: &P4| Some(pose_visibility(s, x, y, q)).filter(|&v| v > 0.0);
    walk_disc(h, w, pose, sensor, eval, f);
}

/// As [`for_disc`] with `f(cell, [V_t, dV/dx, dV/dy, dV/dtheta])`.
fn for_disc_grad(h: usize, w: usize, pose: &Pose, sensor: &Sensor, f: impl FnMut(usize, [f64; 4])) {
    let eval = |s: &S, x, y, q: &P4| Some(pose_visibility_grad(s, x, y, q)).filter(|pc| pc[0] > 0.0);
    walk_disc(h, w, pose, sensor, eval, f);
}

/// Scratch of [`objective_grad`], kept between calls of a refinement loop.
#[derive(Default)]
pub struct LocalScratch {
    /// Per pose: (cell, [log(1 - V_t), dV/dx, dV/dy, dV/dtheta, the last three / (1 - V_t)]).
    pairs: Vec<Vec<(u32, [f64; 4])>>,
    /// B (1 - V_union) per cell.
    bq: Vec<f64>,
}

/// J of one trajectory on a plain belief (row-major `h` x `w`, removed cells 0) and dJ/d(x, y,
/// theta) of each of its poses: the pose-cell pairs of [`forward`] and [`gradient`], each
/// evaluated once (pose by pose over its disc) and kept for the gradient, without the maps;
/// for refinement loops.
pub fn objective_grad(
    belief: &[f64],
    h: usize,
    w: usize,
    poses: &[Pose],
    sensor: &Sensor,
    scratch: &mut LocalScratch,
) -> (f64, Vec<[f64; 3]>) {
    let LocalScratch { pairs, bq } = scratch;
    pairs.resize_with(poses.len(), Vec::new);
    pairs.par_iter_mut().zip(poses).for_each(|(list, p)| {
        list.clear();
        for_disc_grad(h, w, p, sensor, |c, pc| {
            let inv = 1.0 / (1.0 - pc[0]);
            list.push((c as u32, [(-pc[0]).ln_1p(), pc[1] * inv, pc[2] * inv, pc[3] * inv]));
        });
    });
    // bq first holds log(1 - V_union)
    bq.clear();
    bq.resize(h * w, 0.0);
    for list in pairs.iter() {
        for (c, pc) in list {
            bq[*c as usize] += pc[0];
        }
    }
    let total: f64 = belief.iter().sum();
    let scale = 1.0 / (total + EPS_J);
    let mut seen = 0.0;
    for (q, b) in bq.iter_mut().zip(belief) {
        seen += b * -q.exp_m1();
        *q = b * q.exp();
    }
    let bq = &*bq;
    let grad = pairs
        .par_iter()
        .map(|list| {
            let mut g = [0.0f64; 3];
            for (c, pc) in list {
                let wgt = bq[*c as usize];
                g[0] += wgt * pc[1];
                g[1] += wgt * pc[2];
                g[2] += wgt * pc[3];
            }
            g.map(|v| v * scale)
        })
        .collect();
    (seen * scale, grad)
}

/// Expected detection gain of one pose on the remaining belief: sum over cells of B V_t.
pub fn pose_gain(belief: &[f64], h: usize, w: usize, pose: &Pose, sensor: &Sensor) -> f64 {
    let mut g = 0.0;
    for_disc(h, w, pose, sensor, |c, v| g += belief[c] * v);
    g
}

/// The belief left after observing from `poses`: B <- B (1 - V_t) for each pose, the same
/// soft union the metric uses (planners use it to plan on what earlier poses left).
pub fn observe(belief: &mut [f64], h: usize, w: usize, poses: &[Pose], sensor: &Sensor) {
    for p in poses {
        for_disc(h, w, p, sensor, |c, v| belief[c] *= 1.0 - v);
    }
}
