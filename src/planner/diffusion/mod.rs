//! The diffusion planner: the noise schedule and samplers around the network of
//! [`crate::model::unet`], and coverage guidance through the GPU visibility gradient.

pub mod kernels;
pub mod sampler;
pub mod schedule;

pub use sampler::{GpuSampler, GuidanceWeight, PlanTiming, SampleOpts};
pub use schedule::{Sampler, Schedule, StepCoefs};

use std::sync::{Arc, Condvar, Mutex};

use crate::error::{Error, Result};
use crate::gpu::Engine;
use crate::map::BeliefMap;
use crate::model::unet::Weights;
use crate::trajectory::{Pose, TrajectorySet};

/// The diffusion planner as a team planner: the K trajectories of a team are one batch,
/// sampled jointly with guidance on their union. Keeps up to `samplers` GPU samplers, each on
/// its own device of the adapter, so that plans asked for from several threads run side by
/// side; a sampler is reused across plans of its (K, H, W) shape.
pub struct DiffusionPlanner {
    pub weights: Weights,
    pub opts: SampleOpts,
    /// Resample outputs to this pose spacing (px), as the benchmark scores classical plans.
    pub resample: Option<f64>,
    /// Cap on each trajectory's length, px: longer ones are cut, as the classical planners'
    /// paths are (`--total-budget`).
    pub total_budget: Option<f64>,
    /// Coverage-gradient refinement of the sampled team, drone after drone on the belief the
    /// earlier drones left (`--refine`, as for the classical planners; off by default).
    pub refine: crate::planner::Refine,
    /// Teams sampled per plan, as batches of one network batch each ([`candidate_batches`],
    /// seeds [`candidate_seed`]); the one with the highest union J on the belief, after the
    /// `total_budget` cut, is kept and then refined (`--candidates`).
    pub candidates: usize,
    refine_gpu: Option<Arc<crate::planner::refine::GpuObjective>>,
    engine: Arc<Engine>,
    /// Samplers (devices) at most; a plan waits for a free one beyond that.
    samplers: usize,
    pool: Mutex<Pool>,
    freed: Condvar,
}

/// A sampler's shape: team size, map height and width, teams sampled together.
type Shape = (usize, usize, usize, usize);

/// Samplers (devices) a planner of `plan`, `run` and `benchmark` keeps by default: two let
/// plans of two threads run side by side (one single-drone plan keeps about one core of
/// llvmpipe busy); a second is made only when two plans run at once.
pub const DEFAULT_SAMPLERS: usize = 2;

/// Most trajectories one batched sampling of candidate teams holds (`--candidates`): teams
/// beyond it are sampled in further batches. On llvmpipe a batch of 4 single-drone
/// candidates costs about 1.5x one (BENCHMARKS.md).
pub const CANDIDATE_BATCH: usize = 16;

/// How `n` candidate teams of `team` drones are sampled: (batches, teams per batch), the
/// batches as even as can be (the last batch's extra teams are sampled but not candidates).
pub fn candidate_batches(n: usize, team: usize) -> (usize, usize) {
    let n = n.max(1);
    let most = (CANDIDATE_BATCH / team.max(1)).clamp(1, n);
    let batches = n.div_ceil(most);
    (batches, n.div_ceil(batches))
}

/// A device of the planner and the sampler of the last shape it planned.
struct Slot {
    engine: Arc<Engine>,
    sampler: Option<(Shape, GpuSampler)>,
}

#[derive(Default)]
struct Pool {
    idle: Vec<Slot>,
    /// Slots made so far (idle or in use).
    made: usize,
    /// The adapter refused a further device: plans share the slots there are.
    no_sibling: bool,
}

impl DiffusionPlanner {
    pub fn new(engine: Arc<Engine>, weights: Weights, opts: SampleOpts, resample: Option<f64>) -> Self {
        DiffusionPlanner {
            weights,
            opts,
            resample,
            total_budget: None,
            refine: crate::planner::Refine::default(),
            candidates: 1,
            refine_gpu: None,
            engine,
            samplers: 1,
            pool: Mutex::new(Pool::default()),
            freed: Condvar::new(),
        }
    }

    /// The planner with up to `n` samplers, each on its own device (the first on the planner's
    /// engine) and holding its own copy of the network, for plans run from several threads at
    /// once (`benchmark --samplers`). One plan uses one sampler.
    pub fn with_samplers(mut self, n: usize) -> Result<Self> {
        crate::limits::count("samplers", n, 1, crate::limits::MAX_SAMPLERS)?;
        self.samplers = n;
        Ok(self)
    }

