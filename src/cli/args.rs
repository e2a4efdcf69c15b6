//! Argument groups several commands share, their parsers, and their conversion into the
//! library's settings (where the checks that name flags live).

use std::path::PathBuf;

use clap::Args;

use crate::app::plan::{Classical, Diffusion, PlannerName};
use crate::error::{Error, Result};
use crate::model::unet::{UnetConfig, Weights};
use crate::named::parse;
use crate::planner::diffusion::{SampleOpts, Sampler};
use crate::planner::{Refine, TigrisParams, TigrisReward};
use crate::sensor::Sensor;
use crate::trajectory::Pose;

#[derive(Args, Debug, Clone, Copy)]
pub struct SensorArgs {
    /// Sensor range in px.
    #[arg(long, default_value_t = 25.0)]
    pub r_max: f64,
    /// Total field of view in degrees.
    #[arg(long, default_value_t = 60.0)]
    pub fov_deg: f64,
    /// Range sharpness k_r.
    #[arg(long, default_value_t = 1.0)]
    pub k_r: f64,
    /// Angle sharpness k_theta.
    #[arg(long, default_value_t = 5.0)]
    pub k_theta: f64,
    /// Sensor range in metres (instead of --r-max; needs the grid's scale: --world or
    /// --metres-per-px).
    #[arg(long, conflicts_with = "r_max")]
    pub range_m: Option<f64>,
}

impl SensorArgs {
    /// The sensor in px; `--range-m` is refused (this command has no grid scale).
    pub fn sensor(&self) -> Result<Sensor> {
        self.sensor_at(None)
    }

    /// The sensor in px of a grid of `scale` (`--range-m` converted with it).
    pub fn sensor_at(&self, scale: Option<&crate::units::GridScale>) -> Result<Sensor> {
        let r_max = match (self.range_m, scale) {
            (None, _) => self.r_max,
            (Some(m), Some(s)) if m.is_finite() && m > 0.0 => s.px(m),
            (Some(m), Some(_)) => return Err(Error::invalid("range_m", format!("{m} is not a positive length"))),
            (Some(_), None) => {
                return Err(Error::invalid(
                    "range_m",
                    "metres need the grid's scale (--world DIR or --metres-per-px); without one give --r-max in px",
                ))
            }
        };
        let s = Sensor { r_max, fov_deg: self.fov_deg, k_r: self.k_r, k_theta: self.k_theta };
        s.validate()?;
        Ok(s)
    }
}

/// The metric scale of the belief grid: from a world directory or given.
#[derive(Args, Debug, Clone)]
pub struct ScaleArgs {
    /// World directory (world.json) the belief map was made from (by `world` or by `belief`
    /// over its rgb.png): the grid's metres per cell and origin come from it.
    #[arg(long, conflicts_with_all = ["metres_per_px", "georef"])]
    pub world: Option<PathBuf>,
    /// A georeferenced image the belief grid covers (GeoTIFF tags, or a .pgw/.jgw/.tfw world
    /// file beside it, as `run --image` reads): the grid's metres per cell and origin come
    /// from it.
    #[arg(long, conflicts_with = "metres_per_px")]
    pub georef: Option<PathBuf>,
    /// CRS of --georef's world file (wgs84, utm:ZONE{n|s}, EPSG:326ZZ, local); a GeoTIFF
    /// names its own.
    #[arg(long, requires = "georef", value_parser = |s: &str| s.parse::<crate::geo::Crs>())]
    pub crs: Option<crate::geo::Crs>,
    /// Metres per cell of the belief grid (with --origin): lengths and poses in metres.
    #[arg(long, visible_alias = "gsd")]
    pub metres_per_px: Option<f64>,
    /// ENU metres (east, north) of the centre of cell (0, 0), with --metres-per-px.
    #[arg(long, value_parser = parse_xy, default_value = "0,0")]
    pub origin: [f64; 2],
}

