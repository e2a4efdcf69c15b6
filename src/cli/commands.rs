//! Each command's arguments and its run: parse and check the flags, call [`crate::app`],
//! print the result (a table or line on stdout, or JSON with `--json`).

use std::path::PathBuf;

use clap::Args;

use super::args::{parse_pose, planner_name, DiffusionArgs, PlannerOpts, ScaleArgs, SensorArgs};
use super::print_json;
use crate::app;
use crate::app::plan::PlannerName;
use crate::belief::openvocab::{BELIEF_BATCH, BELIEF_DENSE, BELIEF_WINDOW};
use crate::error::{Error, Result};
use crate::gpu::LazyEngine;
use crate::map::BeliefMap;
use crate::named::parse;
use crate::train::NetConfig;
use crate::trajectory::{Pose, TrajectorySet};

/// The engine, unless `cpu` asks for the CPU twin.
fn engine_unless(gpu: &LazyEngine, cpu: bool) -> Result<Option<std::sync::Arc<crate::gpu::Engine>>> {
    if cpu {
        Ok(None)
    } else {
        gpu.get().map(Some)
    }
}

#[derive(Args, Debug)]
pub struct EvalArgs {
    /// Belief map (.npy or gray .png).
    #[arg(long)]
    pub belief: PathBuf,
    /// Trajectories CSV (traj,t,x,y,theta).
    #[arg(long, required_unless_present = "flown", conflicts_with = "flown")]
    pub trajectories: Option<PathBuf>,
    /// Score what was flown instead: a flight log of `simulate` (needs the grid's scale,
    /// --world or --metres-per-px with --origin, to put it on the belief's grid).
    #[arg(long)]
    pub flown: Option<PathBuf>,
    /// Pose spacing the flown paths are resampled at, px (the planners' --spacing).
    #[arg(long, default_value_t = 6.0)]
    pub flown_spacing: f64,
    #[command(flatten)]
    pub scale: ScaleArgs,
    #[command(flatten)]
    pub sensor: SensorArgs,
    /// Machine-readable output on stdout.
    #[arg(long)]
    pub json: bool,
    /// Use the f64 CPU twin instead of the GPU.
    #[arg(long)]
    pub cpu: bool,
}

pub fn eval(gpu: &LazyEngine, a: &EvalArgs) -> Result<()> {
    let belief = BeliefMap::load(&a.belief)?;
    let scale = a.scale.scale(belief.width, belief.height)?;
    let sensor = a.sensor.sensor_at(scale.as_ref())?;
    let trajs = match (&a.trajectories, &a.flown, &scale) {
        (Some(t), _, _) => TrajectorySet::read_csv(t)?,
        (None, Some(f), Some(s)) => {
            // the flight log's 10 Hz states resampled at the planners' pose spacing, so that the
            // soft union over poses scores a flown path as it scores a planned one
            if !(a.flown_spacing.is_finite() && a.flown_spacing > 0.0) {
                return Err(Error::invalid("flown_spacing", format!("{} is not a positive length", a.flown_spacing)));
            }
            let log = crate::io::flight_log::read_flown_poses(f, s)?;
            let resampled = log
                .trajectories
                .into_iter()
                .map(|t| crate::trajectory::Trajectory {
                    id: t.id,
                    poses: crate::planner::resample_spacing(&t.poses, a.flown_spacing),
                })
                .collect();
            TrajectorySet::new(resampled)
        }
        (None, Some(_), None) => {
            return Err(Error::invalid("flown", "a flight log is in metres: give --world DIR or --metres-per-px"))
        }
        (None, None, _) => return Err(Error::invalid("trajectories", "give --trajectories or --flown")),
    };
    let engine = engine_unless(gpu, a.cpu)?;
    let s = app::score::score(engine.as_deref(), &belief, &trajs, sensor, false)?;
    tracing::info!(adapter = %s.scorer, "evaluated");
    let m = crate::eval::Metrics::from_sums(&s.sums, &trajs, &sensor, belief.height, belief.width);
    if a.json {
        print_json(&m)
    } else {
        print!("{}", m.table());
        Ok(())
    }
}

#[derive(Args, Debug)]
pub struct RenderArgs {
    /// Belief map (.npy, H x W, NaN = removed cells).
    #[arg(long)]
    pub belief: PathBuf,
    /// RGB image to blend the belief over (resized to the belief's size).
    #[arg(long)]
    pub image: Option<PathBuf>,
    /// Trajectories (CSV traj,t,x,y,theta in the grid frame).
    #[arg(long)]
    pub trajectories: PathBuf,
    /// Output figure (PNG or SVG, as --format says).
    #[arg(long)]
    pub out: PathBuf,
    /// Figure format: png, or svg (the maps one embedded raster, paths, markers, text and
    /// legend as vectors) [default: svg when --out ends in .svg, else png].
    #[arg(long, value_enum)]
    pub format: Option<crate::eval::plot::Format>,
    /// Blending strength of the belief over --image, in [0, 1].
    #[arg(long, default_value_t = 0.5)]
    pub rho: f64,
    /// Flown states from `simulate` (FLOWN.csv), drawn over the planned paths; needs the
    /// --metres-per-px and --origin the flight used.
    #[arg(long)]
    pub flown: Option<PathBuf>,
    /// The grid's scale (the flight's, with --flown): a scale bar and a north arrow are
    /// drawn.
    #[command(flatten)]
    pub grid: ScaleArgs,
    #[command(flatten)]
    pub sensor: SensorArgs,
    /// Run on the f64 CPU twin instead of the GPU.
    #[arg(long)]
    pub cpu: bool,
    /// Size factor of the figure (1: panels of 256-1024 px, at the image's resolution with
    /// --image).
    #[arg(long, default_value_t = 1.0)]
    pub scale: f64,
    /// Print what was drawn as JSON on stdout.
    #[arg(long)]
    pub json: bool,
}

/// Checks, before any work, that an output file can be written where `--out` says: its
/// folder exists and it is not itself a folder.
fn check_out_file(path: &std::path::Path) -> Result<()> {
    let dir = path.parent().filter(|d| !d.as_os_str().is_empty()).unwrap_or(std::path::Path::new("."));
    if !dir.is_dir() {
        return Err(Error::invalid("out", format!("{}: the folder {} does not exist", path.display(), dir.display())));
    }
    if path.is_dir() {
        return Err(Error::invalid("out", format!("{} is a folder, not a file", path.display())));
    }
    Ok(())
}

pub fn render(gpu: &LazyEngine, a: &RenderArgs) -> Result<()> {
    use crate::eval::plot::Format;
    check_out_file(&a.out)?;
    let svg_name = a.out.extension().is_some_and(|e| e.eq_ignore_ascii_case("svg"));
    let format = a.format.unwrap_or(if svg_name { Format::Svg } else { Format::Png });
    let belief = BeliefMap::load(&a.belief)?;
    let trajs = TrajectorySet::read_csv(&a.trajectories)?;
    let scale = a.grid.scale(belief.width, belief.height)?;
    let sensor = a.sensor.sensor_at(scale.as_ref())?;
    let flown = match (&a.flown, scale) {
        (None, _) => None,
        (Some(f), Some(s)) => Some(crate::io::flight_log::read_flown(f, s.metres_per_px, s.origin)?),
        (Some(_), _) => {
            return Err(Error::invalid("--metres-per-px", "--flown needs the positive metres per pixel of the flight"))
        }
    };
    let engine = engine_unless(gpu, a.cpu)?;
    let sums = app::score::render(
        engine.as_deref(),
        &belief,
        a.image.as_deref(),
        a.rho,
        &trajs,
        flown.as_deref(),
        sensor,
        app::score::Look { metres_per_px: scale.map(|s| s.metres_per_px), scale: a.scale, format },
        &a.out,
    )?;
    tracing::info!(out = %a.out.display(), ?format, "rendered");
    if a.json {
        return print_json(&serde_json::json!({
            "out": a.out.display().to_string(),
            "format": format,
            "belief": [belief.height, belief.width],
            "trajectories": trajs.len(),
            "flown": flown.as_ref().map(|f| f.len()),
            "union_p_det": if sums.belief > 0.0 { sums.union_bv / sums.belief } else { 0.0 },
            "objective_j": sums.objective(),
        }));
    }
    Ok(())
}

