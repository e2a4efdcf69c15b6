//! The command line: `info`, `eval`, `render`, `demo`, `bench`.

use std::path::{Path, PathBuf};

use clap::{Args, Parser, Subcommand};

use crate::error::{Error, Result};
use crate::eval::Metrics;
use crate::gpu::{adapter_report, GpuContext};
use crate::io::image::{read_rgb_resized, save_png};
use crate::kernels::visibility::{run_visibility, VisRequest, VisibilityKernels};
use crate::map::BeliefMap;
use crate::reference;
use crate::reference::visibility::VisSums;
use crate::render::{render_panels, RenderInput};
use crate::sensor::Sensor;
use crate::trajectory::TrajectorySet;

#[derive(Parser, Debug)]
#[command(name = "diffippo-gpu", version, about = "DIFF-IPPO drone search planning on the GPU (wgpu + WGSL)")]
pub struct Cli {
    /// Adapter to use: a case-insensitive substring of its name, or a backend (vulkan, metal, dx12).
    #[arg(long, global = true, env = "DIFFIPPO_ADAPTER")]
    pub adapter: Option<String>,
    /// More logging on stderr (-v debug, -vv trace); RUST_LOG overrides.
    #[arg(short, long, global = true, action = clap::ArgAction::Count)]
    pub verbose: u8,
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Subcommand, Debug)]
pub enum Command {
    /// List every GPU adapter with backend, type and the limits that matter.
    Info {
        #[arg(long)]
        json: bool,
    },
    /// Score trajectories on a belief map: P_det, path length, coverage, efficiency, redundancy.
    Eval(EvalArgs),
    /// Render belief | visibility | belief left, with the trajectories, to a PNG.
    Render(RenderArgs),
    /// Synthetic belief map + lawnmower team, evaluated and rendered (the main job until the
    /// full pipeline lands).
    Demo(DemoArgs),
    /// Plan trajectories: the diffusion planner or a classical one (TIGRIS, lawnmower, greedy).
    Plan(PlanArgs),
    /// One network evaluation (predicted noise) on a given sample, to check a converted
    /// checkpoint against its PyTorch source.
    Denoise(DenoiseArgs),
    /// Fly planned trajectories with simulated quadrotors on the GPU (take-off, waypoint
    /// following under the geometric controller) and log the flown states.
    Simulate(SimulateArgs),
    /// Open-vocabulary belief map of a text query over an RGB image (CLIP, sliding windows).
    Belief(BeliefArgs),
    /// Unit-normalised CLIP embeddings of images and texts, and their cosine similarities.
    ClipEmbed(ClipEmbedArgs),
    /// Every planner on every map of a dataset: per-map CSV, Table I/II report, plots.
    Benchmark(BenchmarkArgs),
    /// Synthetic belief datasets (blobs, scattered Gaussians, mixed) with previews and a manifest.
    Dataset(DatasetArgs),
    /// Procedural satellite view of a town with burning buildings, and its ground truth
    /// (class map, building instances, world.json).
    World(WorldArgs),
    /// Throughput benchmarks.
    #[command(subcommand)]
    Bench(crate::bench::BenchCommand),
}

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
}

impl SensorArgs {
    pub fn sensor(&self) -> Result<Sensor> {
        let s = Sensor { r_max: self.r_max, fov_deg: self.fov_deg, k_r: self.k_r, k_theta: self.k_theta };
        s.validate()?;
        Ok(s)
    }
}

#[derive(Args, Debug)]
pub struct EvalArgs {
    /// Belief map (.npy or gray .png).
    #[arg(long)]
    pub belief: PathBuf,
    /// Trajectories CSV (traj,t,x,y,theta).
    #[arg(long)]
    pub trajectories: PathBuf,
    #[command(flatten)]
    pub sensor: SensorArgs,
    /// Machine-readable output on stdout.
    #[arg(long)]
    pub json: bool,
    /// Use the f64 CPU twin instead of the GPU.
    #[arg(long)]
    pub cpu: bool,
}

#[derive(Args, Debug)]
pub struct RenderArgs {
    #[arg(long)]
    pub belief: PathBuf,
    /// RGB image to blend the belief over (resized to the belief's size).
    #[arg(long)]
    pub image: Option<PathBuf>,
    #[arg(long)]
    pub trajectories: PathBuf,
    /// Output PNG.
    #[arg(long)]
    pub out: PathBuf,
    /// Blending strength of the belief over --image, in [0, 1].
    #[arg(long, default_value_t = 0.5)]
    pub rho: f64,
    /// Flown states from `simulate` (FLOWN.csv), drawn over the planned paths; needs the
    /// --metres-per-px and --origin the flight used.
    #[arg(long)]
    pub flown: Option<PathBuf>,
    #[arg(long)]
    pub metres_per_px: Option<f64>,
    #[arg(long, value_parser = parse_xy, default_value = "0,0")]
    pub origin: [f64; 2],
    #[command(flatten)]
    pub sensor: SensorArgs,
    #[arg(long)]
    pub cpu: bool,
}

/// Flown positions of a `simulate` CSV back in grid px, one path per trajectory id (in id
/// order).
pub fn read_flown(path: &Path, metres_per_px: f64, origin: [f64; 2]) -> Result<Vec<Vec<(f64, f64)>>> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    let mut lines = text.lines();
    let header = lines.next().unwrap_or("");
    if !header.starts_with("traj,time,x,y,z") {
        return Err(Error::format(path, "not a flown-states CSV from `simulate` (header traj,time,x,y,z,...)"));
    }
    let mut by: std::collections::BTreeMap<u64, Vec<(f64, f64)>> = Default::default();
    for (n, l) in lines.enumerate() {
        let f: Vec<&str> = l.split(',').collect();
        let parse = |i: usize| f.get(i).and_then(|v| v.trim().parse::<f64>().ok()).filter(|v| v.is_finite());
        let (Some(id), Some(x), Some(y)) = (f.first().and_then(|v| v.trim().parse::<u64>().ok()), parse(2), parse(3))
        else {
            return Err(Error::format(path, format!("line {}: expected traj,time,x,y,...", n + 2)));
        };
        by.entry(id).or_default().push(((x - origin[0]) / metres_per_px, (origin[1] - y) / metres_per_px));
    }
    Ok(by.into_values().collect())
}

#[derive(Args, Debug)]
pub struct DemoArgs {
    /// Output directory.
    #[arg(long, default_value = "out/demo")]
    pub out: PathBuf,
    #[arg(long, default_value_t = 7)]
    pub seed: u64,
    /// Map size (square).
    #[arg(long, default_value_t = 256)]
    pub size: usize,
    /// Team size.
    #[arg(long, default_value_t = 3)]
    pub k: usize,
    #[command(flatten)]
    pub sensor: SensorArgs,
    #[arg(long)]
    pub json: bool,
    #[arg(long)]
    pub cpu: bool,
}