impl ScaleArgs {
    /// The scale of a `width` x `height` belief grid, if one is given.
    pub fn scale(&self, width: usize, height: usize) -> Result<Option<crate::units::GridScale>> {
        use crate::units::GridScale;
        if let Some(img) = &self.georef {
            return crate::geo::grid_over_image(img, self.crs, width, height).map(Some);
        }
        match (&self.world, self.metres_per_px) {
            (Some(dir), _) => GridScale::of_world(dir, width, height).map(Some),
            (None, Some(m)) => GridScale::new(m, self.origin).map(Some),
            (None, None) => Ok(None),
        }
    }
}

pub fn parse_pose(s: &str) -> std::result::Result<Pose, String> {
    let v: Vec<f64> = s
        .split(',')
        .map(|t| t.trim().parse::<f64>().map_err(|_| format!("{t:?} is not a number")))
        .collect::<std::result::Result<_, _>>()?;
    match v[..] {
        [x, y, th] if v.iter().all(|c| c.is_finite()) => Ok(Pose::new(x, y, th)),
        _ => Err(format!("{s:?} is not x,y,theta")),
    }
}

pub fn parse_xy(s: &str) -> std::result::Result<[f64; 2], String> {
    let v: Vec<f64> = s
        .split(',')
        .map(|t| t.trim().parse::<f64>().map_err(|_| format!("{t:?} is not a number")))
        .collect::<std::result::Result<_, _>>()?;
    match v[..] {
        [x, y] if x.is_finite() && y.is_finite() => Ok([x, y]),
        _ => Err(format!("{s:?} is not x,y")),
    }
}

pub fn planner_name(s: &str) -> std::result::Result<PlannerName, String> {
    parse(s)
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum SamplerName {
    Ddpm,
    Ddim,
}

/// `--guidance-weight`: how a guided step weights the coverage gradient.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum GuidanceWeightName {
    /// s * var_t (the DDPM posterior variance, at most 0.02): gentle.
    Var,
    /// s * sqrt(abar_i), i the loop index, as the authors' sampler: about s at every step.
    Authors,
}

impl From<GuidanceWeightName> for crate::planner::diffusion::GuidanceWeight {
    fn from(n: GuidanceWeightName) -> Self {
        match n {
            GuidanceWeightName::Var => Self::Var,
            GuidanceWeightName::Authors => Self::Authors,
        }
    }
}

/// Settings of the diffusion planner (`plan --planner diffusion`, `benchmark`, `bench plan`).
#[derive(Args, Debug, Clone)]
pub struct DiffusionArgs {
    /// Network weights (safetensors, names = the PyTorch module paths; see
    /// tools/convert_checkpoint.py), e.g. from `diffippo-gpu train` [default: the shipped
    /// planner, weights/planner-small.safetensors, embedded in the binary].
    #[arg(long)]
    pub weights: Option<PathBuf>,
    /// Use a network of the authors' size with seeded random weights (throughput benchmarks
    /// only: its plans are meaningless); seeded by --weights-seed.
    #[arg(long, conflicts_with = "weights")]
    pub random_weights: bool,
    /// Seed of the random weights (with --random-weights).
    #[arg(long, default_value_t = 0)]
    pub weights_seed: u64,
    /// Poses per trajectory (a multiple of 8).
    #[arg(long, default_value_t = 144, value_parser = crate::limits::parse::horizon)]
    pub horizon: usize,
    /// Sampler: ddpm (the paper's 150 steps) or ddim (fewer steps, --steps).
    #[arg(long, value_enum, default_value_t = SamplerName::Ddpm)]
    pub sampler: SamplerName,
    /// DDIM steps (DDPM always walks every training step).
    #[arg(long, default_value_t = 25)]
    pub steps: usize,
    /// DDIM stochasticity (0 = deterministic).
    #[arg(long, default_value_t = 0.0)]
    pub eta: f64,
    /// Coverage guidance scale s: a guided step adds s * w_t * dJ/dx_t (0 = off), w_t as
    /// --guidance-weight says. The defaults (authors, 1) are the best of a sweep with the
    /// shipped planner (BENCHMARKS.md).
    #[arg(long, default_value_t = 1.0)]
    pub guidance_scale: f64,
    /// Weight w_t of the coverage gradient at a guided step.
    #[arg(long, value_enum, default_value_t = GuidanceWeightName::Authors)]
    pub guidance_weight: GuidanceWeightName,
    /// Guide every g-th denoising step.
    #[arg(long, default_value_t = 5)]
    pub guidance_every: usize,
    /// Smoothness guidance weight on the squared second differences of positions (0 = off).
    #[arg(long, default_value_t = 0.0)]
    pub smooth_scale: f64,
    /// Teams sampled per plan as one network batch (of at most 16 trajectories; more teams
    /// take more batches), each guided on its own union: the one whose union objective J on
    /// the belief is highest is kept (before --refine). 1 = the paper's single sample.
    #[arg(long, default_value_t = 1, value_parser = crate::limits::parse::candidates)]
    pub candidates: usize,
}

