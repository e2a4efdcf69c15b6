//! The diffusion planner: the noise schedule and samplers around the network of
//! [`crate::model::unet`], and coverage guidance through the GPU visibility gradient.

pub mod sampler;
pub mod schedule;

pub use sampler::{GpuSampler, PlanTiming, SampleOpts};
pub use schedule::{Sampler, Schedule, StepCoefs};

use std::sync::Mutex;

use crate::error::{Error, Result};
use crate::gpu::GpuContext;
use crate::map::BeliefMap;
use crate::model::unet::Weights;
use crate::trajectory::{Pose, TrajectorySet};

/// The diffusion planner as a team planner: the K trajectories of a team are one batch,
/// sampled jointly with guidance on their union. Holds one GPU context and reuses the
/// sampler of the last (K, H, W) shape across plans.
pub struct DiffusionPlanner {
    pub weights: Weights,
    pub opts: SampleOpts,
    /// Resample outputs to this pose spacing (px), as the benchmark scores classical plans.
    pub resample: Option<f64>,
    adapter: Option<String>,
    state: Mutex<Option<(GpuContext, Option<((usize, usize, usize), GpuSampler)>)>>,
}

impl DiffusionPlanner {
    pub fn new(weights: Weights, opts: SampleOpts, resample: Option<f64>, adapter: Option<&str>) -> Self {
        DiffusionPlanner { weights, opts, resample, adapter: adapter.map(str::to_string), state: Mutex::new(None) }
    }

    /// Plans and also returns the sampler's timing.
    pub fn plan_timed(&self, belief: &BeliefMap, starts: &[Pose], seed: u64) -> Result<(TrajectorySet, PlanTiming)> {
        let mut guard = self.state.lock().map_err(|_| Error::Gpu("diffusion planner lock poisoned".into()))?;
        if guard.is_none() {
            *guard = Some((GpuContext::new(self.adapter.as_deref())?, None));
        }
        let (ctx, cache) = guard.as_mut().expect("just set");
        let key = (starts.len(), belief.height, belief.width);
        let t0 = std::time::Instant::now();
        match cache {
            Some((k, s)) if *k == key => s.set_belief(ctx, belief)?,
            _ => {
                *cache = None;
                let s = GpuSampler::new(ctx, &self.weights, belief, starts.len(), self.opts.horizon, self.opts.sensor)?;
                *cache = Some((key, s));
            }
        }
        let encode_s = t0.elapsed().as_secs_f64();
        let sampler = &cache.as_ref().expect("just set").1;
        let opts = SampleOpts { seed, ..self.opts.clone() };
        let (mut set, mut timing) = sampler.sample(ctx, Some(starts), &opts, None)?;
        timing.encode_s = encode_s;
        if let Some(sp) = self.resample {
            for t in &mut set.trajectories {
                let first = t.poses[0];
                t.poses = crate::planner::resample_spacing(&t.poses, sp);
                t.poses[0].theta = first.theta;
            }
        }
        Ok((set, timing))
    }
}

impl crate::planner::TeamPlanner for DiffusionPlanner {
    fn name(&self) -> String {
        "diffusion".into()
    }
    fn plan(&self, belief: &BeliefMap, starts: &[Pose], seed: u64) -> Result<TrajectorySet> {
        self.plan_timed(belief, starts, seed).map(|r| r.0)
    }
}
