//! Classical planners (lawnmower, greedy, TIGRIS) and what they share: the plan request,
//! seeded start poses, decoupled team planning, arc-length resampling and smoothing.

pub mod diffusion;
mod greedy;
mod lawnmower;
pub mod refine;
pub mod tigris;

pub use greedy::Greedy;
pub use lawnmower::{lawnmower, Lawnmower};
pub use refine::Refine;

pub use tigris::{Tigris, TigrisParams, TigrisReward};

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::error::{Error, Result};
use crate::map::BeliefMap;
use crate::reference::visibility::observe;
use crate::sensor::Sensor;
pub use crate::trajectory::path_length;
use crate::trajectory::{Pose, Trajectory, TrajectorySet};

/// What one agent's planning needs.
pub struct PlanInput<'a> {
    pub height: usize,
    pub width: usize,
    /// Remaining belief (NaN already 0), row-major.
    pub belief: &'a [f64],
    pub start: Pose,
    /// Path-length budget of one planning round, px.
    pub budget: f64,
    /// Cap on the whole path's length, px (infinite: none); plan_team cuts to it.
    pub total_budget: f64,
    pub sensor: Sensor,
    /// This agent's index in its team and the team's size (planners that split the area
    /// between agents, as the lawnmower does, use them; the rest plan on `belief`).
    pub agent: usize,
    pub team: usize,
}

/// A single-agent planner. Deterministic for a given `rng` state.
pub trait Planner: Sync {
    fn name(&self) -> &'static str;
    /// The agent's poses, the start first, in the grid frame with headings.
    fn plan(&self, input: &PlanInput, rng: &mut ChaCha8Rng) -> Vec<Pose>;
}

/// A planner of whole teams: K trajectories from K start poses on one belief. Classical
/// planners become team planners through [`Decoupled`]; the diffusion planner plans the
/// team jointly as one batch.
pub trait TeamPlanner: Sync {
    fn name(&self) -> String;
    fn plan(&self, belief: &BeliefMap, starts: &[Pose], seed: u64) -> Result<TrajectorySet>;
    /// Plans and returns the seconds the plan took, not counting any wait for a resource
    /// the planner shares between threads (the diffusion planner's one sampler); by default
    /// the wall time of [`TeamPlanner::plan`].
    fn plan_measured(&self, belief: &BeliefMap, starts: &[Pose], seed: u64) -> Result<(TrajectorySet, f64)> {
        let t0 = std::time::Instant::now();
        let set = self.plan(belief, starts, seed)?;
        Ok((set, t0.elapsed().as_secs_f64()))
    }
}

/// A single-agent planner run agent after agent (see [`plan_team`]).
pub struct Decoupled {
    pub planner: Box<dyn Planner>,
    pub budget: f64,
    pub spacing: f64,
    pub sensor: Sensor,
    pub team: TeamOpts,
}

/// What [`plan_team_with`] does to each agent's plan beyond resampling.
#[derive(Clone)]
pub struct TeamOpts {
    /// Cap on each agent's whole path, px (infinite: none): the resampled path is cut to it.
    pub total_budget: f64,
    pub refine: Refine,
    /// Where the refinement takes J and its gradient from: the GPU, or (None) the f64 twin.
    pub gpu: Option<std::sync::Arc<refine::GpuObjective>>,
}

impl Default for TeamOpts {
    fn default() -> Self {
        TeamOpts { total_budget: f64::INFINITY, refine: Refine::default(), gpu: None }
    }
}

impl TeamPlanner for Decoupled {
    fn name(&self) -> String {
        // refined rows must not merge with the plain planner's in a report
        let refined = if self.team.refine.iterations > 0 { "+refine" } else { "" };
        format!("{}{refined}", self.planner.name())
    }
    fn plan(&self, belief: &BeliefMap, starts: &[Pose], seed: u64) -> Result<TrajectorySet> {
        plan_team_with(self.planner.as_ref(), belief, starts, self.budget, self.spacing, self.sensor, seed, &self.team)
    }
}

/// `k` seeded start poses in the upper-left quarter of the map (as the authors' baseline draws
/// them), headings uniform.
pub fn random_starts(height: usize, width: usize, k: usize, seed: u64) -> Vec<Pose> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x5157_4152_5453);
    (0..k)
        .map(|_| {
            // within the map however thin it is (a 1 x 64 map has only row 0)
            Pose::new(
                rng.random_range(0.0..(width as f64 / 2.0).max(1.0)).min(width.saturating_sub(1) as f64),
                rng.random_range(0.0..(height as f64 / 2.0).max(1.0)).min(height.saturating_sub(1) as f64),
                rng.random_range(-std::f64::consts::PI..std::f64::consts::PI),
            )
        })
        .collect()
}