impl DiffusionArgs {
    pub fn load_weights(&self) -> Result<Weights> {
        match (&self.weights, self.random_weights) {
            (Some(p), _) => Weights::load(p),
            (None, true) => {
                tracing::warn!("--random-weights: an untrained network; its plans are meaningless (throughput only)");
                Weights::random(&UnetConfig::default(), self.weights_seed)
            }
            (None, false) => {
                tracing::info!("diffusion planner: the shipped weights ({})", crate::model::unet::SHIPPED_FILE);
                Weights::shipped()
            }
        }
    }

    pub fn sample_opts(&self, sensor: Sensor, seed: u64) -> Result<SampleOpts> {
        if !(self.eta.is_finite() && self.eta >= 0.0) {
            return Err(Error::invalid("--eta", format!("{} is not a non-negative number", self.eta)));
        }
        let sampler = match self.sampler {
            SamplerName::Ddpm => Sampler::Ddpm,
            SamplerName::Ddim => Sampler::Ddim { steps: self.steps, eta: self.eta },
        };
        let o = SampleOpts {
            horizon: self.horizon,
            sampler,
            guidance_scale: self.guidance_scale,
            guidance_weight: self.guidance_weight.into(),
            guidance_every: self.guidance_every,
            smooth_scale: self.smooth_scale,
            seed,
            sensor,
        };
        o.validate()?;
        Ok(o)
    }

    /// The network and sampling settings, for the diffusion planner only (None for others).
    pub fn for_planner(&self, name: PlannerName, sensor: Sensor) -> Result<Option<Diffusion>> {
        if name != PlannerName::Diffusion {
            return Ok(None);
        }
        let weights = self.load_weights()?;
        let sample = self.sample_opts(sensor, 0)?;
        let trained = weights.config.n_timesteps;
        if let Sampler::Ddim { steps, .. } = sample.sampler {
            if steps > trained {
                return Err(Error::invalid(
                    "--steps",
                    format!(
                        "{steps} DDIM steps, but the network was trained on {trained} noise levels (at most {trained})"
                    ),
                ));
            }
        }
        Ok(Some(Diffusion {
            weights,
            sample,
            candidates: self.candidates,
            samplers: crate::planner::diffusion::DEFAULT_SAMPLERS,
        }))
    }
}