    /// Samplers (devices) made so far: at most `samplers`, and no more than plans ever ran
    /// at once.
    pub fn samplers_made(&self) -> usize {
        self.pool.lock().map_or(0, |p| p.made)
    }

    /// A free slot, preferring one whose sampler has `key`'s shape; a new one while fewer
    /// than `samplers` exist; else waits for one.
    fn take_slot(&self, key: Shape) -> Result<Slot> {
        let poisoned = || Error::Gpu("diffusion planner lock poisoned".into());
        let mut pool = self.pool.lock().map_err(|_| poisoned())?;
        loop {
            if !pool.idle.is_empty() {
                let i = pool.idle.iter().position(|s| s.sampler.as_ref().is_some_and(|(k, _)| *k == key));
                let i = i.unwrap_or(pool.idle.len() - 1);
                return Ok(pool.idle.swap_remove(i));
            }
            if pool.made < self.samplers.max(1) && !pool.no_sibling {
                let first = pool.made == 0;
                pool.made += 1;
                drop(pool);
                if first {
                    return Ok(Slot { engine: self.engine.clone(), sampler: None });
                }
                match self.engine.sibling() {
                    Ok(e) => return Ok(Slot { engine: Arc::new(e), sampler: None }),
                    Err(e) => {
                        tracing::warn!(error = %e, "no second device for another diffusion sampler: plans take turns");
                        pool = self.pool.lock().map_err(|_| poisoned())?;
                        pool.made -= 1;
                        pool.no_sibling = true;
                        continue;
                    }
                }
            }
            pool = self.freed.wait(pool).map_err(|_| poisoned())?;
        }
    }

    /// Returns a slot to the pool (after a failed plan too: its device stays usable, and a
    /// sampler of a failed plan is dropped).
    fn give_slot(&self, slot: Slot) {
        if let Ok(mut p) = self.pool.lock() {
            p.idle.push(slot);
        }
        self.freed.notify_one();
    }

    /// The planner with its sampled plans refined by `r` (J and its gradient from `gpu`, or
    /// the f64 twin without one).
    pub fn with_refine(
        mut self,
        r: crate::planner::Refine,
        gpu: Option<Arc<crate::planner::refine::GpuObjective>>,
    ) -> Self {
        self.refine = r;
        self.refine_gpu = gpu;
        self
    }

    /// The planner sampling `n` teams per plan and keeping the best by J (1: one sample).
    pub fn with_candidates(mut self, n: usize) -> Result<Self> {
        crate::limits::count("candidates", n, 1, crate::limits::MAX_CANDIDATES)?;
        self.candidates = n;
        Ok(self)
    }

    /// The planner with each trajectory cut to `cap` px (None: uncut).
    pub fn with_total_budget(mut self, cap: Option<f64>) -> Result<Self> {
        if let Some(c) = cap {
            if !(c.is_finite() && c > 0.0) {
                return Err(Error::invalid("total_budget", format!("{c} is not a positive length")));
            }
        }
        self.total_budget = cap;
        Ok(self)
    }

    /// Plans and also returns the sampler's timing; the time counts from when a sampler was
    /// free (a plan waiting for another's sampler is not planning).
    pub fn plan_timed(&self, belief: &BeliefMap, starts: &[Pose], seed: u64) -> Result<(TrajectorySet, PlanTiming)> {
        let (_, groups) = candidate_batches(self.candidates, starts.len());
        let key = (starts.len(), belief.height, belief.width, groups);
        let mut slot = self.take_slot(key)?;
        let r = self.plan_on(&mut slot, key, belief, starts, seed);
        if r.is_err() {
            slot.sampler = None;
        }
        self.give_slot(slot);
        r
    }