#[derive(Args, Debug)]
pub struct DemoArgs {
    /// Output directory.
    #[arg(long, default_value = "out/demo")]
    pub out: PathBuf,
    /// Seed: the same seed on the same adapter gives the same output.
    #[arg(long, default_value_t = 7)]
    pub seed: u64,
    /// Belief map side, cells (square).
    #[arg(long = "belief-size", visible_alias = "size", default_value_t = 256, value_parser = crate::limits::parse::grid_side)]
    pub size: usize,
    /// Drones in the team.
    #[arg(long = "drones", visible_alias = "k", default_value_t = 3, value_parser = crate::limits::parse::team)]
    pub k: usize,
    #[command(flatten)]
    pub sensor: SensorArgs,
    /// Print the report as JSON on stdout.
    #[arg(long)]
    pub json: bool,
    /// Run on the f64 CPU twin instead of the GPU.
    #[arg(long)]
    pub cpu: bool,
}

pub fn demo(gpu: &LazyEngine, a: &DemoArgs) -> Result<()> {
    let sensor = a.sensor.sensor()?;
    let engine = engine_unless(gpu, a.cpu)?;
    let m = app::demo::demo(engine.as_deref(), a.size, a.k, a.seed, sensor, &a.out)?;
    if a.json {
        print_json(&m)
    } else {
        print!("{}", m.table());
        println!("\nwrote belief.npy, belief.png, trajectories.csv, render.png, metrics.json to {}", a.out.display());
        Ok(())
    }
}

#[derive(Args, Debug)]
pub struct DatasetArgs {
    /// Kind of maps: blobs, gaussians or mixed.
    #[arg(long, value_parser = parse::<crate::dataset::Kind>)]
    pub kind: crate::dataset::Kind,
    /// Number of maps in the whole run (all shards together).
    #[arg(long, value_parser = crate::limits::parse::count)]
    pub count: usize,
    /// Side of each map, cells.
    #[arg(long = "belief-size", visible_alias = "size", default_value_t = 256, value_parser = crate::limits::parse::grid_side)]
    pub size: usize,
    /// Seed of the whole run (map i draws from it and i).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Output path.
    #[arg(long)]
    pub out: PathBuf,
    /// Make only the maps with index = I mod N; manifests of all shards concatenate.
    #[arg(long)]
    pub shard: Option<crate::dataset::Shard>,
    /// Also store each map's expert trajectory from this planner (training data): tigris,
    /// lawnmower or greedy.
    #[arg(long, value_parser = classical_planner_name)]
    pub expert: Option<PlannerName>,
    /// Poses per expert trajectory (arc-length resampled).
    #[arg(long, default_value_t = 144, value_parser = crate::limits::parse::poses)]
    pub expert_poses: usize,
    /// Path-length budget of one planning round of the expert, px.
    #[arg(long, default_value_t = 500.0)]
    pub budget: f64,
    #[command(flatten)]
    pub opts: PlannerOpts,
    #[command(flatten)]
    pub sensor: SensorArgs,
    /// Print a summary as JSON on stdout.
    #[arg(long)]
    pub json: bool,
}

pub fn dataset(a: &DatasetArgs) -> Result<()> {
    use crate::dataset::{DatasetSpec, Expert};
    let spec =
        DatasetSpec { kind: a.kind, count: a.count, size: a.size, seed: a.seed, out: a.out.clone(), shard: a.shard };
    let classical = a.opts.classical()?;
    let expert = match a.expert {
        Some(name) => Some(Expert {
            planner: classical.planner(name)?,
            poses: a.expert_poses,
            budget: a.budget,
            sensor: a.sensor.sensor()?,
            team: crate::planner::TeamOpts {
                total_budget: classical.total_budget.unwrap_or(f64::INFINITY),
                refine: classical.refine,
                gpu: None,
            },
            settings: format!("{:?} bbox {} spacing {}", classical.tigris, classical.bbox, classical.spacing),
        }),
        None => None,
    };
    let r = app::dataset::dataset(&spec, expert.as_ref())?;
    if a.json {
        print_json(&r)?;
    }
    Ok(())
}

#[derive(Args, Debug)]
pub struct ClipDatasetArgs {
    /// Towns in the whole run (all shards together); the styles take turns.
    #[arg(long, value_parser = crate::limits::parse::count)]
    pub towns: usize,
    /// Seed: the same seed on the same adapter gives the same output.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Side of each town, metres.
    #[arg(long, default_value_t = 1000.0, allow_negative_numbers = true)]
    pub size_m: f64,
    /// Ground sampling distance, metres per pixel of the image.
    #[arg(long = "metres-per-px", visible_alias = "gsd", default_value_t = 1.0, allow_negative_numbers = true)]
    pub gsd: f64,
    /// Window side in pixels of the town image (as `belief --window`).
    #[arg(long, default_value_t = 224)]
    pub window: usize,
    /// Window stride in pixels (as `belief --stride`).
    #[arg(long, default_value_t = 112)]
    pub stride: usize,
    /// Side each window is resampled to (the model's input), pixels.
    #[arg(long, default_value_t = 64)]
    pub res: usize,
    /// Captions written per window.
    #[arg(long, default_value_t = 4)]
    pub captions: usize,
    /// Output path.
    #[arg(long)]
    pub out: PathBuf,
    /// Make only the towns with index = I mod N (one directory serves all shards).
    #[arg(long)]
    pub shard: Option<crate::dataset::Shard>,
    /// Print the report as JSON on stdout.
    #[arg(long)]
    pub json: bool,
}

pub fn clip_dataset(a: &ClipDatasetArgs) -> Result<()> {
    use crate::train::clip_data::{ClipDataParams, ClipDataSpec, CAPTION_VERSION};
    let params = ClipDataParams {
        caption_version: CAPTION_VERSION,
        towns: a.towns,
        seed: a.seed,
        size_m: a.size_m,
        gsd: a.gsd,
        window: a.window,
        stride: a.stride,
        res: a.res,
        captions_per_window: a.captions,
    };
    let r = app::clip_dataset::clip_dataset(&ClipDataSpec { params, out: a.out.clone(), shard: a.shard })?;
    if a.json {
        return print_json(&r);
    }
    println!("{} towns ({} made now), {} windows, {} captions in {}", r.towns, r.made, r.windows, r.captions, r.out);
    println!("| concept | windows | share |");
    println!("|---|---:|---:|");
    for (name, n) in &r.concept_windows {
        println!("| {name} | {n} | {:.3} |", *n as f64 / r.windows.max(1) as f64);
    }
    Ok(())
}

#[derive(Args, Debug, Clone)]
pub struct WorldArgs {
    /// Seed: the same seed on the same adapter gives the same output.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Side of the square world, metres.
    #[arg(long, default_value_t = 1000.0, allow_negative_numbers = true)]
    pub size_m: f64,
    /// Ground sampling distance, metres per pixel of the image.
    #[arg(long = "metres-per-px", visible_alias = "gsd", default_value_t = 1.0, allow_negative_numbers = true)]
    pub gsd: f64,
    /// Town style: 1 dense centre, 2 suburb, 3 industrial.
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u8).range(1..=3))]
    pub style: u8,
    /// Burning buildings.
    #[arg(long, default_value_t = 1, value_parser = crate::limits::parse::count_or_none)]
    pub fires: usize,
    /// Output directory (rgb.png, classes.png, instances.png, world.json).
    #[arg(long)]
    pub out: PathBuf,
    /// Also write gallery.png: crops of each class, labelled.
    #[arg(long)]
    pub gallery: bool,
    /// Cells per side of belief_buildings.npy, the ground-truth belief for "building"
    /// (share of each cell covered by footprints); 0 writes none.
    #[arg(long, default_value_t = 256, value_parser = crate::limits::parse::grid_side_or_none)]
    pub belief_size: usize,
    /// Print a summary as JSON on stdout.
    #[arg(long)]
    pub json: bool,
}

impl WorldArgs {
    pub fn spec(&self) -> Result<crate::world::WorldSpec> {
        let style = crate::world::Style::from_number(self.style)
            .ok_or_else(|| Error::invalid("--style", format!("{} is not 1, 2 or 3", self.style)))?;
        Ok(crate::world::WorldSpec { seed: self.seed, size_m: self.size_m, gsd: self.gsd, style, fires: self.fires })
    }
}

pub fn world(a: &WorldArgs) -> Result<()> {
    if a.belief_size == 1 {
        return Err(Error::invalid("belief_size", "a belief map needs at least 2 x 2 cells (0 writes none)"));
    }
    let r = app::world::world(&a.spec()?, a.belief_size, a.gallery, &a.out)?;
    if a.json {
        print_json(&r)?;
    }
    Ok(())
}