/// Planner settings shared by `plan`, `benchmark` and `dataset`.
#[derive(Args, Debug, Clone)]
pub struct PlannerOpts {
    /// TIGRIS planning rounds.
    #[arg(long, help_heading = "TIGRIS", default_value_t = 4)]
    pub replans: usize,
    /// TIGRIS tree iterations per round.
    #[arg(long, help_heading = "TIGRIS", default_value_t = 400)]
    pub iterations: usize,
    /// Switch off TIGRIS's Near-set expansion / pruning / closed nodes / smoothing.
    #[arg(long, help_heading = "TIGRIS")]
    pub no_near: bool,
    /// Switch off TIGRIS's pruning.
    #[arg(long, help_heading = "TIGRIS")]
    pub no_prune: bool,
    /// Switch off TIGRIS's closed nodes.
    #[arg(long, help_heading = "TIGRIS")]
    pub no_closed: bool,
    /// Switch off TIGRIS's path smoothing.
    #[arg(long, help_heading = "TIGRIS")]
    pub no_smooth: bool,
    /// TIGRIS Near set: radius (px) and how many of the nearest open nodes are extended.
    #[arg(long, help_heading = "TIGRIS", default_value_t = 12.0)]
    pub near_radius: f64,
    /// TIGRIS Near set: how many of the nearest open nodes are extended.
    #[arg(long, help_heading = "TIGRIS", default_value_t = 3)]
    pub near_max: usize,
    /// TIGRIS pruning radius, px.
    #[arg(long, help_heading = "TIGRIS", default_value_t = 4.0)]
    pub prune_radius: f64,
    /// TIGRIS: take the shortest branch reaching this fraction of the best branch's reward.
    #[arg(long, help_heading = "TIGRIS", default_value_t = 1.0)]
    pub reward_fraction: f64,
    /// TIGRIS: prior probability of presence = belief x this scale (clamped below 1).
    #[arg(long, help_heading = "TIGRIS", default_value_t = 1.0)]
    pub prior_scale: f64,
    /// Cap on each agent's whole path, px (every planner: TIGRIS plans rounds until it is spent,
    /// at most --replans; the diffusion planner cuts each sampled path at it). Default: none.
    #[arg(long, help_heading = "Budget")]
    pub total_budget: Option<f64>,
    /// TIGRIS reward: entropy (entropy reduction, TIGRIS's) or detection (expected first
    /// detections).
    #[arg(long, help_heading = "TIGRIS", value_parser = parse::<TigrisReward>, default_value = "entropy")]
    pub reward: TigrisReward,
    /// Lawnmower over the bounding box of the belief mass instead of the whole map.
    #[arg(long, help_heading = "Lawnmower")]
    pub bbox: bool,
    /// Pose spacing of every output trajectory, px.
    #[arg(long, help_heading = "Output", default_value_t = 6.0)]
    pub spacing: f64,
    /// Coverage-gradient refinement of every plan, drone after drone on the belief the
    /// earlier ones left: Adam iterations (0 = off; the diffusion planner's sampled team is
    /// refined after its guidance).
    #[arg(long, help_heading = "Refinement", default_value_t = 0)]
    pub refine: usize,
    /// Adam step of the refinement, px (1 measured better than 0.5 and as good as 1.5).
    #[arg(long, help_heading = "Refinement", default_value_t = 1.0)]
    pub refine_step: f64,
    /// Refinement: headings are optimised too instead of following the path.
    #[arg(long, help_heading = "Refinement")]
    pub refine_heading: bool,
    /// Refinement on the CPU (the f64 twin) instead of the GPU's visibility kernels.
    #[arg(long, help_heading = "Refinement")]
    pub refine_cpu: bool,
}

impl PlannerOpts {
    /// The classical planners' settings, checked.
    pub fn classical(&self) -> Result<Classical> {
        let c = Classical {
            tigris: TigrisParams {
                iterations: self.iterations,
                replans: self.replans,
                near: !self.no_near,
                prune: !self.no_prune,
                closed: !self.no_closed,
                smooth: !self.no_smooth,
                reward_fraction: self.reward_fraction,
                near_radius: self.near_radius,
                near_max: self.near_max,
                prune_radius: self.prune_radius,
                prior_scale: self.prior_scale,
                reward: self.reward,
                ..TigrisParams::default()
            },
            bbox: self.bbox,
            spacing: self.spacing,
            total_budget: self.total_budget,
            refine: Refine { iterations: self.refine, step: self.refine_step, free_heading: self.refine_heading },
        };
        c.validate()?;
        Ok(c)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    #[derive(Parser)]
    struct Wrap {
        #[command(flatten)]
        d: DiffusionArgs,
    }

    #[test]
    fn the_diffusion_flags_default_to_the_samplers_defaults() {
        let got = Wrap::parse_from(["x"]).d.sample_opts(Sensor::default(), 0).unwrap();
        assert_eq!(format!("{got:?}"), format!("{:?}", SampleOpts::default()));
    }
}