/// Plans `starts.len()` agents one after another, each on the belief left by the earlier
/// agents' observations (the usual decoupled team baseline). Every path is resampled to a
/// pose every `spacing` px, so that planners are scored at the same pose density (the soft
/// union rewards denser poses).
pub fn plan_team(
    planner: &dyn Planner,
    belief: &BeliefMap,
    starts: &[Pose],
    budget: f64,
    spacing: f64,
    sensor: Sensor,
    seed: u64,
) -> Result<TrajectorySet> {
    plan_team_with(planner, belief, starts, budget, spacing, sensor, seed, &TeamOpts::default())
}

/// As [`plan_team`], each agent's resampled path then cut to the total budget and refined by
/// [`refine::refine`] on the belief it plans on.
#[allow(clippy::too_many_arguments)]
pub fn plan_team_with(
    planner: &dyn Planner,
    belief: &BeliefMap,
    starts: &[Pose],
    budget: f64,
    spacing: f64,
    sensor: Sensor,
    seed: u64,
    team: &TeamOpts,
) -> Result<TrajectorySet> {
    if team.total_budget.is_nan() || team.total_budget <= 0.0 {
        return Err(Error::invalid("total_budget", format!("{} is not a positive length", team.total_budget)));
    }
    if !(spacing.is_finite() && spacing > 0.0) {
        return Err(Error::invalid("spacing", format!("{spacing} is not a positive length")));
    }
    sensor.validate()?;
    if !(budget.is_finite() && budget > 0.0) {
        return Err(Error::invalid("budget", format!("{budget} is not a positive length")));
    }
    let (h, w) = (belief.height, belief.width);
    // the poses a path at this spacing holds: the budget's, or a lawnmower's whole sweep
    // (lanes `spacing` apart over the map) before it is cut
    crate::limits::poses_at_spacing("spacing", budget.min(team.total_budget), spacing)?;
    if planner.name() == "lawnmower" {
        crate::limits::poses_at_spacing("spacing", (h * w) as f64 / spacing + (h + w) as f64, spacing)?;
    }
    for (n, s) in starts.iter().enumerate() {
        if !(s.x >= 0.0 && s.y >= 0.0 && s.x <= (w - 1) as f64 && s.y <= (h - 1) as f64 && s.theta.is_finite()) {
            return Err(Error::invalid("start", format!("start {n} ({}, {}) is outside the {w} x {h} map", s.x, s.y)));
        }
    }
    let mut remaining: Vec<f64> = belief.weights().into_iter().map(f64::from).collect();
    let mut out = Vec::with_capacity(starts.len());
    for (n, &start) in starts.iter().enumerate() {
        let mut rng = ChaCha8Rng::seed_from_u64(crate::seeds::map_seed(seed, n));
        let input = PlanInput {
            height: h,
            width: w,
            belief: &remaining,
            start,
            budget,
            total_budget: team.total_budget,
            sensor,
            agent: n,
            team: starts.len(),
        };
        let raw = planner.plan(&input, &mut rng);
        let mut poses = if team.total_budget.is_finite() {
            fit_length(&raw, team.total_budget, spacing)
        } else {
            resample_spacing(&raw, spacing)
        };
        poses[0].theta = start.theta;
        let poses = refine_and_observe(&poses, &mut remaining, h, w, &sensor, &team.refine, team.gpu.as_deref())?;
        out.push(Trajectory { id: n as u32, poses });
    }
    Ok(TrajectorySet::new(out))
}

/// One drone's path refined by `r` on the belief the earlier drones left (`remaining`, J and
/// its gradient from `gpu`, or the f64 twin without one), then what it sees taken out of
/// `remaining`.
pub fn refine_and_observe(
    poses: &[Pose],
    remaining: &mut [f64],
    h: usize,
    w: usize,
    sensor: &Sensor,
    r: &Refine,
    gpu: Option<&refine::GpuObjective>,
) -> Result<Vec<Pose>> {
    let poses = match gpu {
        Some(g) => refine::refine_gpu(poses, remaining, h, w, sensor, r, g)?,
        None => refine::refine(poses, remaining, h, w, sensor, r),
    };
    observe(remaining, h, w, &poses, sensor);
    Ok(poses)
}