#[derive(Args, Debug, Clone)]
pub struct PlanArgs {
    /// tigris, lawnmower, greedy or diffusion.
    #[arg(long, value_parser = planner_name)]
    pub planner: PlannerName,
    /// Belief map (.npy, H x W, NaN = removed cells).
    #[arg(long)]
    pub belief: PathBuf,
    /// Start pose `x,y,theta` (grid frame, radians); give one per agent. Without: seeded
    /// random starts in the upper-left quarter.
    #[arg(long, value_parser = parse_pose)]
    pub start: Vec<Pose>,
    /// Path-length budget of one planning round, px (TIGRIS plans --replans rounds).
    #[arg(long, help_heading = "Budget", default_value_t = 500.0)]
    pub budget: f64,
    /// The same in metres (needs the grid's scale).
    #[arg(long, help_heading = "Budget", conflicts_with = "budget")]
    pub budget_m: Option<f64>,
    /// Cap on each drone's whole path in metres (instead of --total-budget; needs the
    /// grid's scale).
    #[arg(long, help_heading = "Budget", conflicts_with_all = ["total_budget", "flight_time"])]
    pub total_budget_m: Option<f64>,
    /// Cap on each drone's whole path as flight time at --speed, seconds (needs the grid's
    /// scale).
    #[arg(long, help_heading = "Budget", conflicts_with = "total_budget")]
    pub flight_time: Option<f64>,
    /// Cruise speed for --flight-time, m/s.
    #[arg(long, help_heading = "Budget", default_value_t = 5.0)]
    pub speed: f64,
    /// Home of every drone in ENU metres, east,north[,heading] (heading in radians
    /// counter-clockwise from east; needs the grid's scale).
    #[arg(long, value_parser = parse_home, conflicts_with = "start")]
    pub home: Option<[f64; 3]>,
    #[command(flatten, next_help_heading = "Scale")]
    pub scale: ScaleArgs,
    #[command(flatten)]
    pub opts: PlannerOpts,
    #[command(flatten, next_help_heading = "Diffusion")]
    pub diffusion: DiffusionArgs,
    /// Drones in the team.
    #[arg(long = "drones", visible_alias = "k", default_value_t = 1)]
    pub k: usize,
    /// Seed of the random starts, the sampler and the planners' draws.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    #[command(flatten, next_help_heading = "Sensor")]
    pub sensor: SensorArgs,
    /// Where the trajectories go (CSV traj,t,x,y,theta).
    #[arg(long, help_heading = "Output")]
    pub out: PathBuf,
    /// Print the report as JSON on stdout.
    #[arg(long, help_heading = "Output")]
    pub json: bool,
}

/// A classical planner's name (an expert of `dataset`): not the diffusion planner.
fn classical_planner_name(s: &str) -> std::result::Result<PlannerName, String> {
    match planner_name(s)? {
        PlannerName::Diffusion => Err("the expert is a classical planner: tigris, lawnmower or greedy".into()),
        p => Ok(p),
    }
}

/// `east,north` or `east,north,heading`.
fn parse_home(s: &str) -> std::result::Result<[f64; 3], String> {
    let v: Vec<f64> = s
        .split(',')
        .map(|t| t.trim().parse::<f64>().map_err(|_| format!("{t:?} is not a number")))
        .collect::<std::result::Result<_, _>>()?;
    match v[..] {
        [e, n] if e.is_finite() && n.is_finite() => Ok([e, n, 0.0]),
        [e, n, h] if v.iter().all(|c| c.is_finite()) => Ok([e, n, h]),
        _ => Err(format!("{s:?} is not east,north[,heading]")),
    }
}

/// A length flag in metres converted to px with `scale`, which it needs.
fn metres_to_px(flag: &str, v: Option<f64>, scale: Option<&crate::units::GridScale>) -> Result<Option<f64>> {
    match (v, scale) {
        (None, _) => Ok(None),
        (Some(m), Some(s)) if m.is_finite() && m > 0.0 => Ok(Some(s.px(m))),
        (Some(m), Some(_)) => Err(Error::invalid(flag, format!("{m} is not a positive length"))),
        (Some(_), None) => Err(Error::invalid(flag, "metres need the grid's scale (--world DIR or --metres-per-px)")),
    }
}

pub fn plan(gpu: &LazyEngine, a: &PlanArgs) -> Result<()> {
    let belief = BeliefMap::load(&a.belief)?;
    let scale = a.scale.scale(belief.width, belief.height)?;
    let sensor = a.sensor.sensor_at(scale.as_ref())?;
    let mut classical = a.opts.classical()?;
    let budget = metres_to_px("budget_m", a.budget_m, scale.as_ref())?.unwrap_or(a.budget);
    let flight = match a.flight_time {
        Some(t) if !(t.is_finite() && t > 0.0) => {
            return Err(Error::invalid("flight_time", format!("{t} is not a positive time")))
        }
        Some(_) if !(a.speed.is_finite() && a.speed > 0.0) => {
            return Err(Error::invalid("speed", format!("{} is not a positive speed", a.speed)))
        }
        Some(t) => Some(t * a.speed),
        None => None,
    };
    if let Some(px) = metres_to_px("total_budget_m", a.total_budget_m, scale.as_ref())? {
        classical.total_budget = Some(px);
    }
    if let Some(px) = metres_to_px("flight_time", flight, scale.as_ref())? {
        classical.total_budget = Some(px);
    }
    let given: Vec<Pose> = match (a.home, &scale) {
        (Some([e, n, h]), Some(s)) => vec![s.to_grid(e, n, h)],
        (Some(_), None) => {
            return Err(Error::invalid("home", "metres need the grid's scale (--world DIR or --metres-per-px)"))
        }
        (None, _) => a.start.clone(),
    };
    let starts = app::plan::starts(&belief, a.k, &given, a.seed)?;
    let diffusion = a.diffusion.for_planner(a.planner, sensor)?;
    let refine_gpu = app::plan::refine_objective(&classical, a.opts.refine_cpu, gpu)?;
    let planner =
        app::plan::team_planner(a.planner, &classical, diffusion.as_ref(), budget, sensor, None, gpu, refine_gpu)?;
    let mut r = app::plan::plan(planner.as_ref(), a.planner, &belief, &starts, a.seed, budget, &a.out)?;
    if let Some(s) = scale {
        r.lengths_m = Some(r.lengths.iter().map(|&l| s.metres(l)).collect());
        r.scale = Some(s);
    }
    r.sensor_r_max_px = sensor.r_max;
    if a.json {
        return print_json(&r);
    }
    let lengths: Vec<String> = r.lengths.iter().map(|l| format!("{l:.1}")).collect();
    println!(
        "{} trajectories, total length {:.1} px ({}), planned in {:.2} s -> {}",
        r.k,
        r.total_length,
        lengths.join(", "),
        r.planning_seconds,
        a.out.display()
    );
    if let Some(m) = &r.lengths_m {
        let m: Vec<String> = m.iter().map(|l| format!("{l:.0} m")).collect();
        println!("path lengths {}", m.join(", "));
    }
    Ok(())
}

#[derive(Args, Debug, Clone)]
pub struct SimulateArgs {
    /// Planned trajectories (CSV traj,t,x,y,theta in the grid frame).
    #[arg(long)]
    pub trajectories: PathBuf,
    #[command(flatten)]
    pub scale: ScaleArgs,
    /// Cells per side of the grid the plan is on (with --world: its metres per cell).
    #[arg(long, default_value_t = 256, value_parser = crate::limits::parse::grid_side)]
    pub belief_size: usize,
    /// Flight altitude, m.
    #[arg(long, default_value_t = 30.0)]
    pub altitude: f64,
    /// Cruise speed and acceleration of the reference, m/s and m/s^2.
    #[arg(long, default_value_t = 5.0)]
    pub speed: f64,
    /// Acceleration limit of the setpoint generator, m/s^2.
    #[arg(long, default_value_t = 2.0)]
    pub accel: f64,
    /// Integration step, s.
    #[arg(long, default_value_t = 0.002)]
    pub dt: f64,
    /// Airframe TOML (assets/airframe.toml documents the default).
    #[arg(long)]
    pub airframe: Option<PathBuf>,
    /// Logged states per second.
    #[arg(long, default_value_t = 10.0)]
    pub log_hz: f64,
    /// Time limit, s; the flight ends sooner, when every drone has held its path's end for
    /// 5 s.
    #[arg(long)]
    pub max_time: Option<f64>,
    /// Output path.
    #[arg(long)]
    pub out: PathBuf,
    /// Print the report as JSON on stdout.
    #[arg(long)]
    pub json: bool,
}

