//! Planning a team: the planner a user names, built from its settings, and one plan written
//! as a trajectory CSV.

use std::path::Path;
use std::sync::Arc;

use serde::Serialize;

use crate::error::{Error, Result};
use crate::gpu::LazyEngine;
use crate::map::BeliefMap;
use crate::model::unet::Weights;
use crate::named::Named;
use crate::planner::diffusion::{DiffusionPlanner, SampleOpts};
use crate::planner::refine::GpuObjective;
use crate::planner::{Decoupled, Greedy, Lawnmower, Planner, Refine, TeamOpts, TeamPlanner, Tigris, TigrisParams};
use crate::sensor::Sensor;
use crate::trajectory::Pose;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum PlannerName {
    Tigris,
    Lawnmower,
    Greedy,
    Diffusion,
}

impl Named for PlannerName {
    const NAMES: &'static [(&'static str, Self)] = &[
        ("tigris", PlannerName::Tigris),
        ("lawnmower", PlannerName::Lawnmower),
        ("greedy", PlannerName::Greedy),
        ("diffusion", PlannerName::Diffusion),
    ];
}

/// Settings of the classical planners, planned agent by agent.
#[derive(Debug, Clone)]
pub struct Classical {
    pub tigris: TigrisParams,
    /// Lawnmower over the bounding box of the belief mass instead of the whole map.
    pub bbox: bool,
    /// Pose spacing of every output trajectory, px.
    pub spacing: f64,
    /// Cap on each agent's whole path, px (None: no cap).
    pub total_budget: Option<f64>,
    pub refine: Refine,
}

impl Classical {
    /// Checks the settings; an error names the value (`prior_scale`).
    pub fn validate(&self) -> Result<()> {
        let t = &self.tigris;
        let bad = |what: &str, msg: String| Err(Error::invalid(what, msg));
        if t.replans == 0 || t.iterations == 0 {
            return bad(if t.replans == 0 { "replans" } else { "iterations" }, "must be at least 1".into());
        }
        for (what, v) in [("near_radius", t.near_radius), ("prune_radius", t.prune_radius)] {
            if v.is_nan() || v < 0.0 {
                return bad(what, format!("{v} must be non-negative"));
            }
        }
        for (what, v) in [("prior_scale", t.prior_scale), ("reward_fraction", t.reward_fraction)] {
            if !(v > 0.0 && v <= 1.0) {
                return bad(what, format!("{v} is not in (0, 1]"));
            }
        }
        for (what, v) in [("total_budget", self.total_budget.unwrap_or(1.0)), ("refine_step", self.refine.step)] {
            if !(v.is_finite() && v > 0.0) {
                return bad(what, format!("{v} is not a positive length"));
            }
        }
        Ok(())
    }

    /// The single-agent planner `name` (not the diffusion planner, which plans teams).
    pub fn planner(&self, name: PlannerName) -> Result<Box<dyn Planner>> {
        Ok(match name {
            PlannerName::Diffusion => {
                return Err(Error::invalid("planner", "diffusion plans whole teams; it has no single-agent form"))
            }
            PlannerName::Lawnmower => Box::new(Lawnmower { bbox: self.bbox, spacing: self.spacing }),
            PlannerName::Greedy => Box::new(Greedy::default()),
            PlannerName::Tigris => Box::new(Tigris { params: self.tigris }),
        })
    }
}

/// The diffusion planner's network and sampling settings.
pub struct Diffusion {
    pub weights: Weights,
    pub sample: SampleOpts,
    /// Teams sampled per plan; the best by J is kept (1: one sample).
    pub candidates: usize,
    /// GPU samplers (devices) for plans run from several threads at once (1: plans take
    /// turns on one).
    pub samplers: usize,
}