/// `poses` cut and resampled every `spacing` px so that the result is as long as `cap` (or as
/// `poses`, if shorter), never longer: resampling cuts corners, so the cut is lengthened until
/// the resampled path reaches the cap.
pub fn fit_length(poses: &[Pose], cap: f64, spacing: f64) -> Vec<Pose> {
    let full = path_length(poses);
    if cap >= full {
        return resample_spacing(poses, spacing);
    }
    let mut c = cap;
    let mut out = resample_spacing(&cut_at(poses, c), spacing);
    for _ in 0..6 {
        let l = path_length(&out);
        if l <= cap && (l >= 0.999 * cap || c >= full) || l <= 0.0 {
            return out;
        }
        c = (c * cap / l).min(full);
        out = resample_spacing(&cut_at(poses, c), spacing);
    }
    // the resampled length does not grow smoothly with the cut where poses lie far apart
    // (a corner more or less), and the proportional steps can miss: bisect for the longest
    // cut whose resampled path stays within the cap (the cut at the cap itself does, as
    // chords are no longer than arcs)
    let fits = |c: f64| path_length(&resample_spacing(&cut_at(poses, c), spacing)) <= cap;
    let (mut lo, mut hi) = (cap, full);
    if fits(hi) {
        lo = hi;
    }
    for _ in 0..40 {
        if hi - lo <= 1e-9 * full {
            break;
        }
        let mid = 0.5 * (lo + hi);
        if fits(mid) {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    out = resample_spacing(&cut_at(poses, lo), spacing);
    if path_length(&out) > cap {
        out = cut_at(&out, cap);
    }
    out
}

/// Poses every `spacing` px of arc length along the polyline through `poses` (the last pose
/// kept), headings along the path.
pub fn resample_spacing(poses: &[Pose], spacing: f64) -> Vec<Pose> {
    let n = ((path_length(poses) / spacing).ceil() as usize).max(1) + 1;
    resample_count(poses, n)
}

/// Exactly `n` poses evenly spaced by arc length along the polyline through `poses`, with
/// headings from the local direction of travel (the first pose keeps its own if the path
/// does not move).
pub fn resample_count(poses: &[Pose], n: usize) -> Vec<Pose> {
    if poses.is_empty() || n == 0 {
        return Vec::new();
    }
    let mut cum = vec![0.0];
    for w in poses.windows(2) {
        cum.push(cum.last().unwrap_or(&0.0) + (w[1].x - w[0].x).hypot(w[1].y - w[0].y));
    }
    let total = *cum.last().unwrap_or(&0.0);
    if total <= 0.0 || n == 1 {
        return vec![poses[0]; n];
    }
    let mut out = Vec::with_capacity(n);
    let mut seg = 0;
    for k in 0..n {
        let s = total * k as f64 / (n - 1) as f64;
        while seg + 2 < cum.len() && cum[seg + 1] < s {
            seg += 1;
        }
        let (a, b) = (poses[seg], poses[seg + 1]);
        let l = cum[seg + 1] - cum[seg];
        let t = if l > 0.0 { ((s - cum[seg]) / l).clamp(0.0, 1.0) } else { 0.0 };
        out.push(Pose::new(a.x + (b.x - a.x) * t, a.y + (b.y - a.y) * t, 0.0));
    }
    set_headings(&mut out, poses[0].theta);
    out
}

/// Headings from central differences of positions (one-sided at the ends).
pub fn set_headings(p: &mut [Pose], first: f64) {
    let n = p.len();
    for k in 0..n {
        let (a, b) = (p[k.saturating_sub(1)], p[(k + 1).min(n - 1)]);
        let (dx, dy) = (b.x - a.x, b.y - a.y);
        p[k].theta = if dx == 0.0 && dy == 0.0 {
            if k == 0 {
                first
            } else {
                p[k - 1].theta
            }
        } else {
            dy.atan2(dx)
        };
    }
}

/// Savitzky-Golay smoothing of positions (quadratic, window 7), ends and start kept, headings
/// recomputed.
pub fn savitzky_golay(poses: &[Pose]) -> Vec<Pose> {
    const C: [f64; 7] = [-2.0, 3.0, 6.0, 7.0, 6.0, 3.0, -2.0];
    let n = poses.len();
    if n < 7 {
        return poses.to_vec();
    }
    let mut out = poses.to_vec();
    for k in 3..n - 3 {
        let (mut x, mut y) = (0.0, 0.0);
        for (j, c) in C.iter().enumerate() {
            x += c * poses[k + j - 3].x;
            y += c * poses[k + j - 3].y;
        }
        out[k].x = x / 21.0;
        out[k].y = y / 21.0;
    }
    set_headings(&mut out, poses[0].theta);
    out
}

/// Cuts a polyline at arc length `budget` (interpolating the last pose).
pub fn cut_at(poses: &[Pose], budget: f64) -> Vec<Pose> {
    let mut out = Vec::new();
    let mut used = 0.0;
    for (k, p) in poses.iter().enumerate() {
        if k == 0 {
            out.push(*p);
            continue;
        }
        let a = poses[k - 1];
        let l = (p.x - a.x).hypot(p.y - a.y);
        if used + l > budget {
            let t = if l > 0.0 { (budget - used) / l } else { 0.0 };
            out.push(Pose::new(a.x + (p.x - a.x) * t, a.y + (p.y - a.y) * t, p.theta));
            break;
        }
        used += l;
        out.push(*p);
    }
    out
}