pub fn simulate(gpu: &LazyEngine, a: &SimulateArgs) -> Result<()> {
    check_out_file(&a.out)?;
    let scale = a.scale.scale(a.belief_size, a.belief_size)?.ok_or_else(|| {
        Error::invalid(
            "metres_per_px",
            "the plan's grid needs a scale: --world DIR or --metres-per-px M [--origin x,y]",
        )
    })?;
    let airframe = match &a.airframe {
        Some(p) => crate::sim::Airframe::load(p)?,
        None => crate::sim::Airframe::default(),
    };
    let flight = app::simulate::Flight {
        metres_per_px: scale.metres_per_px,
        origin: scale.origin,
        altitude: a.altitude,
        speed: a.speed,
        accel: a.accel,
        dt: a.dt,
        log_hz: a.log_hz,
        max_time: a.max_time,
        airframe,
    };
    let set = TrajectorySet::read_csv(&a.trajectories)?;
    let bar = crate::progress::bar(0, "frames");
    let r = app::simulate::simulate_with(&*gpu.get()?, &set, &flight, &a.out, &bar)?;
    if a.json {
        return print_json(&r);
    }
    println!("{} drones flown for {:.1} s in {:.2} s -> {}", r.drones, r.simulated_s, r.wall_s, a.out.display());
    println!("| drone | flight time | flown | planned | largest tracking error | completed |");
    println!("|---:|---:|---:|---:|---:|---|");
    for d in &r.per_drone {
        println!(
            "| {} | {:.1} s | {:.1} m | {:.1} m | {:.2} m | {} |",
            d.traj,
            d.flight_time_s,
            d.path_length_flown_m,
            d.path_length_planned_m,
            d.max_tracking_error_m,
            if d.completed { "yes" } else { "no" }
        );
    }
    Ok(())
}

#[derive(Args, Debug, Clone)]
pub struct BeliefArgs {
    /// RGB image (PNG or JPEG).
    #[arg(long)]
    pub image: PathBuf,
    /// What to look for.
    #[arg(long, default_value = "burning building")]
    pub query: String,
    /// CLIP checkpoint directory in the Hugging Face layout (config.json, model.safetensors,
    /// tokenizer.json); default: the shipped weights/clip-aerial, embedded in the binary.
    #[arg(long)]
    pub clip: Option<PathBuf>,
    #[command(flatten)]
    pub map: BeliefMapArgs,
    /// Level of the binary mask (mask.png: belief >= tau).
    #[arg(long, default_value_t = 0.5)]
    pub tau: f64,
    /// Overlay blending (overlay.png).
    #[arg(long, default_value_t = 0.5)]
    pub rho: f64,
    /// Output path.
    #[arg(long)]
    pub out: PathBuf,
    /// Print the report as JSON on stdout.
    #[arg(long)]
    pub json: bool,
}

/// How a belief map is made from CLIP's window scores (`belief`, `eval-clip`).
#[derive(Args, Debug, Clone)]
pub struct BeliefMapArgs {
    /// Window side in image pixels [default: 112, measured on held-out towns (BENCHMARKS.md);
    /// the paper's is 224].
    #[arg(long)]
    pub window: Option<usize>,
    /// Window stride in image pixels [default: half the window].
    #[arg(long)]
    pub stride: Option<usize>,
    /// Gaussian smoothing in cells (0 = none).
    #[arg(long, default_value_t = 1.0, value_parser = crate::limits::parse::sigma)]
    pub sigma: f64,
    /// Cell removal: none, fixed:K, percentile:P or otsu (removed cells are NaN).
    #[arg(long, default_value = "none")]
    pub threshold: crate::belief::openvocab::Threshold,
    /// Side of the belief map in cells.
    #[arg(long = "belief-size", visible_alias = "size", default_value_t = 256, value_parser = crate::limits::parse::grid_side)]
    pub size: usize,
    /// Prompt template with {} for the query (repeat to average several).
    #[arg(long)]
    pub template: Vec<String>,
    /// Negative query (repeat); scores become the query's softmax probability against them.
    #[arg(long)]
    pub negative: Vec<String>,
    /// Windows per GPU batch, at most (the windows run in batches of equal size).
    #[arg(long, default_value_t = BELIEF_BATCH)]
    pub batch: usize,
    /// Weight of the dense (per-patch) map added to the window map, both standardised; 0 is
    /// the paper's window mean [default: 0.5; `run`: 0, the fire's best (BENCHMARKS.md)].
    #[arg(long, value_parser = crate::limits::parse::dense_weight)]
    pub dense: Option<f64>,
}

impl BeliefMapArgs {
    /// The settings, with `belief`'s defaults unless given.
    pub fn params(&self) -> Result<crate::belief::openvocab::BeliefParams> {
        self.params_with(BELIEF_WINDOW, BELIEF_DENSE)
    }

    /// The settings, with windows of `window` px (stride half of it) and a dense weight of
    /// `dense` unless given.
    pub fn params_with(&self, window: usize, dense: f64) -> Result<crate::belief::openvocab::BeliefParams> {
        use crate::belief::openvocab::BeliefParams;
        let window = self.window.unwrap_or(window);
        let stride = self.stride.unwrap_or(window / 2);
        let templates =
            if self.template.is_empty() { BeliefParams::default().templates } else { self.template.clone() };
        if let Some(t) = templates.iter().find(|t| !t.contains("{}")) {
            return Err(Error::invalid("template", format!("{t:?} has no {{}} where the query goes")));
        }
        Ok(BeliefParams {
            window,
            stride,
            sigma: self.sigma,
            threshold: self.threshold,
            size: self.size,
            templates,
            negatives: self.negative.clone(),
            batch: self.batch,
            dense: self.dense.unwrap_or(dense),
        })
    }
}

pub fn belief(gpu: &LazyEngine, a: &BeliefArgs) -> Result<()> {
    let p = a.map.params()?;
    let (b, r) = app::belief::belief(&*gpu.get()?, a.clip.as_deref(), &a.image, &a.query, &p, a.tau, a.rho, &a.out)?;
    if a.json {
        return print_json(&r);
    }
    let n = b.height;
    println!(
        "{n} x {n} belief of {:?} from {} windows in {:.2} s -> {}",
        a.query,
        r.timings.windows,
        r.total_s,
        a.out.display()
    );
    Ok(())
}

#[derive(Args, Debug, Clone)]
pub struct ClipEmbedArgs {
    /// CLIP checkpoint directory (default: the shipped weights/clip-aerial).
    #[arg(long)]
    pub clip: Option<PathBuf>,
    /// Image to embed (repeat); the centred square is resized to the model's input.
    #[arg(long)]
    pub image: Vec<PathBuf>,
    /// Text to embed (repeat).
    #[arg(long)]
    pub text: Vec<String>,
    /// Print the report as JSON on stdout.
    #[arg(long)]
    pub json: bool,
}

pub fn clip_embed(gpu: &LazyEngine, a: &ClipEmbedArgs) -> Result<()> {
    let e = app::belief::embed(&*gpu.get()?, a.clip.as_deref(), &a.image, &a.text)?;
    if a.json {
        return print_json(&e);
    }
    for (i, row) in e.images.iter().zip(&e.cosine) {
        for (t, s) in e.texts.iter().zip(row) {
            println!("{:.4}  {}  {:?}", s, i.file.display(), t.text);
        }
    }
    if e.cosine.is_empty() || e.texts.is_empty() {
        println!("{} image and {} text embeddings (use --json to print them)", e.images.len(), e.texts.len());
    }
    Ok(())
}

#[derive(Args, Debug, Clone)]
pub struct DenoiseArgs {
    /// Network weights (safetensors).
    #[arg(long)]
    pub weights: PathBuf,
    /// Belief map (H, W), shared by the batch (.npy or .png).
    #[arg(long)]
    pub belief: PathBuf,
    /// Noisy sample (B, T, 4) as .npy (float32/float64), channels (x/W - 0.5, y/H - 0.5, sin, cos).
    #[arg(long)]
    pub sample: PathBuf,
    /// Diffusion step k (0 = least noisy).
    #[arg(long)]
    pub step: usize,
    /// Predicted noise (B, T, 4), float32 .npy.
    #[arg(long)]
    pub out: PathBuf,
}