    fn plan_on(
        &self,
        slot: &mut Slot,
        key: Shape,
        belief: &BeliefMap,
        starts: &[Pose],
        seed: u64,
    ) -> Result<(TrajectorySet, PlanTiming)> {
        let t0 = std::time::Instant::now();
        let engine = slot.engine.clone();
        match &mut slot.sampler {
            Some((k, s)) if *k == key => s.set_belief(&engine, belief)?,
            cache => {
                *cache = None;
                let (team, groups) = (key.0, key.3);
                let s = GpuSampler::grouped(
                    &engine,
                    &self.weights,
                    belief,
                    team,
                    groups,
                    self.opts.horizon,
                    self.opts.sensor,
                )?;
                *cache = Some((key, s));
            }
        }
        let encode_s = t0.elapsed().as_secs_f64();
        let sampler = &slot.sampler.as_ref().expect("just set").1;
        let mut best: Option<(f64, TrajectorySet)> = None;
        let mut timing = PlanTiming::default();
        let n = self.candidates.max(1);
        let (batches, per) = candidate_batches(n, starts.len());
        for b in 0..batches {
            // batch b: candidates b per .. (b + 1) per, one sampling seeded candidate_seed(seed, b)
            let opts = SampleOpts { seed: candidate_seed(seed, b), ..self.opts.clone() };
            let (all, t) = sampler.sample(&engine, Some(starts), &opts, None)?;
            timing.sample_s += t.sample_s;
            timing.steps += t.steps;
            timing.guided_steps += t.guided_steps;
            let mut teams = all.trajectories.chunks(starts.len());
            for c in (b * per..(b + 1) * per).take_while(|&c| c < n) {
                let team = teams.next().expect("a sampling holds `per` teams");
                let mut set = TrajectorySet {
                    trajectories: team
                        .iter()
                        .enumerate()
                        .map(|(i, t)| crate::trajectory::Trajectory { id: i as u32, poses: t.poses.clone() })
                        .collect(),
                };
                self.cut(&mut set);
                // a single sample needs no score
                let j = if n == 1 {
                    0.0
                } else {
                    let poses: Vec<Vec<Pose>> = set.trajectories.iter().map(|t| t.poses.clone()).collect();
                    let j = crate::reference::visibility::objective(belief, &poses, &self.opts.sensor);
                    tracing::debug!(candidate = c, j, "diffusion candidate");
                    j
                };
                // the first of equals is kept, so the choice does not depend on float ties' order
                if best.as_ref().is_none_or(|(bj, _)| j > *bj) {
                    best = Some((j, set));
                }
            }
        }
        let (_, mut set) = best.expect("at least one candidate");
        timing.encode_s = encode_s;
        if self.refine.iterations > 0 {
            let mut remaining: Vec<f64> = belief.weights().into_iter().map(f64::from).collect();
            for t in &mut set.trajectories {
                t.poses = crate::planner::refine_and_observe(
                    &t.poses,
                    &mut remaining,
                    belief.height,
                    belief.width,
                    &self.opts.sensor,
                    &self.refine,
                    self.refine_gpu.as_deref(),
                )?;
            }
        }
        timing.total_s = t0.elapsed().as_secs_f64();
        Ok((set, timing))
    }

    /// Cuts each sampled trajectory to `total_budget` and/or respaces it to `resample`.
    fn cut(&self, set: &mut TrajectorySet) {
        for t in &mut set.trajectories {
            let first = t.poses[0];
            // the cut keeps the network's pose spacing unless outputs are resampled anyway
            let spacing = self.resample.unwrap_or(t.path_length() / (t.poses.len().max(2) - 1) as f64);
            match (self.total_budget, self.resample) {
                (Some(cap), _) if spacing > 0.0 => t.poses = crate::planner::fit_length(&t.poses, cap, spacing),
                (_, Some(sp)) => t.poses = crate::planner::resample_spacing(&t.poses, sp),
                _ => continue,
            }
            t.poses[0].theta = first.theta;
        }
    }
}

/// The sampling seed of batch `b` of a plan's candidate teams ([`candidate_batches`]) seeded
/// `seed`: the plan's own seed for the first, whose first team is thus the plain plan.
pub fn candidate_seed(seed: u64, b: usize) -> u64 {
    if b == 0 {
        seed
    } else {
        crate::seeds::map_seed(seed ^ 0x4341_4E44, b)
    }
}

impl crate::planner::TeamPlanner for DiffusionPlanner {
    fn name(&self) -> String {
        // the paper's single sample is "diffusion"; candidates and refinement say so
        let best = if self.candidates > 1 { format!("+best{}", self.candidates) } else { String::new() };
        let refined = if self.refine.iterations > 0 { "+refine" } else { "" };
        format!("diffusion{best}{refined}")
    }
    fn plan(&self, belief: &BeliefMap, starts: &[Pose], seed: u64) -> Result<TrajectorySet> {
        self.plan_timed(belief, starts, seed).map(|r| r.0)
    }
    fn plan_measured(&self, belief: &BeliefMap, starts: &[Pose], seed: u64) -> Result<(TrajectorySet, f64)> {
        self.plan_timed(belief, starts, seed).map(|(set, t)| (set, t.total_s))
    }
}