#[derive(Args, Debug)]
pub struct DatasetArgs {
    #[arg(long, value_enum)]
    pub kind: crate::dataset::Kind,
    /// Number of maps in the whole run (all shards together).
    #[arg(long)]
    pub count: usize,
    #[arg(long, default_value_t = 256)]
    pub size: usize,
    #[arg(long)]
    pub seed: u64,
    #[arg(long)]
    pub out: PathBuf,
    /// Make only the maps with index = I mod N; manifests of all shards concatenate.
    #[arg(long)]
    pub shard: Option<crate::dataset::Shard>,
    /// Also store each map's expert trajectory from this planner (training data).
    #[arg(long, value_enum)]
    pub expert: Option<PlannerName>,
    /// Poses per expert trajectory (arc-length resampled).
    #[arg(long, default_value_t = 144)]
    pub expert_poses: usize,
    /// Path-length budget of one planning round of the expert, px.
    #[arg(long, default_value_t = 500.0)]
    pub budget: f64,
    #[command(flatten)]
    pub opts: PlannerOpts,
    #[command(flatten)]
    pub sensor: SensorArgs,
}

#[derive(Args, Debug, Clone)]
pub struct WorldArgs {
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Side of the square world, metres.
    #[arg(long, default_value_t = 1000.0, allow_negative_numbers = true)]
    pub size_m: f64,
    /// Ground sampling distance, metres per pixel.
    #[arg(long, default_value_t = 1.0, allow_negative_numbers = true)]
    pub gsd: f64,
    /// Town style: 1 dense centre, 2 suburb, 3 industrial.
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u8).range(1..=3))]
    pub style: u8,
    /// Burning buildings.
    #[arg(long, default_value_t = 1)]
    pub fires: usize,
    /// Output directory (rgb.png, classes.png, instances.png, world.json).
    #[arg(long)]
    pub out: PathBuf,
    /// Also write gallery.png: crops of each class, labelled.
    #[arg(long)]
    pub gallery: bool,
    /// Cells per side of belief_buildings.npy, the ground-truth belief for "building"
    /// (share of each cell covered by footprints); 0 writes none.
    #[arg(long, default_value_t = 256)]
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

fn world_cmd(a: &WorldArgs) -> Result<()> {
    let spec = a.spec()?;
    let t0 = std::time::Instant::now();
    // A bar only for worlds that take a while (4 Mpx and up: a second or more here).
    let bands = crate::world::progress_len(&spec)?;
    let bar = if bands * bands >= 128 * 128 {
        crate::progress::bar(bands as u64, "bands")
    } else {
        indicatif::ProgressBar::hidden()
    };
    let world = crate::world::generate_with(&spec, &|| bar.inc(1))?.with_truth_belief(a.belief_size);
    bar.finish_and_clear();
    let gen_s = t0.elapsed().as_secs_f64();
    world.write(&a.out)?;
    if a.gallery {
        let g = crate::world::gallery(&world, spec.seed);
        save_png(&image::DynamicImage::ImageRgb8(g), &a.out.join("gallery.png"))?;
    }
    let m = &world.meta;
    tracing::info!(
        seconds = gen_s,
        buildings = m.buildings.len(),
        burning = ?m.burning,
        out = %a.out.display(),
        "world written"
    );
    if a.json {
        print_json(&serde_json::json!({
            "out": a.out,
            "seed": m.seed,
            "style": m.style,
            "style_name": m.style_name,
            "width": m.width,
            "height": m.height,
            "metres_per_px": m.metres_per_px,
            "origin": m.origin,
            "buildings": m.buildings.len(),
            "burning": m.burning,
            "class_fractions": m.class_fractions,
            "generate_s": gen_s,
        }))?;
    }
    Ok(())
}

fn dataset(a: &DatasetArgs) -> Result<()> {
    use crate::dataset::{write_with, DatasetSpec, Expert};
    let spec =
        DatasetSpec { kind: a.kind, count: a.count, size: a.size, seed: a.seed, out: a.out.clone(), shard: a.shard };
    spec.validate()?;
    a.opts.validate()?;
    if a.expert_poses < 2 {
        return Err(Error::invalid("--expert-poses", "need at least 2"));
    }
    let expert = match a.expert {
        Some(name) => Some(Expert {
            planner: a.opts.planner(name)?,
            poses: a.expert_poses,
            budget: a.budget,
            sensor: a.sensor.sensor()?,
        }),
        None => None,
    };
    let todo = spec.pending(expert.is_some());
    let total = spec.indices().len();
    if todo < total {
        tracing::info!(done = total - todo, todo, "resuming: finished maps are kept");
    }
    let bar = crate::progress::bar(total as u64, "maps");
    let t0 = std::time::Instant::now();
    let entries = write_with(&spec, expert.as_ref(), &|| bar.inc(1))?;
    bar.finish_and_clear();
    let secs = t0.elapsed().as_secs_f64();
    tracing::info!(
        maps = entries.len(),
        made = todo,
        seconds = secs,
        maps_per_minute = if secs > 0.0 { todo as f64 / secs * 60.0 } else { 0.0 },
        manifest = %spec.manifest_path().display(),
        "dataset written"
    );
    Ok(())
}

/// Runs the forward pass on the GPU (or the CPU twin) and returns sums plus, when asked,
/// the union visibility map.
pub fn visibility(
    adapter: Option<&str>,
    cpu: bool,
    belief: &BeliefMap,
    trajs: &TrajectorySet,
    sensor: Sensor,
    union_map: bool,
) -> Result<(VisSums, Vec<f32>, String)> {
    if trajs.is_empty() {
        return Err(Error::invalid("--trajectories", "no trajectories"));
    }
    if cpu {
        let t: Vec<_> = trajs.trajectories.iter().map(|t| t.poses.clone()).collect();
        let f = reference::visibility::forward(belief, &t, &sensor);
        let map = if union_map { f.union_map().into_iter().map(|v| v as f32).collect() } else { Vec::new() };
        return Ok((f.sums, map, "CPU twin (f64)".into()));
    }
    let ctx = GpuContext::new(adapter)?;
    let kernels = VisibilityKernels::new(&ctx)?;
    let out = run_visibility(&ctx, &kernels, belief, trajs, sensor, VisRequest { union_map, ..Default::default() })?;
    let sums = out.sums.ok_or_else(|| Error::Gpu("no sums read back".into()))?;
    Ok((sums, out.union_map, ctx.adapter_label()))
}

fn print_json<T: serde::Serialize>(v: &T) -> Result<()> {
    let s = serde_json::to_string_pretty(v).map_err(|e| Error::invalid("json", e.to_string()))?;
    println!("{s}");
    Ok(())
}

fn eval(adapter: Option<&str>, a: &EvalArgs) -> Result<()> {
    let sensor = a.sensor.sensor()?;
    let belief = BeliefMap::load(&a.belief)?;
    let trajs = TrajectorySet::read_csv(&a.trajectories)?;
    let (sums, _, label) = visibility(adapter, a.cpu, &belief, &trajs, sensor, false)?;
    tracing::info!(adapter = %label, "evaluated");
    let m = Metrics::from_sums(&sums, &trajs, &sensor, belief.height, belief.width);
    if a.json {
        print_json(&m)
    } else {
        print!("{}", m.table());
        Ok(())
    }
}