pub fn denoise(gpu: &LazyEngine, a: &DenoiseArgs) -> Result<()> {
    check_out_file(&a.out)?;
    let weights = crate::model::unet::Weights::load(&a.weights)?;
    let belief = BeliefMap::load(&a.belief)?;
    let shape = app::denoise::denoise(&*gpu.get()?, &weights, &belief, &a.sample, a.step, &a.out)?;
    eprintln!("predicted noise {:?} -> {}", shape, a.out.display());
    Ok(())
}

#[derive(Args, Debug, Clone)]
pub struct BenchmarkArgs {
    /// Dataset folders made by `diffippo-gpu dataset` (all their manifest*.jsonl are read);
    /// Table I has a section per kind of map and one for all.
    #[arg(long, num_args = 1.., required = true)]
    pub dataset: Vec<PathBuf>,
    /// Run only the maps at positions I mod N (of all datasets, in order) and write
    /// per_map-I-of-N.csv; `benchmark-merge` joins the shards' folders.
    #[arg(long)]
    pub shard: Option<crate::dataset::Shard>,
    /// Planners, comma-separated: tigris, lawnmower, greedy, diffusion.
    #[arg(long, value_parser = planner_name, value_delimiter = ',', default_value = "tigris,greedy,lawnmower")]
    pub planners: Vec<PlannerName>,
    /// Team sizes (drones), comma-separated.
    #[arg(long = "drones", visible_alias = "k", value_delimiter = ',', default_value = "1")]
    pub k: Vec<usize>,
    /// Use the first N maps only.
    #[arg(long)]
    pub limit: Option<usize>,
    /// Path-length budget of one planning round, px.
    #[arg(long, default_value_t = 500.0)]
    pub budget: f64,
    /// Seed: the same seed on the same adapter gives the same output.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    #[command(flatten)]
    pub opts: PlannerOpts,
    #[command(flatten)]
    pub diffusion: DiffusionArgs,
    /// GPU samplers of the diffusion planner, each on its own device of the adapter with its
    /// own copy of the network, so that maps planned on different threads sample side by
    /// side (1: they take turns on one).
    #[arg(long, default_value_t = crate::planner::diffusion::DEFAULT_SAMPLERS, value_parser = crate::limits::parse::samplers, help_heading = "Diffusion planner")]
    pub samplers: usize,
    #[command(flatten)]
    pub sensor: SensorArgs,
    /// Score with the f64 CPU twin instead of the GPU.
    #[arg(long)]
    pub cpu: bool,
    /// Report folder: per_map.csv, report.md, PNG plots.
    #[arg(long)]
    pub out: PathBuf,
    /// Print the per-map rows as JSON on stdout instead of the report.
    #[arg(long)]
    pub json: bool,
    #[command(flatten)]
    pub figures: FigureArgs,
}

/// How a report's plots are written.
#[derive(Args, Debug, Clone)]
pub struct FigureArgs {
    /// Formats of the plots, comma-separated: png, svg.
    #[arg(long = "format", value_enum, value_delimiter = ',', default_value = "png,svg")]
    pub formats: Vec<crate::eval::plot::Format>,
    /// Size factor of the plots (1: 720 x 480 px).
    #[arg(long = "plot-scale", default_value_t = 1.0)]
    pub scale: f64,
}

impl FigureArgs {
    pub fn figures(&self) -> Result<crate::eval::plot::Figures> {
        if !(self.scale.is_finite() && (0.25..=8.0).contains(&self.scale)) {
            return Err(Error::invalid("scale", format!("{} is not in [0.25, 8]", self.scale)));
        }
        Ok(crate::eval::plot::Figures { formats: self.formats.clone(), scale: self.scale })
    }
}

pub fn benchmark(gpu: &LazyEngine, a: &BenchmarkArgs) -> Result<()> {
    use crate::eval::benchmark::{read_manifests, BenchmarkSpec};
    let sensor = a.sensor.sensor()?;
    let classical = a.opts.classical()?;
    let mut maps = Vec::new();
    for d in &a.dataset {
        maps.extend(read_manifests(d)?);
    }
    maps.truncate(a.limit.unwrap_or(maps.len()));
    if let Some(s) = a.shard {
        maps = maps.into_iter().enumerate().filter(|(i, _)| i % s.count == s.index).map(|(_, m)| m).collect();
    }
    let refine_gpu = if a.cpu { None } else { app::plan::refine_objective(&classical, a.opts.refine_cpu, gpu)? };
    let mut planners = Vec::new();
    for &p in &a.planners {
        let d = a.diffusion.for_planner(p, sensor)?.map(|d| app::plan::Diffusion { samplers: a.samplers, ..d });
        let resample = Some(a.opts.spacing);
        let rg = refine_gpu.clone();
        planners.push(app::plan::team_planner(p, &classical, d.as_ref(), a.budget, sensor, resample, gpu, rg)?);
    }
    let spec = BenchmarkSpec { maps, planners, ks: a.k.clone(), sensor, seed: a.seed };
    let about = app::benchmark::About {
        datasets: &a.dataset,
        shard: a.shard,
        planners: &a.planners,
        budget: a.budget,
        spacing: a.opts.spacing,
        figures: a.figures.figures()?,
    };
    let engine = engine_unless(gpu, a.cpu)?;
    let report = app::benchmark::benchmark(engine.as_deref(), &spec, &about, &a.out)?;
    if a.json {
        let rows = crate::eval::benchmark::read_rows(std::slice::from_ref(&a.out))?;
        return print_json(&serde_json::json!({ "out": a.out.display().to_string(), "rows": rows }));
    }
    print!("{report}");
    Ok(())
}

#[derive(Args, Debug)]
pub struct TrainArgs {
    /// Directories made by `dataset --expert` (every manifest*.jsonl in each).
    #[arg(long, num_args = 1.., required = true)]
    pub dataset: Vec<PathBuf>,
    /// Where the trained (EMA) weights go, f16 safetensors.
    #[arg(long)]
    pub out: PathBuf,
    /// Network size: small (the shipped planner), paper (the authors'), tiny (smoke runs).
    #[arg(long, value_enum, default_value_t = NetConfig::Small)]
    pub config: NetConfig,
    /// Poses per trajectory (the experts' count; a multiple of 8).
    #[arg(long, default_value_t = 144, value_parser = crate::limits::parse::horizon)]
    pub horizon: usize,
    /// Last beta of the noise schedule, kept in the weights (0.02, the authors', ends 150
    /// steps at abar 0.36; 0.1 ends them at 0.006, close to pure noise). Default: the
    /// config's (0.1 for small, 0.02 for paper and tiny).
    #[arg(long)]
    pub beta_end: Option<f64>,
    /// Total optimiser steps (a resumed run continues up to this).
    #[arg(long, default_value_t = 4000)]
    pub steps: u64,
    /// Samples per optimiser step.
    #[arg(long, default_value_t = 16)]
    pub batch: usize,
    /// Peak learning rate (AdamW).
    #[arg(long, default_value_t = 2e-4)]
    pub lr: f64,
    /// Steps of linear learning-rate warm-up.
    #[arg(long, default_value_t = 100)]
    pub warmup: u64,
    /// Seed: the same seed on the same adapter gives the same output.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Weight of the coverage loss (lambda_cov).
    #[arg(long, default_value_t = 0.1)]
    pub coverage_weight: f64,
    /// Weight of the smoothness loss (lambda_sm).
    #[arg(long, default_value_t = 0.05)]
    pub smooth_weight: f64,
    /// Min-SNR-gamma weighting of the noise loss: each sample's squared error times
    /// min(1, gamma / SNR), SNR = abar / (1 - abar) of its step (0: the plain MSE, the paper's).
    #[arg(long, default_value_t = 0.0)]
    pub snr_gamma: f64,
    /// Weight each sample's noise error by 1 / abar (the loss of v-prediction), so that an
    /// error of the predicted x0 counts about alike at every noise level.
    #[arg(long)]
    pub v_loss: bool,
    /// Start from these weights instead of a seeded random network (fine-tuning; the file's
    /// config must be the one `--config`, `--horizon` and `--beta-end` give).
    #[arg(long, conflicts_with = "resume")]
    pub init: Option<PathBuf>,
    /// Continue the run of this checkpoint (settings and network from it).
    #[arg(long)]
    pub resume: Option<PathBuf>,
    /// Checkpoint path (default: OUT with extension .ckpt).
    #[arg(long)]
    pub checkpoint: Option<PathBuf>,
    /// Seconds between checkpoints.
    #[arg(long, default_value_t = 300.0)]
    pub checkpoint_every: f64,
    /// Held-out maps (a dataset directory) for validation plans.
    #[arg(long)]
    pub val: Option<PathBuf>,
    /// Validate every N steps (0: only at the end).
    #[arg(long, default_value_t = 500)]
    pub val_every: u64,
    /// Held-out maps planned at each validation.
    #[arg(long, default_value_t = 8)]
    pub val_maps: usize,
    /// Do not rotate and flip samples.
    #[arg(long)]
    pub no_augment: bool,
    /// Print the report as JSON on stdout.
    #[arg(long)]
    pub json: bool,
    #[command(flatten)]
    pub sensor: SensorArgs,
}

