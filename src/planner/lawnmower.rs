//! Lawnmower (boustrophedon) baselines: the demo's strip team, and the single-agent planner
//! over the map or over the bounding box of the belief mass, cut at the budget.

use rand_chacha::ChaCha8Rng;

use super::{cut_at, resample_spacing, PlanInput, Planner};
use crate::trajectory::{Pose, Trajectory, TrajectorySet};

/// Boustrophedon lawnmower for a team of `k`: the map is cut into `k` vertical strips and
/// each agent sweeps its strip in horizontal lanes `spacing` px apart, with a pose every
/// `step` px, heading along the direction of travel.
pub fn lawnmower(height: usize, width: usize, k: usize, spacing: f64, step: f64) -> TrajectorySet {
    let k = k.max(1);
    let strip = width as f64 / k as f64;
    let mut out = Vec::with_capacity(k);
    for a in 0..k {
        let x0 = a as f64 * strip + spacing * 0.5;
        let x1 = (a as f64 + 1.0) * strip - spacing * 0.5;
        let wp = sweep(x0, x1, spacing * 0.5, height as f64 - 1.0, spacing, false);
        out.push(Trajectory { id: a as u32, poses: resample_spacing(&wp, step) });
    }
    TrajectorySet::new(out)
}

/// Lane end points of a sweep of [x0, x1] x [y0, y1] with horizontal lanes `spacing` apart,
/// starting at the top (or bottom when `from_bottom`) and alternating direction.
fn sweep(x0: f64, x1: f64, y0: f64, y1: f64, spacing: f64, from_bottom: bool) -> Vec<Pose> {
    let mut lanes = Vec::new();
    let mut y = y0;
    while y <= y1 + 1e-9 {
        lanes.push(y);
        y += spacing;
    }
    if lanes.is_empty() {
        lanes.push((y0 + y1) / 2.0);
    }
    if from_bottom {
        lanes.reverse();
    }
    let mut wp = Vec::with_capacity(2 * lanes.len());
    for (n, &y) in lanes.iter().enumerate() {
        let (a, b) = if n % 2 == 0 { (x0, x1) } else { (x1, x0) };
        wp.push(Pose::new(a, y, 0.0));
        wp.push(Pose::new(b, y, 0.0));
    }
    wp
}

/// Lawnmower: from the start pose to the nearest corner of the region, then a boustrophedon
/// over it with lanes one sensor footprint (2 r_max sin(fov / 2)) apart, cut at the budget.
/// In a team of k the region is cut into k vertical strips of equal width and agent n sweeps
/// strip n, so that a team splits the area instead of flying the same lanes.
pub struct Lawnmower {
    /// Sweep only the bounding box of the cells holding belief (>= 5 % of the maximum).
    pub bbox: bool,
    /// Pose spacing of the output, px.
    pub spacing: f64,
}

impl Planner for Lawnmower {
    fn name(&self) -> &'static str {
        "lawnmower"
    }

    fn plan(&self, inp: &PlanInput, _rng: &mut ChaCha8Rng) -> Vec<Pose> {
        let (h, w) = (inp.height, inp.width);
        let lane = (2.0 * inp.sensor.r_max * inp.sensor.half_fov().sin()).max(2.0);
        let (mut x0, mut y0, mut x1, mut y1) = (0.0, 0.0, (w - 1) as f64, (h - 1) as f64);
        if self.bbox {
            let max = inp.belief.iter().copied().fold(0.0f64, f64::max);
            if max > 0.0 {
                let (mut a, mut b, mut c, mut d) = (w, h, 0, 0);
                for (k, &v) in inp.belief.iter().enumerate() {
                    if v >= 0.05 * max {
                        let (j, i) = (k % w, k / w);
                        (a, b, c, d) = (a.min(j), b.min(i), c.max(j), d.max(i));
                    }
                }
                (x0, y0, x1, y1) = (a as f64, b as f64, c as f64, d as f64);
            }
        }
        if inp.team > 1 {
            let strip = (x1 - x0) / inp.team as f64;
            let a = inp.agent.min(inp.team - 1) as f64;
            (x0, x1) = (x0 + a * strip, x0 + (a + 1.0) * strip);
        }
        // lanes half a footprint inside the region's edges (where it is wide enough)
        let inset = |lo: f64, hi: f64| {
            if hi - lo > lane {
                (lo + lane / 2.0, hi - lane / 2.0)
            } else {
                ((lo + hi) / 2.0, (lo + hi) / 2.0)
            }
        };
        let (ax, bx) = inset(x0, x1);
        let (ay, by) = inset(y0, y1);
        let s = inp.start;
        let from_bottom = (s.y - by).abs() < (s.y - ay).abs();
        let mut wp = sweep(ax, bx, ay, by, lane, from_bottom);
        if (s.x - bx).abs() < (s.x - ax).abs() {
            for p in &mut wp {
                p.x = ax + bx - p.x;
            }
        }
        wp.insert(0, s);
        let mut out = resample_spacing(&cut_at(&wp, inp.budget), self.spacing);
        out[0].theta = s.theta;
        out
    }
}
