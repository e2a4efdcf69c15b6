//! Coverage-gradient refinement of a planned path: projected gradient ascent (Adam) of the
//! detection objective J (the metric the benchmark scores) over the poses, with the start
//! fixed, every segment kept at its length (so the path keeps its length, less where the edge
//! of the map cuts it), and headings either along the path (their dependence on the positions
//! chained in) or free. Any single-agent planner's output can be refined; J and its gradient
//! come from the GPU's visibility kernels ([`refine_gpu`]) or the f64 twin
//! ([`crate::reference::visibility::objective_grad`], [`refine`]).

use std::path::Path;
use std::sync::{Arc, Mutex};

use crate::error::{Error, Result};
use crate::gpu::Engine;
use crate::kernels::visibility::{VisRequest, VisibilityKernels, VisibilityPlan};
use crate::map::BeliefMap;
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

/// J and its gradient on the GPU: the visibility kernels' forward and gradient (f32), one
/// plan at a time on the device (planners run in parallel on the CPU).
pub struct GpuObjective {
    engine: Arc<Engine>,
    kernels: Arc<VisibilityKernels>,
    lock: Mutex<()>,
}

impl GpuObjective {
    pub fn new(engine: Arc<Engine>) -> Result<Self> {
        let kernels = engine.kernels::<VisibilityKernels>()?;
        Ok(GpuObjective { engine, kernels, lock: Mutex::new(()) })
    }

    pub fn adapter_label(&self) -> String {
        self.engine.adapter_label()
    }

    /// The device, for one plan at a time.
    fn one(&self) -> Result<std::sync::MutexGuard<'_, ()>> {
        self.lock.lock().map_err(|_| Error::Gpu("GPU lock poisoned".into()))
    }
}

/// The refined path with J and its gradient from the f64 twin (see [`refine_with`]).
pub fn refine(poses: &[Pose], belief: &[f64], h: usize, w: usize, sensor: &Sensor, r: &Refine) -> Vec<Pose> {
    let mut scratch = LocalScratch::default();
    let mut eval = |p: &[Pose]| Ok(objective_grad(belief, h, w, p, sensor, &mut scratch));
    refine_with(poses, h, w, r, &mut eval).unwrap_or_else(|_| poses.to_vec())
}

/// The refined path with J and its gradient from the GPU's visibility kernels.
pub fn refine_gpu(
    poses: &[Pose],
    belief: &[f64],
    h: usize,
    w: usize,
    sensor: &Sensor,
    r: &Refine,
    gpu: &GpuObjective,
) -> Result<Vec<Pose>> {
    if r.iterations == 0 || poses.len() < 3 {
        return Ok(poses.to_vec());
    }
    let map = BeliefMap::new(h, w, belief.iter().map(|&b| b as f32).collect(), Path::new("remaining belief"))?;
    let plan = {
        let _one = gpu.one()?;
        VisibilityPlan::new(&gpu.engine.ctx, &gpu.kernels, &map, &[poses.len()], *sensor, None)?
    };
    let req = VisRequest { gradient: true, ..Default::default() };
    let mut eval = |p: &[Pose]| -> Result<(f64, Vec<[f64; 3]>)> {
        let _one = gpu.one()?;
        plan.set_poses(&gpu.engine.ctx, p)?;
        let out = plan.execute(&gpu.engine.ctx, &gpu.kernels, req)?;
        let j = out.sums.map(|s| s.objective()).ok_or_else(|| Error::Gpu("no visibility sums".into()))?;
        Ok((j, out.grad.iter().map(|g| g.map(f64::from)).collect()))
    };
    refine_with(poses, h, w, r, &mut eval)
}

/// The refined path (the best J seen; `poses` itself if nothing beat it), with `eval` giving
/// J and dJ/d(x, y, theta) per pose on the remaining belief (`h` x `w`).
#[allow(clippy::type_complexity)]
pub fn refine_with(
    poses: &[Pose],
    h: usize,
    w: usize,
    r: &Refine,
    eval: &mut dyn FnMut(&[Pose]) -> Result<(f64, Vec<[f64; 3]>)>,
) -> Result<Vec<Pose>> {
    let n = poses.len();
    if r.iterations == 0 || n < 3 {
        return Ok(poses.to_vec());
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
    for it in 0..=r.iterations {
        let (j, g3) = eval(&cur)?;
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
    Ok(out)
}