pub fn train(gpu: &LazyEngine, a: &TrainArgs) -> Result<()> {
    use crate::model::unet::UnetConfig;
    use crate::train::{LossWeights, TrainOpts};
    let mut config = a.config.config(a.horizon);
    if let Some(b) = a.beta_end {
        UnetConfig::check_beta_end(b).map_err(|m| Error::invalid("--beta-end", m))?;
        config.beta_end = b;
    }
    config.validate()?;
    if a.horizon % 8 != 0 || a.horizon < 8 {
        return Err(Error::invalid("horizon", format!("{} is not a positive multiple of 8", a.horizon)));
    }
    let opts = TrainOpts {
        lr: a.lr,
        warmup: a.warmup,
        seed: a.seed,
        sensor: a.sensor.sensor()?,
        loss: LossWeights {
            coverage: a.coverage_weight,
            smooth: a.smooth_weight,
            snr_gamma: a.snr_gamma,
            v_loss: a.v_loss,
            ..LossWeights::default()
        },
        ..TrainOpts::default()
    };
    let engine = if a.val.is_some() { Some(gpu.get()?) } else { None };
    let spec = app::train::TrainSpec {
        datasets: a.dataset.clone(),
        val: a.val.clone(),
        out: a.out.clone(),
        config,
        opts,
        steps: a.steps,
        batch: a.batch,
        resume: a.resume.clone(),
        init: a.init.clone(),
        checkpoint: a.checkpoint.clone().unwrap_or_else(|| a.out.with_extension("ckpt")),
        checkpoint_every_s: a.checkpoint_every,
        val_every: a.val_every,
        val_maps: a.val_maps,
        augment: !a.no_augment,
    };
    let r = app::train::train(&spec, engine)?;
    if a.json {
        print_json(&r)
    } else {
        println!(
            "trained {} steps ({} samples, {:.0} s, {:.1} samples/s): wrote {}, {}, {}",
            r.steps, r.samples, r.wall_s, r.samples_per_s, r.out, r.checkpoint, r.plot
        );
        if let Some(l) = r.final_losses {
            println!("final losses: diffusion {:.4}, 1 - J {:.4}, smooth {:.5}", l.diffusion, l.coverage, l.smooth);
        }
        if let Some(v) = r.validation {
            println!(
                "validation: detection {:.4} at {:.0} px (guided {:.4} at {:.0} px)",
                v.detection, v.path_length, v.guided_detection, v.guided_path_length
            );
        }
        Ok(())
    }
}

#[derive(Args, Debug)]
pub struct BenchmarkMergeArgs {
    /// Output folders of `benchmark` runs (their per_map*.csv are read).
    #[arg(long, num_args = 1.., required = true)]
    pub from: Vec<PathBuf>,
    /// Folder for the merged per_map.csv, report.md and plots.
    #[arg(long)]
    pub out: PathBuf,
    #[command(flatten)]
    pub figures: FigureArgs,
}

pub fn benchmark_merge(a: &BenchmarkMergeArgs) -> Result<()> {
    print!("{}", app::benchmark::merge(&a.from, &a.out, &a.figures.figures()?)?);
    Ok(())
}

#[derive(Args, Debug)]
pub struct TrainClipArgs {
    /// A `clip-dataset` directory with all its towns and its tokenizer.json.
    #[arg(long)]
    pub data: PathBuf,
    /// Held-out windows (another `clip-dataset` directory) scored at intervals.
    #[arg(long)]
    pub val: Option<PathBuf>,
    /// The model directory to write (config.json, f16 model.safetensors, tokenizer.json,
    /// training.json, training.png), replaced whole at the end.
    #[arg(long)]
    pub out: PathBuf,
    /// Total optimiser steps (a resumed run continues up to this).
    #[arg(long, default_value_t = 1500)]
    pub steps: u64,
    /// Image-caption pairs per step.
    #[arg(long, default_value_t = 256)]
    pub batch: usize,
    /// Peak learning rate (AdamW).
    #[arg(long, default_value_t = 1e-3)]
    pub lr: f64,
    /// Steps of linear learning-rate warm-up.
    #[arg(long, default_value_t = 50)]
    pub warmup: u64,
    /// AdamW decoupled weight decay.
    #[arg(long, default_value_t = 0.05)]
    pub weight_decay: f64,
    /// Decay of the EMA of the weights (what is written).
    #[arg(long, default_value_t = 0.99)]
    pub ema_decay: f64,
    /// Seed: the same seed on the same adapter gives the same output.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Share of each batch drawn from the windows with a fire (0: uniform; about 13 % of
    /// the windows of 1000 m towns with 1-3 fires have one).
    #[arg(long, default_value_t = 0.0)]
    pub fire_share: f64,
    /// Width of both towers.
    #[arg(long, default_value_t = 128)]
    pub hidden: usize,
    /// Image tower layers.
    #[arg(long, default_value_t = 4)]
    pub layers: usize,
    /// Text tower layers.
    #[arg(long, default_value_t = 2)]
    pub text_layers: usize,
    /// Attention heads of both towers.
    #[arg(long, default_value_t = 4)]
    pub heads: usize,
    /// Patch side, pixels of the model's input (the input side is the data's --res).
    #[arg(long, default_value_t = 8)]
    pub patch: usize,
    /// Text context, tokens.
    #[arg(long, default_value_t = 16)]
    pub context: usize,
    /// Continue the run of this checkpoint (sizes and settings from it).
    #[arg(long)]
    pub resume: Option<PathBuf>,
    /// Checkpoint path (default: OUT.ckpt beside the model directory).
    #[arg(long)]
    pub checkpoint: Option<PathBuf>,
    /// Seconds between checkpoints.
    #[arg(long, default_value_t = 300.0)]
    pub checkpoint_every: f64,
    /// Score the held-out windows every N steps (0: only at the end).
    #[arg(long, default_value_t = 100)]
    pub val_every: u64,
    /// Held-out windows scored at each validation.
    #[arg(long, default_value_t = 1024)]
    pub val_windows: usize,
    /// Held-out towns whose belief maps the finished model is scored on (GPU; 0: none).
    #[arg(long, default_value_t = 5)]
    pub eval_towns: usize,
    /// Print the report as JSON on stdout.
    #[arg(long)]
    pub json: bool,
}

pub fn train_clip(gpu: &LazyEngine, a: &TrainClipArgs) -> Result<()> {
    use crate::train::clip::ClipSize;
    use crate::train::optim::OptimSettings;
    let data_params = crate::train::clip_data::ClipDataParams::read(&a.data)?;
    let run = app::train_clip::ClipRun {
        size: ClipSize {
            hidden: a.hidden,
            layers: a.layers,
            text_layers: a.text_layers,
            heads: a.heads,
            res: data_params.res,
            patch: a.patch,
            context: a.context,
            projection: a.hidden,
        },
        settings: OptimSettings {
            lr: a.lr,
            warmup: a.warmup,
            weight_decay: a.weight_decay,
            clip: 1.0,
            ema_decay: a.ema_decay,
        },
        batch: a.batch,
        seed: a.seed,
        fire_share: a.fire_share,
    };
    for (what, v) in [("lr", a.lr), ("weight_decay", a.weight_decay), ("ema_decay", a.ema_decay)] {
        if !(v.is_finite() && v >= 0.0) || (what == "ema_decay" && v >= 1.0) {
            return Err(Error::invalid(what, format!("{v} is out of range")));
        }
    }
    let engine = if a.eval_towns > 0 { gpu.get().ok() } else { None };
    let out_name = a.out.file_name().map(|n| n.to_string_lossy().to_string()).unwrap_or_else(|| "clip".into());
    let spec = app::train_clip::TrainClipSpec {
        data: a.data.clone(),
        val: a.val.clone(),
        out: a.out.clone(),
        checkpoint: a.checkpoint.clone().unwrap_or_else(|| a.out.with_file_name(format!("{out_name}.ckpt"))),
        resume: a.resume.clone(),
        run,
        steps: a.steps,
        val_every: a.val_every,
        val_windows: a.val_windows,
        checkpoint_every_s: a.checkpoint_every,
        eval_towns: a.eval_towns,
    };
    let r = app::train_clip::train_clip(&spec, engine.as_deref())?;
    if a.json {
        return print_json(&r);
    }
    println!(
        "trained {} steps ({} windows, {} parameters, {:.0} s, {:.0} pairs/s): wrote {} and {}",
        r.steps, r.windows, r.n_params, r.wall_s, r.pairs_per_s, r.out, r.checkpoint
    );
    if let Some(v) = r.validation {
        println!(
            "held-out windows: top-1 {:.3}, concept AUC {:.3}, fire AUC {:.3} ('a house on fire' {:.3})",
            v.top1, v.mean_concept_auc, v.fire_auc, v.house_on_fire_auc
        );
    }
    if let Some(b) = &r.belief {
        print_belief_eval(b);
    }
    Ok(())
}