/// The team planner `name`: classical planners decoupled agent by agent with `sensor`
/// (refined on `refine_gpu` where given), the diffusion planner as one batch on `engine` with
/// the sensor of `diffusion.sample`. `resample`
/// respaces diffusion outputs as the benchmark scores classical plans.
pub fn team_planner(
    name: PlannerName,
    classical: &Classical,
    diffusion: Option<&Diffusion>,
    budget: f64,
    sensor: Sensor,
    resample: Option<f64>,
    engine: &LazyEngine,
    refine_gpu: Option<Arc<GpuObjective>>,
) -> Result<Box<dyn TeamPlanner>> {
    if name == PlannerName::Diffusion {
        let d = diffusion.ok_or_else(|| Error::invalid("weights", "the diffusion planner needs network weights"))?;
        let p = DiffusionPlanner::new(engine.get()?, d.weights.clone(), d.sample.clone(), resample)
            .with_total_budget(classical.total_budget)?
            .with_refine(classical.refine, refine_gpu)
            .with_candidates(d.candidates)?
            .with_samplers(d.samplers)?;
        return Ok(Box::new(p));
    }
    Ok(Box::new(Decoupled {
        planner: classical.planner(name)?,
        budget,
        spacing: classical.spacing,
        sensor,
        team: TeamOpts {
            total_budget: classical.total_budget.unwrap_or(f64::INFINITY),
            refine: classical.refine,
            gpu: refine_gpu,
        },
    }))
}

/// Where refinement takes its gradient from: the GPU, unless `on_cpu` or refinement is off.
/// Without any adapter it falls back to the CPU twin with a warning, unless an adapter was
/// asked for by name.
pub fn refine_objective(classical: &Classical, on_cpu: bool, engine: &LazyEngine) -> Result<Option<Arc<GpuObjective>>> {
    if classical.refine.iterations == 0 || on_cpu {
        return Ok(None);
    }
    match engine.get() {
        Ok(e) => {
            let g = GpuObjective::new(e)?;
            tracing::info!(adapter = %g.adapter_label(), "refinement on the GPU");
            Ok(Some(Arc::new(g)))
        }
        Err(Error::NoAdapter) if !engine.named => {
            tracing::warn!("no GPU adapter: refinement runs on the CPU twin");
            Ok(None)
        }
        Err(e) => Err(e),
    }
}

/// The start poses of a team of `k`: `given` (one per agent, or one home pose that every
/// agent starts from), or seeded random starts in the upper-left quarter when none are given.
pub fn starts(belief: &BeliefMap, k: usize, given: &[Pose], seed: u64) -> Result<Vec<Pose>> {
    if k == 0 {
        return Err(Error::invalid("k", "must be at least 1"));
    }
    if given.is_empty() {
        Ok(crate::planner::random_starts(belief.height, belief.width, k, seed))
    } else if given.len() == k {
        Ok(given.to_vec())
    } else if given.len() == 1 {
        Ok(vec![given[0]; k])
    } else {
        Err(Error::invalid(
            "start",
            format!("{} start poses for a team of {k} (give one for all, or one each)", given.len()),
        ))
    }
}

#[derive(Debug, Serialize)]
pub struct PlanReport {
    pub planner: PlannerName,
    pub k: usize,
    pub seed: u64,
    pub budget_per_round: f64,
    pub total_length: f64,
    pub lengths: Vec<f64>,
    /// With a grid scale: the lengths in metres, and the scale.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub lengths_m: Option<Vec<f64>>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub scale: Option<crate::units::GridScale>,
    /// The sensor range used, px.
    pub sensor_r_max_px: f64,
    pub planning_seconds: f64,
    pub out: String,
}

/// Plans a team from `starts` on `belief` and writes the trajectories to `out`.
pub fn plan(
    planner: &dyn TeamPlanner,
    name: PlannerName,
    belief: &BeliefMap,
    starts: &[Pose],
    seed: u64,
    budget: f64,
    out: &Path,
) -> Result<PlanReport> {
    let t0 = std::time::Instant::now();
    let trajs = planner.plan(belief, starts, seed)?;
    let planning_seconds = t0.elapsed().as_secs_f64();
    trajs.write_csv(out)?;
    let lengths: Vec<f64> = trajs.trajectories.iter().map(|t| t.path_length()).collect();
    Ok(PlanReport {
        planner: name,
        k: starts.len(),
        seed,
        budget_per_round: budget,
        total_length: lengths.iter().sum(),
        lengths,
        lengths_m: None,
        scale: None,
        sensor_r_max_px: 0.0,
        planning_seconds,
        out: out.display().to_string(),
    })
}