/// Renders to `out`, computing visibility with the GPU or the twin.
pub fn render_to(
    adapter: Option<&str>,
    cpu: bool,
    belief: &BeliefMap,
    image: Option<&Path>,
    rho: f64,
    trajs: &TrajectorySet,
    sensor: Sensor,
    out: &Path,
) -> Result<VisSums> {
    render_flown(adapter, cpu, belief, image, rho, trajs, None, sensor, out)
}

/// [`render_to`] with flown paths (grid px) drawn over the planned ones.
pub fn render_flown(
    adapter: Option<&str>,
    cpu: bool,
    belief: &BeliefMap,
    image: Option<&Path>,
    rho: f64,
    trajs: &TrajectorySet,
    flown: Option<&[Vec<(f64, f64)>]>,
    sensor: Sensor,
    out: &Path,
) -> Result<VisSums> {
    if !(0.0..=1.0).contains(&rho) {
        return Err(Error::invalid("--rho", format!("{rho} is not in [0, 1]")));
    }
    let rgb = image.map(|p| read_rgb_resized(p, belief.width, belief.height)).transpose()?;
    let (sums, vis, _) = visibility(adapter, cpu, belief, trajs, sensor, true)?;
    let img = render_panels(&RenderInput {
        height: belief.height,
        width: belief.width,
        belief: &belief.data,
        visibility: &vis,
        trajectories: trajs,
        overlay: rgb.as_ref().map(|i| (i, rho)),
        flown,
    })?;
    save_png(&image::DynamicImage::ImageRgb8(img), out)?;
    Ok(sums)
}

fn render(adapter: Option<&str>, a: &RenderArgs) -> Result<()> {
    let sensor = a.sensor.sensor()?;
    let belief = BeliefMap::load(&a.belief)?;
    let trajs = TrajectorySet::read_csv(&a.trajectories)?;
    let flown = match (&a.flown, a.metres_per_px) {
        (None, _) => None,
        (Some(f), Some(m)) if m.is_finite() && m > 0.0 => Some(read_flown(f, m, a.origin)?),
        (Some(_), _) => {
            return Err(Error::invalid("--metres-per-px", "--flown needs the positive metres per pixel of the flight"))
        }
    };
    render_flown(adapter, a.cpu, &belief, a.image.as_deref(), a.rho, &trajs, flown.as_deref(), sensor, &a.out)?;
    tracing::info!(out = %a.out.display(), "rendered");
    Ok(())
}

fn demo(adapter: Option<&str>, a: &DemoArgs) -> Result<()> {
    let sensor = a.sensor.sensor()?;
    if a.size < 16 || a.size > 8192 {
        return Err(Error::invalid("--size", format!("{} is not in 16..=8192", a.size)));
    }
    if a.k == 0 || a.k > a.size / 4 {
        return Err(Error::invalid("--k", format!("{} agents do not fit a {} px map", a.k, a.size)));
    }
    std::fs::create_dir_all(&a.out).map_err(|e| Error::io(&a.out, e))?;
    let belief = crate::belief::synthetic::gaussians(a.size, a.size, 6, a.seed);
    // Lanes as far apart as the sector's width at full range: 2 r_max sin(fov / 2).
    let spacing = (2.0 * sensor.r_max * sensor.half_fov().sin()).max(2.0);
    let trajs = crate::planner::lawnmower(a.size, a.size, a.k, spacing, 4.0);
    belief.save(&a.out.join("belief.npy"))?;
    belief.save(&a.out.join("belief.png"))?;
    trajs.write_csv(&a.out.join("trajectories.csv"))?;
    let sums = render_to(adapter, a.cpu, &belief, None, 0.5, &trajs, sensor, &a.out.join("render.png"))?;
    let m = Metrics::from_sums(&sums, &trajs, &sensor, belief.height, belief.width);
    let json = serde_json::to_string_pretty(&m).map_err(|e| Error::invalid("json", e.to_string()))?;
    crate::io::atomic_write(&a.out.join("metrics.json"), |w| w.write_all(json.as_bytes()))?;
    if a.json {
        println!("{json}");
    } else {
        print!("{}", m.table());
        println!("\nwrote belief.npy, belief.png, trajectories.csv, render.png, metrics.json to {}", a.out.display());
    }
    Ok(())
}

fn info(adapter: Option<&str>, json: bool) -> Result<()> {
    let list = adapter_report(adapter);
    if list.is_empty() {
        return Err(Error::NoAdapter);
    }
    if json {
        return print_json(&list);
    }
    for a in &list {
        println!(
            "{} {} [{} / {}] driver {} {}",
            if a.chosen { "*" } else { " " },
            a.name,
            a.backend,
            a.device_type,
            a.driver,
            a.driver_info
        );
        println!(
            "    max storage binding {} MiB, max buffer {} MiB, uniform binding {} KiB, storage buffers/stage {}, \
             workgroup {} (x {}), shared {} KiB, groups/dim {}",
            a.max_storage_buffer_binding_size >> 20,
            a.max_buffer_size >> 20,
            a.max_uniform_buffer_binding_size >> 10,
            a.max_storage_buffers_per_shader_stage,
            a.max_compute_invocations_per_workgroup,
            a.max_compute_workgroup_size_x,
            a.max_compute_workgroup_storage_size >> 10,
            a.max_compute_workgroups_per_dimension
        );
    }
    Ok(())
}