fn print_belief_eval(b: &app::train_clip::BeliefEval) {
    println!("| query | target | mean AUC | towns with the target in the top 5 % | per town |");
    println!("|---|---|---:|---:|---|");
    for q in &b.queries {
        let per: Vec<String> = q.towns.iter().map(|t| format!("{:.3}", t.auc)).collect();
        println!(
            "| {} | {} | {:.3} | {} of {} | {} |",
            q.query,
            q.target,
            q.mean_auc,
            q.top5_towns,
            q.towns.len(),
            per.join(" ")
        );
    }
    println!("mean belief map: {:.2} s", b.mean_belief_s);
}

#[derive(Args, Debug)]
pub struct EvalClipArgs {
    /// CLIP checkpoint directory (default: the shipped weights/clip-aerial).
    #[arg(long)]
    pub clip: Option<PathBuf>,
    /// Held-out towns (world seeds 900001 on, the styles in turn, one fire each).
    #[arg(long, default_value_t = 5, value_parser = crate::limits::parse::count)]
    pub towns: usize,
    /// Queries as QUERY=TARGET, TARGET "fire" or a class name (default: the four).
    #[arg(long, num_args = 1..)]
    pub query: Vec<String>,
    #[command(flatten)]
    pub belief: BeliefMapArgs,
    /// Print the report as JSON on stdout.
    #[arg(long)]
    pub json: bool,
}

pub fn eval_clip(gpu: &LazyEngine, a: &EvalClipArgs) -> Result<()> {
    use app::train_clip::{belief_eval, default_queries, held_out_towns, QueryTarget};
    let queries = if a.query.is_empty() {
        default_queries()
    } else {
        a.query
            .iter()
            .map(|q| {
                let (query, target) =
                    q.rsplit_once('=').ok_or_else(|| Error::invalid("query", format!("{q:?} is not QUERY=TARGET")))?;
                Ok(QueryTarget { query: query.to_string(), target: target.to_string() })
            })
            .collect::<Result<Vec<_>>>()?
    };
    if a.towns == 0 {
        return Err(Error::invalid("towns", "must be at least 1"));
    }
    let (w, tok) = app::belief::load_clip(a.clip.as_deref())?;
    let p = a.belief.params()?;
    let engine = gpu.get()?;
    let r = belief_eval(&engine, &w, &tok, &held_out_towns(a.towns), &queries, &p)?;
    if a.json {
        return print_json(&r);
    }
    println!("templates {:?}, negatives {:?}, {} x {} cells", r.templates, r.negatives, r.cells, r.cells);
    print_belief_eval(&r);
    Ok(())
}

/// The default scene of `run` when neither --world nor --image is given: a procedural town
/// whose seed no training used (the held-out towns of BENCHMARKS.md are 900001-900005).
pub const DEFAULT_TOWN_SEED: u64 = 900001;

/// `run`'s belief windows, px: with the shipped CLIP, 112 px windows at stride 56 found the
/// fire in every run of the held-out towns where the paper's 224 missed some (BENCHMARKS.md).
pub const RUN_WINDOW: usize = 112;

#[derive(Args, Debug, Clone)]
pub struct RunArgs {
    /// World directory (`world` output: rgb.png, world.json with the burning building).
    #[arg(long, help_heading = "Scene", conflicts_with = "image")]
    pub world: Option<PathBuf>,
    /// Aerial image (PNG, JPEG or GeoTIFF), georeferenced by its GeoTIFF tags or a world file
    /// beside it (.pgw/.jgw/.tfw/.wld), or placed with --origin-latlon and --metres-per-px.
    #[arg(long, help_heading = "Scene")]
    pub image: Option<PathBuf>,
    /// Without --world or --image: the procedural town of this seed, generated into the
    /// output's world/ folder.
    #[arg(long, help_heading = "Scene", default_value_t = DEFAULT_TOWN_SEED)]
    pub town_seed: u64,
    /// Latitude,longitude (degrees, WGS84) of the local frame's (0, 0): world.json's origin
    /// corner, or an image's lower-left corner [default for a world: 47.3769,8.5417].
    #[arg(long, help_heading = "Scene", value_parser = crate::geo::parse_latlon, allow_hyphen_values = true)]
    pub origin_latlon: Option<[f64; 2]>,
    /// CRS of the image's world file: wgs84, utm:ZONE{n|s} (or epsg:4326 / 326ZZ / 327ZZ), or
    /// local (metres from --origin-latlon); a GeoTIFF's own GeoKeys are used without it.
    #[arg(long, help_heading = "Scene")]
    pub crs: Option<crate::geo::Crs>,
    /// Metres per pixel of an image with no georeference (with --origin-latlon).
    #[arg(long, help_heading = "Scene", visible_alias = "gsd")]
    pub metres_per_px: Option<f64>,
    /// Target position east,north in metres of the scene's frame (repeat for several);
    /// default for a world: its burning buildings.
    #[arg(long, help_heading = "Scene", value_parser = super::args::parse_xy, allow_hyphen_values = true)]
    pub target: Vec<[f64; 2]>,
    /// Target position as latitude,longitude in degrees (repeat for several).
    #[arg(long, help_heading = "Scene", value_parser = crate::geo::parse_latlon, allow_hyphen_values = true)]
    pub target_latlon: Vec<[f64; 2]>,
    /// What to look for.
    #[arg(long, help_heading = "Belief", default_value = "burning building")]
    pub query: String,
    /// CLIP checkpoint directory in the Hugging Face layout; default: the shipped one.
    #[arg(long, help_heading = "Belief")]
    pub clip: Option<PathBuf>,
    #[command(flatten)]
    pub map: BeliefMapArgs,
    /// Team sizes, comma-separated: each is flown --runs times.
    #[arg(long, help_heading = "Mission", value_delimiter = ',', default_value = "1,3,5", visible_alias = "k", value_parser = crate::limits::parse::team)]
    pub drones: Vec<usize>,
    /// Planner: greedy, tigris, diffusion or lawnmower (greedy found the fire soonest in the
    /// held-out towns, BENCHMARKS.md).
    #[arg(long, help_heading = "Mission", value_parser = planner_name, default_value = "greedy")]
    pub planner: PlannerName,
    /// Home of every drone, east,north in metres of the scene's frame [default: a seeded home
    /// per run inside the map].
    #[arg(long, help_heading = "Mission", value_parser = super::args::parse_xy, conflicts_with = "home_latlon", allow_hyphen_values = true)]
    pub home: Option<[f64; 2]>,
    /// Home of every drone as latitude,longitude (degrees).
    #[arg(long, help_heading = "Mission", value_parser = crate::geo::parse_latlon, allow_hyphen_values = true)]
    pub home_latlon: Option<[f64; 2]>,
    /// Monte Carlo runs per team size (seeded homes, sampler seeds and wind), five as the paper.
    #[arg(long, help_heading = "Mission", default_value_t = 5, value_parser = crate::limits::parse::count)]
    pub runs: usize,
    /// Seed: the same seed on the same adapter gives the same output.
    #[arg(long, help_heading = "Mission", default_value_t = 0)]
    pub seed: u64,
    /// Fly only this shard of the runs, I/N (runs r with r mod N = I), for a Slurm array or an
    /// indexed Job: each shard's runs-I-of-N.csv concatenate into the whole Monte Carlo.
    #[arg(long, help_heading = "Mission")]
    pub shard: Option<crate::dataset::Shard>,
    /// Flight time of each drone's battery, s (a straight flight home from the far corner
    /// of the map is kept in reserve).
    #[arg(long, help_heading = "Mission", default_value_t = 1200.0)]
    pub flight_time: f64,
    /// Path of one planning round per drone, m [default: the paper's, 850 cells of its 256-cell
    /// map alone and 500 in a team, scaled to the map].
    #[arg(long, help_heading = "Mission")]
    pub round_m: Option<f64>,
    /// Planning rounds at most (a team replans after each round without a detection).
    #[arg(long, help_heading = "Mission", default_value_t = 8)]
    pub max_rounds: usize,
    /// Flight altitude above home, m.
    #[arg(long, help_heading = "Flight", default_value_t = 40.0)]
    pub altitude: f64,
    /// Cruise speed, m/s.
    #[arg(long, help_heading = "Flight", default_value_t = 5.0)]
    pub speed: f64,
    /// Acceleration of the reference, m/s^2.
    #[arg(long, help_heading = "Flight", default_value_t = 2.0)]
    pub accel: f64,
    /// Integration step of the simulation, s.
    #[arg(long, help_heading = "Flight", default_value_t = 0.005)]
    pub dt: f64,
    /// Logged states per second.
    #[arg(long, help_heading = "Flight", default_value_t = 10.0)]
    pub log_hz: f64,
    /// Airframe TOML (assets/airframe.toml documents the default).
    #[arg(long, help_heading = "Flight")]
    pub airframe: Option<PathBuf>,
    /// Strongest mean wind, m/s: each run draws a wind from any direction up to it, with gusts
    /// up to half of it (0: still air).
    #[arg(long, help_heading = "Flight", default_value_t = 3.0)]
    pub wind: f64,
    /// Camera ground range, m (the planner's sensor range on the map's cells).
    #[arg(long, help_heading = "Camera", default_value_t = 100.0, visible_alias = "range-m")]
    pub range: f64,
    /// Camera field of view, degrees, around the drone's heading.
    #[arg(long, help_heading = "Camera", default_value_t = 60.0, visible_alias = "fov-deg")]
    pub camera_fov: f64,
    /// Seconds the target must stay in view to count as found.
    #[arg(long, help_heading = "Camera", default_value_t = 1.0)]
    pub dwell: f64,
    /// Range sharpness k_r of the planner's sensor.
    #[arg(long, help_heading = "Camera", default_value_t = 1.0)]
    pub k_r: f64,
    /// Angle sharpness k_theta of the planner's sensor.
    #[arg(long, help_heading = "Camera", default_value_t = 5.0)]
    pub k_theta: f64,
    #[command(flatten)]
    pub opts: PlannerOpts,
    #[command(flatten)]
    pub diffusion: DiffusionArgs,
    /// Waypoint spacing of the QGroundControl plans, m.
    #[arg(long, help_heading = "Output", default_value_t = 25.0)]
    pub waypoint_spacing: f64,
    /// Output directory (written whole at the end; an earlier output there is replaced).
    #[arg(long, help_heading = "Output")]
    pub out: PathBuf,
    /// Also write flight.gif per team size: run 0's drones moving, the belief cleared where
    /// their cameras have looked.
    #[arg(long, help_heading = "Output")]
    pub gif: bool,
    /// Also write render.svg per team size (the mission render with vector paths and text).
    #[arg(long, help_heading = "Output")]
    pub svg: bool,
    /// Print the summary as JSON on stdout.
    #[arg(long, help_heading = "Output")]
    pub json: bool,
}