pub fn run(cli: &Cli) -> Result<()> {
    let adapter = cli.adapter.as_deref();
    match &cli.command {
        Command::Info { json } => info(adapter, *json),
        Command::Eval(a) => eval(adapter, a),
        Command::Render(a) => render(adapter, a),
        Command::Demo(a) => demo(adapter, a),
        Command::Dataset(a) => dataset(a),
        Command::World(a) => world_cmd(a),
        Command::Plan(a) => plan(adapter, a),
        Command::Denoise(a) => denoise(adapter, a),
        Command::Belief(a) => belief_cmd(adapter, a),
        Command::Simulate(a) => simulate(adapter, a),
        Command::ClipEmbed(a) => clip_embed(adapter, a),
        Command::Benchmark(a) => benchmark(adapter, a),
        Command::Bench(b) => crate::bench::run(adapter, b),
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum PlannerName {
    Tigris,
    Lawnmower,
    Greedy,
    Diffusion,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum SamplerName {
    Ddpm,
    Ddim,
}

/// Settings of the diffusion planner (`plan --planner diffusion`, `benchmark`, `bench plan`).
#[derive(Args, Debug, Clone)]
pub struct DiffusionArgs {
    /// Network weights (safetensors, names = the PyTorch module paths; see tools/convert_checkpoint.py).
    #[arg(long)]
    pub weights: Option<PathBuf>,
    /// Use a network of the authors' size with seeded random weights (benchmarks before
    /// trained weights exist); seeded by --weights-seed.
    #[arg(long, conflicts_with = "weights")]
    pub random_weights: bool,
    #[arg(long, default_value_t = 0)]
    pub weights_seed: u64,
    /// Poses per trajectory (a multiple of 8).
    #[arg(long, default_value_t = 144)]
    pub horizon: usize,
    #[arg(long, value_enum, default_value_t = SamplerName::Ddpm)]
    pub sampler: SamplerName,
    /// DDIM steps (DDPM always walks every training step).
    #[arg(long, default_value_t = 25)]
    pub steps: usize,
    /// DDIM stochasticity (0 = deterministic).
    #[arg(long, default_value_t = 0.0)]
    pub eta: f64,
    /// Coverage guidance scale s: a guided step adds s * var_t * dJ/dx_t (0 = off).
    #[arg(long, default_value_t = 0.5)]
    pub guidance_scale: f64,
    /// Guide every g-th denoising step.
    #[arg(long, default_value_t = 5)]
    pub guidance_every: usize,
    /// Smoothness guidance weight on the squared second differences of positions (0 = off).
    #[arg(long, default_value_t = 0.0)]
    pub smooth_scale: f64,
}

impl DiffusionArgs {
    pub fn load_weights(&self) -> Result<crate::model::unet::Weights> {
        use crate::model::unet::{UnetConfig, Weights};
        match (&self.weights, self.random_weights) {
            (Some(p), _) => Weights::load(p),
            (None, true) => Weights::random(&UnetConfig::default(), self.weights_seed),
            (None, false) => Err(Error::invalid(
                "--weights",
                "the diffusion planner needs --weights W.safetensors (or --random-weights for benchmarks)",
            )),
        }
    }

    pub fn sample_opts(
        &self,
        sensor: crate::sensor::Sensor,
        seed: u64,
    ) -> Result<crate::planner::diffusion::SampleOpts> {
        use crate::planner::diffusion::{SampleOpts, Sampler};
        if self.horizon == 0 || self.horizon % 8 != 0 {
            return Err(Error::invalid("--horizon", format!("{} is not a positive multiple of 8", self.horizon)));
        }
        if self.guidance_every == 0 {
            return Err(Error::invalid("--guidance-every", "must be at least 1"));
        }
        for (flag, v) in
            [("--guidance-scale", self.guidance_scale), ("--smooth-scale", self.smooth_scale), ("--eta", self.eta)]
        {
            if !v.is_finite() || v < 0.0 {
                return Err(Error::invalid(flag, format!("{v} is not a non-negative number")));
            }
        }
        let sampler = match self.sampler {
            SamplerName::Ddpm => Sampler::Ddpm,
            SamplerName::Ddim => {
                if self.steps == 0 {
                    return Err(Error::invalid("--steps", "must be at least 1"));
                }
                Sampler::Ddim { steps: self.steps, eta: self.eta }
            }
        };
        Ok(SampleOpts {
            horizon: self.horizon,
            sampler,
            guidance_scale: self.guidance_scale,
            guidance_every: self.guidance_every,
            smooth_scale: self.smooth_scale,
            seed,
            sensor,
        })
    }
}

/// The team planner `name`: classical planners decoupled agent by agent, the diffusion
/// planner as one batch.
pub fn team_planner(
    name: PlannerName,
    opts: &PlannerOpts,
    diffusion: &DiffusionArgs,
    budget: f64,
    sensor: crate::sensor::Sensor,
    resample: Option<f64>,
    adapter: Option<&str>,
    refine_gpu: Option<std::sync::Arc<crate::planner::refine::GpuObjective>>,
) -> Result<Box<dyn crate::planner::TeamPlanner>> {
    if name == PlannerName::Diffusion {
        let w = diffusion.load_weights()?;
        let o = diffusion.sample_opts(sensor, 0)?;
        return Ok(Box::new(crate::planner::diffusion::DiffusionPlanner::new(w, o, resample, adapter)));
    }
    Ok(Box::new(crate::planner::Decoupled {
        planner: opts.planner(name)?,
        budget,
        spacing: opts.spacing,
        sensor,
        team: crate::planner::TeamOpts {
            total_budget: opts.total_budget.unwrap_or(f64::INFINITY),
            refine: crate::planner::Refine {
                iterations: opts.refine,
                step: opts.refine_step,
                free_heading: opts.refine_heading,
            },
            gpu: refine_gpu,
        },
    }))
}

/// Planner settings shared by `plan` and `benchmark`.
#[derive(Args, Debug, Clone)]
pub struct PlannerOpts {
    /// TIGRIS planning rounds.
    #[arg(long, default_value_t = 4)]
    pub replans: usize,
    /// TIGRIS tree iterations per round.
    #[arg(long, default_value_t = 400)]
    pub iterations: usize,
    /// Switch off TIGRIS's Near-set expansion / pruning / closed nodes / smoothing.
    #[arg(long)]
    pub no_near: bool,
    #[arg(long)]
    pub no_prune: bool,
    #[arg(long)]
    pub no_closed: bool,
    #[arg(long)]
    pub no_smooth: bool,
    /// TIGRIS Near set: radius (px) and how many of the nearest open nodes are extended.
    #[arg(long, default_value_t = 12.0)]
    pub near_radius: f64,
    #[arg(long, default_value_t = 3)]
    pub near_max: usize,
    /// TIGRIS pruning radius, px.
    #[arg(long, default_value_t = 4.0)]
    pub prune_radius: f64,
    /// TIGRIS: take the shortest branch reaching this fraction of the best branch's reward.
    #[arg(long, default_value_t = 1.0)]
    pub reward_fraction: f64,
    /// TIGRIS: prior probability of presence = belief x this scale (clamped below 1).
    #[arg(long, default_value_t = 1.0)]
    pub prior_scale: f64,
    /// Cap on each agent's whole path, px (every classical planner; TIGRIS plans rounds until
    /// it is spent, at most --replans; the diffusion planner ignores it). Default: none.
    #[arg(long)]
    pub total_budget: Option<f64>,
    /// TIGRIS reward: entropy reduction (TIGRIS) or expected first detections.
    #[arg(long, value_enum, default_value_t = crate::planner::TigrisReward::Entropy)]
    pub reward: crate::planner::TigrisReward,
    /// Lawnmower over the bounding box of the belief mass instead of the whole map.
    #[arg(long)]
    pub bbox: bool,
    /// Pose spacing of every output trajectory, px.
    #[arg(long, default_value_t = 6.0)]
    pub spacing: f64,
    /// Coverage-gradient refinement of every classical plan: Adam iterations (0 = off; the
    /// diffusion planner has its own guidance and ignores it).
    #[arg(long, default_value_t = 0)]
    pub refine: usize,
    /// Adam step of the refinement, px (1 measured better than 0.5 and as good as 1.5).
    #[arg(long, default_value_t = 1.0)]
    pub refine_step: f64,
    /// Refinement: headings are optimised too instead of following the path.
    #[arg(long)]
    pub refine_heading: bool,
    /// Refinement on the CPU (the f64 twin) instead of the GPU's visibility kernels.
    #[arg(long)]
    pub refine_cpu: bool,
}

impl PlannerOpts {
    pub fn validate(&self) -> Result<()> {
        if self.replans == 0 || self.iterations == 0 {
            return Err(Error::invalid("--replans/--iterations", "must be at least 1"));
        }
        if !(self.near_radius >= 0.0 && self.prune_radius >= 0.0) {
            return Err(Error::invalid("--near-radius/--prune-radius", "must be non-negative"));
        }
        if !(self.prior_scale > 0.0 && self.prior_scale <= 1.0) {
            return Err(Error::invalid("--prior-scale", format!("{} is not in (0, 1]", self.prior_scale)));
        }
        if let Some(t) = self.total_budget {
            if !(t.is_finite() && t > 0.0) {
                return Err(Error::invalid("--total-budget", format!("{t} is not a positive length")));
            }
        }
        if !(self.refine_step.is_finite() && self.refine_step > 0.0) {
            return Err(Error::invalid("--refine-step", format!("{} is not a positive length", self.refine_step)));
        }
        if !(self.reward_fraction > 0.0 && self.reward_fraction <= 1.0) {
            return Err(Error::invalid("--reward-fraction", format!("{} is not in (0, 1]", self.reward_fraction)));
        }
        Ok(())
    }

    /// Where `--refine` takes its gradient from: the GPU unless `--refine-cpu` (or refinement is
    /// off). Without any adapter it falls back to the CPU twin with a warning, unless an
    /// adapter was asked for by name.
    pub fn refine_objective(
        &self,
        adapter: Option<&str>,
    ) -> Result<Option<std::sync::Arc<crate::planner::refine::GpuObjective>>> {
        if self.refine == 0 || self.refine_cpu {
            return Ok(None);
        }
        match GpuContext::new(adapter) {
            Ok(ctx) => {
                let g = crate::planner::refine::GpuObjective::new(ctx)?;
                tracing::info!(adapter = %g.adapter_label(), "refinement on the GPU");
                Ok(Some(std::sync::Arc::new(g)))
            }
            Err(Error::NoAdapter) if adapter.is_none() => {
                tracing::warn!("no GPU adapter: refinement runs on the CPU twin (--refine-cpu)");
                Ok(None)
            }
            Err(e) => Err(e),
        }
    }

    /// The single-agent planner `name` with these settings (not the diffusion planner, which
    /// plans teams: see [`team_planner`]).
    pub fn planner(&self, name: PlannerName) -> Result<Box<dyn crate::planner::Planner>> {
        use crate::planner::{Greedy, Lawnmower, Tigris, TigrisParams};
        Ok(match name {
            PlannerName::Diffusion => {
                return Err(Error::invalid("--planner", "diffusion plans whole teams; it has no single-agent form"))
            }
            PlannerName::Lawnmower => Box::new(Lawnmower { bbox: self.bbox, spacing: self.spacing }),
            PlannerName::Greedy => Box::new(Greedy::default()),
            PlannerName::Tigris => Box::new(Tigris {
                params: TigrisParams {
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
            }),
        })
    }
}

#[derive(Args, Debug, Clone)]
pub struct PlanArgs {
    #[arg(long, value_enum)]
    pub planner: PlannerName,
    #[arg(long)]
    pub belief: PathBuf,
    /// Start pose `x,y,theta` (grid frame, radians); give one per agent. Without: seeded
    /// random starts in the upper-left quarter.
    #[arg(long, value_parser = parse_pose)]
    pub start: Vec<crate::trajectory::Pose>,
    /// Path-length budget of one planning round, px (TIGRIS plans --replans rounds).
    #[arg(long, default_value_t = 500.0)]
    pub budget: f64,
    #[command(flatten)]
    pub opts: PlannerOpts,
    #[command(flatten)]
    pub diffusion: DiffusionArgs,
    /// Team size.
    #[arg(long, default_value_t = 1)]
    pub k: usize,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    #[command(flatten)]
    pub sensor: SensorArgs,
    #[arg(long)]
    pub out: PathBuf,
    #[arg(long)]
    pub json: bool,
}

fn parse_pose(s: &str) -> std::result::Result<crate::trajectory::Pose, String> {
    let v: Vec<f64> = s
        .split(',')
        .map(|t| t.trim().parse::<f64>().map_err(|_| format!("{t:?} is not a number")))
        .collect::<std::result::Result<_, _>>()?;
    match v[..] {
        [x, y, th] if v.iter().all(|c| c.is_finite()) => Ok(crate::trajectory::Pose::new(x, y, th)),
        _ => Err(format!("{s:?} is not x,y,theta")),
    }
}

#[derive(serde::Serialize)]
struct PlanReport {
    planner: PlannerName,
    k: usize,
    seed: u64,
    budget_per_round: f64,
    total_length: f64,
    lengths: Vec<f64>,
    planning_seconds: f64,
    out: String,
}

pub fn plan(adapter: Option<&str>, a: &PlanArgs) -> Result<()> {
    let sensor = a.sensor.sensor()?;
    let belief = BeliefMap::load(&a.belief)?;
    if a.k == 0 {
        return Err(Error::invalid("--k", "must be at least 1"));
    }
    a.opts.validate()?;
    let starts = if a.start.is_empty() {
        crate::planner::random_starts(belief.height, belief.width, a.k, a.seed)
    } else if a.start.len() == a.k {
        a.start.clone()
    } else {
        return Err(Error::invalid("--start", format!("{} start poses for --k {}", a.start.len(), a.k)));
    };
    let refine_gpu = a.opts.refine_objective(adapter)?;
    let planner = team_planner(a.planner, &a.opts, &a.diffusion, a.budget, sensor, None, adapter, refine_gpu)?;
    let t0 = std::time::Instant::now();
    let trajs = planner.plan(&belief, &starts, a.seed)?;
    let secs = t0.elapsed().as_secs_f64();
    trajs.write_csv(&a.out)?;
    let lengths: Vec<f64> = trajs.trajectories.iter().map(|t| t.path_length()).collect();
    let report = PlanReport {
        planner: a.planner,
        k: a.k,
        seed: a.seed,
        budget_per_round: a.budget,
        total_length: lengths.iter().sum(),
        lengths,
        planning_seconds: secs,
        out: a.out.display().to_string(),
    };
    if a.json {
        print_json(&report)
    } else {
        println!(
            "{} trajectories, total length {:.1} px ({}), planned in {:.2} s -> {}",
            a.k,
            report.total_length,
            report.lengths.iter().map(|l| format!("{l:.1}")).collect::<Vec<_>>().join(", "),
            secs,
            a.out.display()
        );
        Ok(())
    }
}

fn parse_xy(s: &str) -> std::result::Result<[f64; 2], String> {
    let v: Vec<f64> = s
        .split(',')
        .map(|t| t.trim().parse::<f64>().map_err(|_| format!("{t:?} is not a number")))
        .collect::<std::result::Result<_, _>>()?;
    match v[..] {
        [x, y] if x.is_finite() && y.is_finite() => Ok([x, y]),
        _ => Err(format!("{s:?} is not x,y")),
    }
}

#[derive(Args, Debug, Clone)]
pub struct SimulateArgs {
    /// Planned trajectories (CSV traj,t,x,y,theta in the grid frame).
    #[arg(long)]
    pub trajectories: PathBuf,
    /// Metres per pixel of the grid.
    #[arg(long)]
    pub metres_per_px: f64,
    /// World position (east, north) of grid cell (0, 0), metres.
    #[arg(long, value_parser = parse_xy, default_value = "0,0")]
    pub origin: [f64; 2],
    /// Flight altitude, m.
    #[arg(long, default_value_t = 30.0)]
    pub altitude: f64,
    /// Cruise speed and acceleration of the reference, m/s and m/s^2.
    #[arg(long, default_value_t = 5.0)]
    pub speed: f64,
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
    /// Time limit, s (default: the longest reference plus 5 s).
    #[arg(long)]
    pub max_time: Option<f64>,
    #[arg(long)]
    pub out: PathBuf,
    #[arg(long)]
    pub json: bool,
}

pub fn simulate(adapter: Option<&str>, a: &SimulateArgs) -> Result<()> {
    use crate::sim::gpu::{unpack, GpuSim, STATE_LEN};
    use crate::sim::path::{lift, Lift, PathRef};
    let pos = |flag: &str, v: f64| -> Result<()> {
        if v.is_finite() && v > 0.0 {
            Ok(())
        } else {
            Err(Error::invalid(flag, format!("{v} is not a positive number")))
        }
    };
    pos("--metres-per-px", a.metres_per_px)?;
    pos("--altitude", a.altitude)?;
    pos("--speed", a.speed)?;
    pos("--accel", a.accel)?;
    pos("--dt", a.dt)?;
    pos("--log-hz", a.log_hz)?;
    if let Some(t) = a.max_time {
        pos("--max-time", t)?;
    }
    let af = match &a.airframe {
        Some(p) => crate::sim::Airframe::load(p)?,
        None => crate::sim::Airframe::default(),
    };
    let set = crate::trajectory::TrajectorySet::read_csv(&a.trajectories)?;
    let l = Lift { metres_per_px: a.metres_per_px, origin: a.origin, altitude: a.altitude };
    let paths: Vec<PathRef> = set.trajectories.iter().map(|t| PathRef::new(lift(t, &l), a.speed, a.accel)).collect();
    let sub = ((1.0 / (a.log_hz * a.dt)).round() as usize).max(1);
    let longest = paths.iter().map(|p| p.profile.duration()).fold(0.0, f64::max);
    let limit = a.max_time.unwrap_or(longest + 5.0);
    let frames = ((limit / (sub as f64 * a.dt)).ceil() as usize).max(1);
    let ctx = GpuContext::new(adapter)?;
    let t0 = std::time::Instant::now();
    let sim = GpuSim::with_paths(&ctx, &af, &paths, a.dt, sub)?;
    let log = sim.run(&ctx, frames, true)?;
    let wall_s = t0.elapsed().as_secs_f64();
    let mut csv = String::from("traj,time,x,y,z,vx,vy,vz,roll,pitch,yaw,f1,f2,f3,f4\n");
    let mut summary = Vec::new();
    for (d, (t, p)) in set.trajectories.iter().zip(&paths).enumerate() {
        let (mut len, mut worst, mut prev) = (0.0, 0.0f64, None::<[f64; 3]>);
        for (f, frame) in log.iter().enumerate() {
            let (s, cmd) = unpack(&frame[d * STATE_LEN..(d + 1) * STATE_LEN]);
            let time = (f + 1) as f64 * sub as f64 * a.dt;
            csv.push_str(&format!(
                "{},{:.3},{:.4},{:.4},{:.4},{:.4},{:.4},{:.4},{:.5},{:.5},{:.5},{:.4},{:.4},{:.4},{:.4}\n",
                t.id,
                time,
                s.p[0],
                s.p[1],
                s.p[2],
                s.v[0],
                s.v[1],
                s.v[2],
                s.euler[0],
                s.euler[1],
                s.euler[2],
                cmd[0],
                cmd[1],
                cmd[2],
                cmd[3]
            ));
            if let Some(q) = prev {
                len += ((s.p[0] - q[0]).powi(2) + (s.p[1] - q[1]).powi(2) + (s.p[2] - q[2]).powi(2)).sqrt();
            }
            prev = Some(s.p);
            let sp = p.setpoint_at(time);
            worst = worst
                .max(((s.p[0] - sp.p[0]).powi(2) + (s.p[1] - sp.p[1]).powi(2) + (s.p[2] - sp.p[2]).powi(2)).sqrt());
        }
        summary.push(serde_json::json!({
            "traj": t.id,
            "flight_time_s": p.profile.duration().min(limit),
            "path_length_flown_m": len,
            "path_length_planned_m": p.profile.len,
            "max_tracking_error_m": worst,
            "completed": p.profile.duration() <= limit,
        }));
    }
    crate::io::atomic_write(&a.out, |w| w.write_all(csv.as_bytes()))?;
    let report = serde_json::json!({
        "drones": paths.len(),
        "dt": a.dt,
        "log_hz": a.log_hz,
        "simulated_s": frames as f64 * sub as f64 * a.dt,
        "wall_s": wall_s,
        "metres_per_px": a.metres_per_px,
        "origin": a.origin,
        "altitude": a.altitude,
        "speed": a.speed,
        "per_drone": summary,
        "out": a.out.display().to_string(),
    });
    if a.json {
        println!("{}", serde_json::to_string_pretty(&report).map_err(|e| Error::invalid("json", e.to_string()))?);
    } else {
        println!(
            "{} drones flown for {:.1} s in {wall_s:.2} s -> {}",
            paths.len(),
            frames as f64 * sub as f64 * a.dt,
            a.out.display()
        );
    }
    Ok(())
}

#[derive(Args, Debug, Clone)]
pub struct BeliefArgs {
    /// RGB image (PNG or JPEG).
    #[arg(long)]
    pub image: PathBuf,
    /// What to look for, e.g. "burning building".
    #[arg(long)]
    pub query: String,
    /// CLIP checkpoint directory (config.json, model.safetensors, tokenizer.json).
    #[arg(long)]
    pub clip: Option<PathBuf>,
    /// Window side and stride in image pixels.
    #[arg(long, default_value_t = 224)]
    pub window: usize,
    #[arg(long, default_value_t = 112)]
    pub stride: usize,
    /// Gaussian smoothing in cells (0 = none).
    #[arg(long, default_value_t = 1.0)]
    pub sigma: f64,
    /// Cell removal: none, fixed:K, percentile:P or otsu (removed cells are NaN).
    #[arg(long, default_value = "none")]
    pub threshold: crate::belief::openvocab::Threshold,
    /// Side of the belief map in cells.
    #[arg(long, default_value_t = 256)]
    pub size: usize,
    /// Level of the binary mask (mask.png: belief >= tau).
    #[arg(long, default_value_t = 0.5)]
    pub tau: f64,
    /// Overlay blending (overlay.png).
    #[arg(long, default_value_t = 0.5)]
    pub rho: f64,
    /// Prompt template with {} for the query (repeat to average several).
    #[arg(long)]
    pub template: Vec<String>,
    /// Negative query (repeat); scores become the query's softmax probability against them.
    #[arg(long)]
    pub negative: Vec<String>,
    /// Windows per GPU batch, at most (the windows run in batches of equal size).
    #[arg(long, default_value_t = 16)]
    pub batch: usize,
    #[arg(long)]
    pub out: PathBuf,
    #[arg(long)]
    pub json: bool,
}

fn load_clip(dir: &Option<PathBuf>) -> Result<(crate::model::clip::ClipWeights, crate::model::clip::ClipTokenizer)> {
    use crate::model::clip::{ClipTokenizer, ClipWeights, CHECKPOINT_HELP};
    let Some(dir) = dir else {
        return Err(Error::invalid(
            "--clip",
            format!("no CLIP checkpoint given (the project ships none yet); {CHECKPOINT_HELP}"),
        ));
    };
    let w = ClipWeights::load(dir)?;
    let tok = ClipTokenizer::load(&dir.join("tokenizer.json"), w.config.text_config.max_position_embeddings)?;
    Ok((w, tok))
}

fn read_rgb(path: &std::path::Path) -> Result<image::RgbImage> {
    Ok(image::ImageReader::open(path)
        .map_err(|e| Error::io(path, e))?
        .with_guessed_format()
        .map_err(|e| Error::io(path, e))?
        .decode()
        .map_err(|e| Error::format(path, format!("cannot decode image: {e}")))?
        .to_rgb8())
}

pub fn belief_cmd(adapter: Option<&str>, a: &BeliefArgs) -> Result<()> {
    use crate::belief::openvocab::{generate, BeliefParams};
    if !(0.0..=1.0).contains(&a.tau) || !(0.0..=1.0).contains(&a.rho) {
        return Err(Error::invalid("--tau/--rho", "must be in [0, 1]"));
    }
    if a.query.trim().is_empty() {
        return Err(Error::invalid("--query", "empty query"));
    }
    let (w, tok) = load_clip(&a.clip)?;
    let img = read_rgb(&a.image)?;
    let (iw, ih) = (img.width() as usize, img.height() as usize);
    let rgb: Vec<f32> = img.as_raw().iter().map(|&v| v as f32).collect();
    let templates = if a.template.is_empty() { BeliefParams::default().templates } else { a.template.clone() };
    let p = BeliefParams {
        window: a.window,
        stride: a.stride,
        sigma: a.sigma,
        threshold: a.threshold,
        size: a.size,
        templates,
        negatives: a.negative.clone(),
        batch: a.batch,
    };
    let ctx = GpuContext::new(adapter)?;
    let clip = crate::model::clip::gpu::GpuClip::new(&ctx, w)?;
    let t0 = std::time::Instant::now();
    let (belief, _scores, timings) = generate(&ctx, &clip, &tok, &rgb, ih, iw, &a.query, &p)?;
    let total_s = t0.elapsed().as_secs_f64();
    std::fs::create_dir_all(&a.out).map_err(|e| Error::io(&a.out, e))?;
    belief.save_npy(&a.out.join("belief.npy"))?;
    let n = belief.height;
    let gray = image::GrayImage::from_fn(n as u32, n as u32, |x, y| {
        let v = belief.data[y as usize * n + x as usize];
        image::Luma([if v.is_nan() { 0 } else { (v.clamp(0.0, 1.0) * 255.0).round() as u8 }])
    });
    crate::io::image::save_png(&image::DynamicImage::ImageLuma8(gray), &a.out.join("belief.png"))?;
    let mask = image::GrayImage::from_fn(n as u32, n as u32, |x, y| {
        let v = belief.data[y as usize * n + x as usize];
        image::Luma([if v as f64 >= a.tau { 255 } else { 0 }])
    });
    crate::io::image::save_png(&image::DynamicImage::ImageLuma8(mask), &a.out.join("mask.png"))?;
    let ov = crate::render::overlay_image(&img, &belief.data, n, n, a.rho);
    crate::io::image::save_png(&image::DynamicImage::ImageRgb8(ov), &a.out.join("overlay.png"))?;
    let report = serde_json::json!({
        "image": a.image.display().to_string(),
        "image_size": [iw, ih],
        "query": a.query,
        "clip": a.clip.as_ref().map(|c| c.display().to_string()),
        "params": p,
        "tau": a.tau,
        "rho": a.rho,
        "removed_cells": belief.data.iter().filter(|v| v.is_nan()).count(),
        "timings": timings,
        "total_s": total_s,
        "adapter": ctx.adapter_label(),
    });
    let text = serde_json::to_string_pretty(&report).map_err(|e| Error::invalid("json", e.to_string()))?;
    crate::io::atomic_write(&a.out.join("belief.json"), |w| w.write_all(text.as_bytes()))?;
    if a.json {
        println!("{text}");
    } else {
        println!(
            "{n} x {n} belief of {:?} from {} windows in {total_s:.2} s -> {}",
            a.query,
            timings.windows,
            a.out.display()
        );
    }
    Ok(())
}

#[derive(Args, Debug, Clone)]
pub struct ClipEmbedArgs {
    #[arg(long)]
    pub clip: Option<PathBuf>,
    /// Image to embed (repeat); the centred square is resized to the model's input.
    #[arg(long)]
    pub image: Vec<PathBuf>,
    /// Text to embed (repeat).
    #[arg(long)]
    pub text: Vec<String>,
    #[arg(long)]
    pub json: bool,
}

pub fn clip_embed(adapter: Option<&str>, a: &ClipEmbedArgs) -> Result<()> {
    if a.image.is_empty() && a.text.is_empty() {
        return Err(Error::invalid("--image/--text", "nothing to embed"));
    }
    let (w, tok) = load_clip(&a.clip)?;
    let ctx = GpuContext::new(adapter)?;
    let clip = crate::model::clip::gpu::GpuClip::new(&ctx, w)?;
    let mut images = Vec::new();
    for p in &a.image {
        let img = read_rgb(p)?;
        let (iw, ih) = (img.width() as usize, img.height() as usize);
        let side = iw.min(ih);
        let rgb: Vec<f32> = img.as_raw().iter().map(|&v| v as f32).collect();
        let buf = crate::kernels::nn::upload(&ctx, "image", &rgb);
        let origin = [((iw - side) / 2) as f32, ((ih - side) / 2) as f32];
        let obuf = crate::kernels::nn::upload(&ctx, "origin", &origin);
        let tower = clip.vision(&ctx, 1)?;
        let crops = clip.crops(&ctx, &buf, ih, iw, side, &obuf, &tower);
        let mut e = clip.embed_crops(&ctx, &crops, &tower)?;
        let n = e.iter().map(|v| v * v).sum::<f32>().sqrt().max(1e-12);
        e.iter_mut().for_each(|v| *v /= n);
        images.push(e);
    }
    let texts = if a.text.is_empty() {
        Vec::new()
    } else {
        crate::belief::openvocab::text_embeddings(&ctx, &clip, &tok, &a.text, &[])?
    };
    let sims: Vec<Vec<f64>> = images
        .iter()
        .map(|i| texts.iter().map(|t| i.iter().zip(t).map(|(a, b)| (*a as f64) * (*b as f64)).sum()).collect())
        .collect();
    let report = serde_json::json!({
        "images": a.image.iter().zip(&images).map(|(p, e)| serde_json::json!({"file": p.display().to_string(), "embedding": e})).collect::<Vec<_>>(),
        "texts": a.text.iter().zip(&texts).map(|(t, e)| serde_json::json!({"text": t, "embedding": e})).collect::<Vec<_>>(),
        "cosine": sims,
    });
    if a.json {
        let s = serde_json::to_string_pretty(&report).map_err(|e| Error::invalid("json", e.to_string()))?;
        println!("{s}");
    } else {
        for (p, row) in a.image.iter().zip(&sims) {
            for (t, s) in a.text.iter().zip(row) {
                println!("{:.4}  {}  {:?}", s, p.display(), t);
            }
        }
        if sims.is_empty() || texts.is_empty() {
            println!("{} image and {} text embeddings (use --json to print them)", images.len(), texts.len());
        }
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

pub fn denoise(adapter: Option<&str>, a: &DenoiseArgs) -> Result<()> {
    use crate::kernels::nn::NnKernels;
    use crate::model::unet::GpuUnet;
    let weights = crate::model::unet::Weights::load(&a.weights)?;
    let belief = BeliefMap::load(&a.belief)?;
    let (shape, sample) = crate::io::npy::read_npy(&a.sample, "sample")?;
    let c = weights.config.transition_dim;
    let file = a.sample.display().to_string();
    if shape.len() != 3 || shape[2] != c || shape[0] == 0 || shape[1] == 0 {
        return Err(Error::format(&a.sample, format!("sample must have shape (B, T, {c}), found {shape:?}")));
    }
    if let Some(i) = sample.iter().position(|v| !v.is_finite()) {
        return Err(Error::format(&a.sample, format!("non-finite value at flat index {i}")));
    }
    let div = 1usize << weights.config.n_down();
    if shape[1] % div != 0 {
        return Err(Error::format(&a.sample, format!("T = {} is not a multiple of {div}", shape[1])));
    }
    if a.step >= weights.config.n_timesteps {
        return Err(Error::invalid(
            "--step",
            format!("{} is beyond the {} training steps", a.step, weights.config.n_timesteps),
        ));
    }
    let ctx = GpuContext::new(adapter)?;
    let kernels = NnKernels::new(&ctx)?;
    let net = GpuUnet::new(&ctx, &kernels, &weights, shape[0], shape[1], belief.height, belief.width)
        .map_err(|e| Error::format(&file, e.to_string()))?;
    net.set_belief(&ctx, &kernels, &belief.weights())?;
    let eps = net.denoise(&ctx, &kernels, &sample, a.step)?;
    let dims: Vec<u64> = shape.iter().map(|&d| d as u64).collect();
    crate::io::npy::write_npy_f32(&a.out, &dims, &eps)?;
    eprintln!("predicted noise {:?} -> {}", shape, a.out.display());
    Ok(())
}

#[derive(Args, Debug, Clone)]
pub struct BenchmarkArgs {
    /// A dataset folder made by `diffippo-gpu dataset` (all its manifest*.jsonl are read).
    #[arg(long)]
    pub dataset: PathBuf,
    #[arg(long, value_enum, value_delimiter = ',', default_values_t = vec![PlannerName::Tigris, PlannerName::Greedy, PlannerName::Lawnmower])]
    pub planners: Vec<PlannerName>,
    /// Team sizes.
    #[arg(long, value_delimiter = ',', default_values_t = vec![1])]
    pub k: Vec<usize>,
    /// Use the first N maps only.
    #[arg(long)]
    pub limit: Option<usize>,
    /// Path-length budget of one planning round, px.
    #[arg(long, default_value_t = 500.0)]
    pub budget: f64,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    #[command(flatten)]
    pub opts: PlannerOpts,
    #[command(flatten)]
    pub diffusion: DiffusionArgs,
    #[command(flatten)]
    pub sensor: SensorArgs,
    /// Score with the f64 CPU twin instead of the GPU.
    #[arg(long)]
    pub cpu: bool,
    /// Report folder: per_map.csv, report.md, PNG plots.
    #[arg(long)]
    pub out: PathBuf,
}

pub fn benchmark(adapter: Option<&str>, a: &BenchmarkArgs) -> Result<()> {
    use crate::eval::benchmark::{read_manifests, run, write_outputs, BenchmarkSpec};
    let sensor = a.sensor.sensor()?;
    a.opts.validate()?;
    if a.k.contains(&0) || a.k.is_empty() {
        return Err(Error::invalid("--k", "team sizes must be at least 1"));
    }
    let mut maps = read_manifests(&a.dataset)?;
    if let Some(n) = a.limit {
        maps.truncate(n);
    }
    if maps.is_empty() {
        return Err(Error::invalid("--limit", "no maps to run"));
    }
    let refine_gpu = if a.cpu { None } else { a.opts.refine_objective(adapter)? };
    let spec = BenchmarkSpec {
        maps,
        planners: a
            .planners
            .iter()
            .map(|&p| {
                team_planner(
                    p,
                    &a.opts,
                    &a.diffusion,
                    a.budget,
                    sensor,
                    Some(a.opts.spacing),
                    adapter,
                    refine_gpu.clone(),
                )
            })
            .collect::<Result<_>>()?,
        ks: a.k.clone(),
        sensor,
        seed: a.seed,
    };
    let gpu = if a.cpu {
        None
    } else {
        let ctx = GpuContext::new(adapter)?;
        let kernels = VisibilityKernels::new(&ctx)?;
        Some(std::sync::Mutex::new((ctx, kernels)))
    };
    let score = |b: &BeliefMap, t: &TrajectorySet| -> Result<VisSums> {
        match &gpu {
            // one plan at a time on the device; planning itself runs on all cores
            Some(g) => {
                let g = g.lock().map_err(|_| Error::Gpu("GPU lock poisoned".into()))?;
                run_visibility(&g.0, &g.1, b, t, sensor, VisRequest::default())?
                    .sums
                    .ok_or_else(|| Error::Gpu("no sums".into()))
            }
            None => visibility(None, true, b, t, sensor, false).map(|r| r.0),
        }
    };
    let bar = crate::progress::bar(spec.maps.len() as u64, "maps");
    let t0 = std::time::Instant::now();
    let rows = run(&spec, &score, &|| bar.inc(1))?;
    bar.finish_and_clear();
    let scorer = match &gpu {
        Some(g) => g.lock().map(|g| g.0.adapter_label()).unwrap_or_default(),
        None => "CPU twin (f64)".into(),
    };
    let line = format!(
        "{} maps from {}, planners {:?}, K {:?}, budget {} px per round, spacing {} px, seed {}, sensor r_max {} fov {} deg; \
         scored on {scorer}; {} CPU threads; wall time {:.1} s.",
        spec.maps.len(),
        a.dataset.display(),
        a.planners,
        a.k,
        a.budget,
        a.opts.spacing,
        a.seed,
        sensor.r_max,
        sensor.fov_deg,
        rayon::current_num_threads(),
        t0.elapsed().as_secs_f64()
    );
    write_outputs(&rows, &line, &a.out)?;
    print!("{}", crate::eval::benchmark::report(&rows, &line));
    Ok(())
}