pub fn run_mission(gpu: &LazyEngine, a: &RunArgs) -> Result<()> {
    use crate::app::run::{Scene, Settings};
    if a.out.file_name().is_none() {
        return Err(Error::invalid("out", format!("{} is not a directory name", a.out.display())));
    }
    let mut generated = None;
    let mut scene = match (&a.world, &a.image) {
        (Some(w), _) => Scene::from_world(w, a.origin_latlon)?,
        (None, Some(i)) => Scene::from_image(i, a.crs, a.origin_latlon, a.metres_per_px)?,
        (None, None) => {
            // the default town, moved into the output when the mission is written
            let spec = crate::app::train_clip::held_out_town(a.town_seed);
            let parent = a.out.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(std::path::Path::new("."));
            std::fs::create_dir_all(parent).map_err(|e| Error::io(parent, e))?;
            let dir = crate::io::temporary_dir_in(parent)?;
            generated = Some(dir.clone());
            let s = crate::world::generate(&spec)
                .and_then(|w| w.with_truth_belief(0).write(&dir))
                .and_then(|_| Scene::from_world(&dir, a.origin_latlon));
            match s {
                Ok(mut s) => {
                    s.label = format!("town of seed {} (world/)", a.town_seed);
                    s
                }
                Err(e) => {
                    crate::io::discard_dir(&dir);
                    return Err(e);
                }
            }
        }
    };
    let georef = scene.georef;
    if !a.target.is_empty() || !a.target_latlon.is_empty() {
        let mut t = a.target.clone();
        for [lat, lon] in &a.target_latlon {
            t.push(georef.frame.from_latlon(*lat, *lon)?);
        }
        scene.targets = t;
        scene.target_source = "--target".into();
    }
    if let Err(e) = scene.check_targets() {
        if let Some(d) = &generated {
            crate::io::discard_dir(d);
        }
        return Err(e);
    }
    let home = match (a.home, a.home_latlon) {
        (Some(h), _) => Some(h),
        (None, Some([lat, lon])) => Some(georef.frame.from_latlon(lat, lon)?),
        (None, None) => None,
    };
    let airframe = match &a.airframe {
        Some(p) => crate::sim::Airframe::load(p)?,
        None => crate::sim::Airframe::default(),
    };
    let settings = Settings {
        query: a.query.clone(),
        clip: a.clip.clone(),
        belief: a.map.params_with(RUN_WINDOW, 0.0)?,
        teams: a.drones.clone(),
        planner: a.planner,
        classical: a.opts.classical()?,
        diffusion: a.diffusion.for_planner(a.planner, crate::sensor::Sensor::default())?,
        home,
        altitude: a.altitude,
        speed: a.speed,
        accel: a.accel,
        dt: a.dt,
        log_hz: a.log_hz,
        camera: crate::eval::detect::Camera {
            range_m: a.range,
            fov_deg: a.camera_fov,
            dwell_s: a.dwell,
            min_alt_m: 0.5 * a.altitude,
        },
        k_r: a.k_r,
        k_theta: a.k_theta,
        flight_time_s: a.flight_time,
        round_m: a.round_m,
        max_rounds: a.max_rounds,
        runs: a.runs,
        seed: a.seed,
        airframe,
        wind_m_s: a.wind,
        gif: a.gif,
        svg: a.svg,
        shard: a.shard,
        waypoint_spacing_m: a.waypoint_spacing,
        include: generated.iter().map(|d| (d.clone(), "world".to_string())).collect(),
    };
    let res = app::run::run(gpu, &scene, &settings, &a.out, crate::progress::interactive() && !a.json);
    if let Some(dir) = &generated {
        if dir.exists() {
            crate::io::discard_dir(dir);
        }
    }
    let r = res?;
    if a.json {
        return print_json(&r);
    }
    println!(
        "\"{}\" on {} ({} m cells), {}: {} -> {}",
        r.query,
        r.world,
        r.metres_per_cell,
        crate::named::Named::name(r.planner),
        r.target_source,
        a.out.display()
    );
    println!(
        "| drones | runs | found | first detection mean | median | min | max | flight time mean | P_det | redundancy |"
    );
    println!("|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|");
    for t in &r.teams {
        let s = |v: &Option<crate::app::run::Stats>, f: &dyn Fn(&crate::app::run::Stats) -> f64, unit: &str| {
            v.as_ref().map_or("-".to_string(), |x| format!("{:.1}{unit}", f(x)))
        };
        let d = &t.first_detection_s.stats;
        println!(
            "| {} | {} | {} | {} | {} | {} | {} | {} | {} | {} |",
            t.drones,
            t.runs,
            t.found,
            s(d, &|x| x.mean, " s"),
            s(d, &|x| x.median, " s"),
            s(d, &|x| x.min, " s"),
            s(d, &|x| x.max, " s"),
            s(&t.flight_time_s, &|x| x.mean, " s"),
            t.p_det.as_ref().map_or("-".into(), |x| format!("{:.3}", x.mean)),
            t.redundancy.as_ref().map_or("-".into(), |x| format!("{:.3}", x.mean)),
        );
    }
    println!(
        "belief {:.1} s, planning {:.1} s, simulation {:.1} s, total {:.1} s on {}",
        r.belief_s, r.planning_s, r.simulation_s, r.wall_s, r.adapter
    );
    Ok(())
}
