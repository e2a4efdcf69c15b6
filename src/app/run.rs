//! The search-and-rescue mission end to end (`run`): a belief map of the query over the
//! scene's image, for every team size and Monte Carlo run a team planned from one home point,
//! every drone of every run flown in one batch by the GPU quadrotor simulation, detection along
//! the flown states; a team that finishes its plans without a detection replans from where
//! its drones are, on the belief left after what they saw (receding horizon), until it finds
//! the target or its batteries run out. Outputs (summary.json, paths, QGroundControl plans,
//! GeoJSON, renders) are written into a temporary directory renamed into place at the end.

use std::path::{Path, PathBuf};

use image::RgbImage;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::app::plan::{team_planner, Classical, Diffusion, PlannerName};
use crate::belief::openvocab::{generate, BeliefParams};
use crate::error::{Error, Result};
use crate::eval::detect::{Camera, Detection, Sample};
use crate::eval::Metrics;
use crate::geo::{Frame, ImageGeoref};
use crate::gpu::LazyEngine;
use crate::io::flight_log;
use crate::map::BeliefMap;
use crate::planner::{cut_at, TeamPlanner};
use crate::sensor::Sensor;
use crate::sim::gpu::{unpack, GpuSim, STATE_LEN};
use crate::sim::path::{lift, Lift, PathRef};
use crate::sim::{Airframe, Wind};
use crate::trajectory::{path_length, Pose, Trajectory, TrajectorySet};
use crate::units::GridScale;

/// Where a procedural world sits on the Earth when `--origin-latlon` is not given (the towns
/// are made up; a real place keeps every mission tool's map view meaningful).
pub const DEFAULT_ORIGIN_LATLON: [f64; 2] = [47.3769, 8.5417];

/// What is searched: the image, its place, and the targets (ENU metres).
pub struct Scene {
    pub label: String,
    pub image: RgbImage,
    pub georef: ImageGeoref,
    pub targets: Vec<[f64; 2]>,
    pub target_source: String,
}

#[derive(Deserialize)]
struct WorldFiles {
    image: String,
}

#[derive(Deserialize)]
struct WorldFire {
    building: u32,
    source: [f64; 2],
}

/// The part of world.json a mission reads.
#[derive(Deserialize)]
struct WorldJson {
    width: usize,
    height: usize,
    metres_per_px: f64,
    origin: [f64; 2],
    files: WorldFiles,
    fires: Vec<WorldFire>,
}

impl Scene {
    /// A procedural world (`world` output): its image, scale and fires (the targets); its
    /// local frame at `origin` (latitude, longitude of world.json's (0, 0)).
    pub fn from_world(dir: &Path, origin: Option<[f64; 2]>) -> Result<Self> {
        let path = dir.join("world.json");
        let text = std::fs::read_to_string(&path).map_err(|e| Error::io(&path, e))?;
        let w: WorldJson =
            serde_json::from_str(&text).map_err(|e| Error::format(&path, format!("not a world.json: {e}")))?;
        let image = crate::io::image::read_rgb(&dir.join(&w.files.image))?;
        if (image.width() as usize, image.height() as usize) != (w.width, w.height) {
            return Err(Error::format(
                &path,
                format!(
                    "says {} x {} px but {} is {} x {}",
                    w.width,
                    w.height,
                    w.files.image,
                    image.width(),
                    image.height()
                ),
            ));
        }
        let [lat, lon] = origin.unwrap_or_else(|| {
            tracing::info!(
                lat = DEFAULT_ORIGIN_LATLON[0],
                lon = DEFAULT_ORIGIN_LATLON[1],
                "world placed at the default origin (--origin-latlon)"
            );
            DEFAULT_ORIGIN_LATLON
        });
        let georef = ImageGeoref { pixels: GridScale::new(w.metres_per_px, w.origin)?, frame: Frame::at(lat, lon)? };
        let names: Vec<String> = w.fires.iter().map(|f| format!("building {}", f.building)).collect();
        Ok(Scene {
            label: dir.display().to_string(),
            image,
            georef,
            targets: w.fires.iter().map(|f| f.source).collect(),
            target_source: if names.is_empty() {
                format!("{}: this world has no burning building to find: make one with `world --fires 1`, or give --target east,north", path.display())
            } else {
                format!("world.json fire ({})", names.join(", "))
            },
        })
    }

    /// An image georeferenced by its GeoTIFF tags or world file (in `crs`), or placed by
    /// `origin` with `metres_per_px` when it has neither; no targets (an image has no ground
    /// truth: the caller gives them).
    pub fn from_image(
        path: &Path,
        crs: Option<crate::geo::Crs>,
        origin: Option<[f64; 2]>,
        metres_per_px: Option<f64>,
    ) -> Result<Self> {
        let image = crate::io::image::read_rgb(path)?;
        let (w, h) = (image.width() as usize, image.height() as usize);
        let georef = match crate::geo::georef_of_image(path, w, h, crs, origin)? {
            Some((g, src)) => {
                tracing::info!(georeference = %src.display(), metres_per_px = g.pixels.metres_per_px, "image georeferenced");
                g
            }
            None => match (origin, metres_per_px) {
                (Some(o), Some(m)) => ImageGeoref::plain(m, h, o)?,
                (None, _) => {
                    return Err(Error::invalid(
                        "origin_latlon",
                        format!("{} has no georeference (no GeoTIFF tags, no world file beside it): give --origin-latlon LAT,LON of its lower-left corner and --metres-per-px", path.display()),
                    ))
                }
                (Some(_), None) => {
                    return Err(Error::invalid("metres_per_px", format!("{} has no georeference: give its --metres-per-px", path.display())))
                }
            },
        };
        Ok(Scene {
            label: path.display().to_string(),
            image,
            georef,
            targets: Vec::new(),
            target_source: "an image has no ground truth: give --target east,north (metres of its frame) or --target-latlon LAT,LON".into(),
        })
    }

    /// ENU extent of the image: [west, south, east, north].
    pub fn extent(&self) -> [f64; 4] {
        let p = &self.georef.pixels;
        let m = p.metres_per_px;
        let (w, h) = (self.image.width() as f64, self.image.height() as f64);
        let (left, top) = (p.origin[0] - m / 2.0, p.origin[1] + m / 2.0);
        [left, top - h * m, left + w * m, top]
    }

    /// At least one target, every one inside the image (an empty list's error is in
    /// `target_source`).
    pub fn check_targets(&self) -> Result<()> {
        if self.targets.is_empty() {
            return Err(Error::invalid("target", self.target_source.clone()));
        }
        let [x0, y0, x1, y1] = self.extent();
        for t in &self.targets {
            if !(t[0] >= x0 && t[0] <= x1 && t[1] >= y0 && t[1] <= y1) {
                return Err(Error::invalid(
                    "target",
                    format!("({}, {}) is outside the image's extent [{x0}, {x1}] x [{y0}, {y1}] m", t[0], t[1]),
                ));
            }
        }
        Ok(())
    }
}

/// How the mission is flown and searched.
pub struct Settings {
    pub query: String,
    pub clip: Option<PathBuf>,
    pub belief: BeliefParams,
    pub teams: Vec<usize>,
    pub planner: PlannerName,
    pub classical: Classical,
    pub diffusion: Option<Diffusion>,
    /// Home of every drone, ENU metres (None: a seeded home per run).
    pub home: Option<[f64; 2]>,
    pub altitude: f64,
    pub speed: f64,
    pub accel: f64,
    pub dt: f64,
    pub log_hz: f64,
    pub camera: Camera,
    /// Range and angle sharpness of the planner's sensor.
    pub k_r: f64,
    pub k_theta: f64,
    /// Battery: flight time of each drone, s, a return home kept in reserve.
    pub flight_time_s: f64,
    /// Path of one planning round per drone, m (None: the paper's, 850 px a drone alone and
    /// 500 px in a team on its 256-cell map of 1 km).
    pub round_m: Option<f64>,
    pub max_rounds: usize,
    pub runs: usize,
    pub seed: u64,
    pub airframe: Airframe,
    /// Strongest mean wind of a run, m/s (each run draws its wind, gusts up to half of it).
    pub wind_m_s: f64,
    /// Waypoint spacing of the QGroundControl plans, m.
    pub waypoint_spacing_m: f64,
    /// Also write an animated GIF of run 0's flight per team size.
    pub gif: bool,
    /// Also render.svg of each team.
    pub svg: bool,
    /// Fly only the runs r with r mod N = I (`--shard I/N`): shards of one Monte Carlo on
    /// several machines, whose runs-I-of-N.csv concatenate into the whole.
    pub shard: Option<crate::dataset::Shard>,
    /// Directories moved into the output (under the given names) before it appears, e.g.
    /// the town generated for the mission.
    pub include: Vec<(PathBuf, String)>,
}

impl Settings {
    pub fn validate(&self) -> Result<()> {
        let pos = [
            ("altitude", self.altitude),
            ("speed", self.speed),
            ("accel", self.accel),
            ("dt", self.dt),
            ("log_hz", self.log_hz),
            ("range", self.camera.range_m),
            ("flight_time", self.flight_time_s),
            ("waypoint_spacing", self.waypoint_spacing_m),
            ("round_m", self.round_m.unwrap_or(1.0)),
            ("wind", self.wind_m_s + 1.0),
        ];
        for (flag, v) in pos {
            if !(v.is_finite() && v > 0.0) {
                return Err(Error::invalid(flag, format!("{v} is not a positive number")));
            }
        }
        if !(self.camera.fov_deg > 0.0 && self.camera.fov_deg <= 360.0) {
            return Err(Error::invalid("camera_fov", format!("{} is not in (0, 360]", self.camera.fov_deg)));
        }
        if !(self.camera.dwell_s.is_finite() && self.camera.dwell_s >= 0.0) {
            return Err(Error::invalid("dwell", format!("{} is not a non-negative time", self.camera.dwell_s)));
        }
        if self.teams.is_empty() || self.teams.iter().any(|&k| k == 0 || k > 64) {
            return Err(Error::invalid("drones", format!("{:?}: team sizes from 1 to 64", self.teams)));
        }
        if self.runs == 0 || self.runs > 10_000 {
            return Err(Error::invalid("runs", format!("{} is not in 1..=10000", self.runs)));
        }
        if self.max_rounds == 0 || self.max_rounds > 100 {
            return Err(Error::invalid("max_rounds", format!("{} is not in 1..=100", self.max_rounds)));
        }
        if self.dt > 0.01 {
            return Err(Error::invalid("dt", format!("{} s: the integrator is kept stable up to 0.01 s", self.dt)));
        }
        let stable = self.airframe.max_stable_dt();
        if self.dt > stable {
            return Err(Error::invalid(
                "dt",
                format!("{} s is past the {stable:.4} s this airframe's controller stays stable at", self.dt),
            ));
        }
        if self.log_hz * self.dt > 1.0 {
            return Err(Error::invalid(
                "log_hz",
                format!("{} Hz logs more often than the {} s step", self.log_hz, self.dt),
            ));
        }
        if self.wind_m_s > 15.0 {
            return Err(Error::invalid(
                "wind",
                format!("{} m/s: beyond 15 m/s a small quadrotor does not fly", self.wind_m_s),
            ));
        }
        if self.query.trim().is_empty() {
            return Err(Error::invalid("query", "empty query"));
        }
        self.airframe.validate()
    }
}

/// Mean, median and spread of some numbers.
#[derive(Debug, Clone, Serialize)]
pub struct Stats {
    pub mean: f64,
    pub median: f64,
    pub min: f64,
    pub max: f64,
}

impl Stats {
    pub fn of(v: &[f64]) -> Option<Self> {
        if v.is_empty() {
            return None;
        }
        let mut s = v.to_vec();
        s.sort_by(f64::total_cmp);
        let n = s.len();
        let median = if n % 2 == 1 { s[n / 2] } else { (s[n / 2 - 1] + s[n / 2]) / 2.0 };
        Some(Stats { mean: s.iter().sum::<f64>() / n as f64, median, min: s[0], max: s[n - 1] })
    }
}

#[derive(Debug, Clone, Serialize)]
pub struct Detections {
    #[serde(flatten)]
    pub stats: Option<Stats>,
    /// Per run, null where the target was not found.
    pub per_run: Vec<Option<f64>>,
}

/// One run of one team size.
#[derive(Debug, Clone, Serialize)]
pub struct RunResult {
    pub run: usize,
    /// Home, ENU m.
    pub home: [f64; 2],
    /// The run's wind: mean air velocity east, north (m/s) and gust amplitudes.
    pub wind: [f64; 2],
    pub gusts: [f64; 2],
    pub found: bool,
    pub first_detection_s: Option<f64>,
    /// Which drone (1-based) found it, and where it was.
    pub found_by: Option<usize>,
    pub detection: Option<Detection>,
    pub rounds: usize,
    /// Mission time flown until found or out of battery, s.
    pub flight_time_s: f64,
    /// Flown path per drone, m.
    pub path_length_m: Vec<f64>,
    /// The first round's plan on the initial belief: the paper's P_det (of the union) and
    /// redundancy.
    pub p_det: f64,
    pub redundancy: f64,
    /// Why the run ended.
    pub ended: &'static str,
}

#[derive(Debug, Clone, Serialize)]
pub struct TeamSummary {
    pub drones: usize,
    pub runs: usize,
    pub found: usize,
    pub first_detection_s: Detections,
    pub flight_time_s: Option<Stats>,
    /// Flown path of a drone, m.
    pub path_length_m: Option<Stats>,
    pub rounds: Option<Stats>,
    pub p_det: Option<Stats>,
    pub redundancy: Option<Stats>,
    pub per_run: Vec<RunResult>,
    /// Files of run 0, relative to the output directory.
    pub files: Vec<String>,
}

#[derive(Debug, Clone, Serialize)]
pub struct SensorReport {
    pub range_m: f64,
    pub fov_deg: f64,
    pub dwell_s: f64,
    pub r_max_px: f64,
    pub k_r: f64,
    pub k_theta: f64,
}

#[derive(Debug, Clone, Serialize)]
pub struct Summary {
    pub world: String,
    pub query: String,
    pub targets: Vec<[f64; 2]>,
    pub targets_latlon: Vec<[f64; 2]>,
    pub target_source: String,
    pub planner: PlannerName,
    pub frame: Frame,
    pub belief_size: usize,
    pub metres_per_cell: f64,
    pub altitude_m: f64,
    pub speed_m_s: f64,
    pub flight_time_limit_s: f64,
    pub round_m: Vec<(usize, f64)>,
    pub sensor: SensorReport,
    pub seed: u64,
    /// `I/N` when only a shard of the runs was flown.
    pub shard: Option<String>,
    pub teams: Vec<TeamSummary>,
    pub adapter: String,
    pub belief_s: f64,
    pub planning_s: f64,
    pub simulation_s: f64,
    pub wall_s: f64,
    pub out: String,
}

/// One team of one run, as the rounds go.
struct Job {
    team: usize,
    k: usize,
    run: usize,
    home: Pose,
    wind: Wind,
    /// The belief left, f32 as maps are (thousands of runs each hold one).
    belief: Vec<f32>,
    poses: Vec<Pose>,
    airborne: bool,
    time_s: f64,
    rounds: usize,
    planned: Vec<Vec<Pose>>,
    flown: Vec<Vec<Sample>>,
    length_m: Vec<f64>,
    found: Option<(Detection, usize)>,
    ended: Option<&'static str>,
    p_det: f64,
    redundancy: f64,
}

/// The grid the belief is made on, over the whole image.
fn belief_grid(scene: &Scene, size: usize) -> Result<GridScale> {
    let p = &scene.georef.pixels;
    let (w, h) = (scene.image.width() as f64, scene.image.height() as f64);
    let cell = w * p.metres_per_px / size as f64;
    if (h * p.metres_per_px / size as f64 - cell).abs() > 1e-6 * cell {
        return Err(Error::invalid("image", format!("a square belief map needs a square image, not {w} x {h} px")));
    }
    let (left, top) = (p.origin[0] - p.metres_per_px / 2.0, p.origin[1] + p.metres_per_px / 2.0);
    GridScale::new(cell, [left + cell / 2.0, top - cell / 2.0])
}

/// A seeded home inside the map's inner 80 %, heading towards its centre.
fn home_pose(grid: &GridScale, n: usize, given: Option<[f64; 2]>, seed: u64, run: usize) -> Result<Pose> {
    let c = (n as f64 - 1.0) / 2.0;
    let (x, y) = match given {
        Some([e, nn]) => {
            let p = grid.to_grid(e, nn, 0.0);
            if !(p.x >= 0.0 && p.y >= 0.0 && p.x <= n as f64 - 1.0 && p.y <= n as f64 - 1.0) {
                return Err(Error::invalid("home", format!("({e}, {nn}) m is outside the map")));
            }
            (p.x, p.y)
        }
        None => {
            let mut rng = ChaCha8Rng::seed_from_u64(crate::seeds::map_seed(seed ^ 0x484f_4d45, run));
            let m = 0.1 * n as f64;
            (rng.random_range(m..n as f64 - 1.0 - m), rng.random_range(m..n as f64 - 1.0 - m))
        }
    };
    let th = if (c - x).hypot(c - y) > 1e-9 { (c - y).atan2(c - x) } else { 0.0 };
    Ok(Pose::new(x, y, th))
}

/// The wind of run `run`: a mean from any direction at up to `max` m/s, gusts on each axis
/// up to half of it at 0.02-0.2 Hz, the same for every team size (the same weather).
fn run_wind(max: f64, seed: u64, run: usize) -> Wind {
    if max <= 0.0 {
        return Wind::default();
    }
    let mut rng = ChaCha8Rng::seed_from_u64(crate::seeds::map_seed(seed ^ 0x5749_4e44, run));
    let (speed, dir): (f64, f64) = (rng.random_range(0.0..max), rng.random_range(0.0..std::f64::consts::TAU));
    Wind {
        mean: [speed * dir.cos(), speed * dir.sin()],
        gust: [rng.random_range(0.0..max / 2.0), rng.random_range(0.0..max / 2.0)],
        freq_hz: [rng.random_range(0.02..0.2), rng.random_range(0.02..0.2)],
        phase: [rng.random_range(0.0..std::f64::consts::TAU), rng.random_range(0.0..std::f64::consts::TAU)],
    }
}

/// The paper's round length per drone on its 256-cell map, in cells of a `size` map.
fn paper_round_px(k: usize, size: usize) -> f64 {
    (if k == 1 { 850.0 } else { 500.0 }) * size as f64 / 256.0
}

/// Runs the mission and writes its outputs to `out` (all together, or nothing).
pub fn run(engine: &LazyEngine, scene: &Scene, s: &Settings, out: &Path, progress: bool) -> Result<Summary> {
    s.validate()?;
    scene.check_targets()?;
    let t_all = std::time::Instant::now();
    let tmp = crate::io::temporary_dir_for(out)?;
    let res = run_into(engine, scene, s, &tmp, progress, t_all);
    match res {
        Ok(mut summary) => {
            summary.out = out.display().to_string();
            summary.wall_s = t_all.elapsed().as_secs_f64();
            write_json(&tmp.join("summary.json"), &summary)?;
            for (dir, name) in &s.include {
                let dst = tmp.join(name);
                std::fs::rename(dir, &dst).map_err(|e| Error::io(&dst, e))?;
                crate::io::release(dir);
            }
            crate::io::commit_dir(&tmp, out)?;
            Ok(summary)
        }
        Err(e) => {
            crate::io::discard_dir(&tmp);
            Err(e)
        }
    }
}

fn write_json<T: Serialize>(path: &Path, v: &T) -> Result<()> {
    let text = serde_json::to_string_pretty(v).map_err(|e| Error::invalid("json", e.to_string()))?;
    crate::io::atomic_write(path, |w| w.write_all(text.as_bytes()))
}

fn run_into(
    engine: &LazyEngine,
    scene: &Scene,
    s: &Settings,
    dir: &Path,
    progress: bool,
    t_all: std::time::Instant,
) -> Result<Summary> {
    let eng = engine.get()?;
    let bar = if progress { crate::progress::bar(0, "stages") } else { indicatif::ProgressBar::hidden() };
    // 1. the belief map
    bar.set_message("belief map");
    let t0 = std::time::Instant::now();
    let (weights, tok) = crate::app::belief::load_clip(s.clip.as_deref())?;
    let clip = crate::model::clip::GpuClip::new(&eng, weights)?;
    let rgb: Vec<f32> = scene.image.as_raw().iter().map(|&v| v as f32).collect();
    let (h_img, w_img) = (scene.image.height() as usize, scene.image.width() as usize);
    let (belief, _, _) = generate(&eng.ctx, &clip, &tok, &rgb, h_img, w_img, &s.query, &s.belief)?;
    drop(clip);
    let belief_s = t0.elapsed().as_secs_f64();
    belief.save_npy(&dir.join("belief.npy"))?;
    belief.save_png(&dir.join("belief.png"))?;
    let n = belief.height;
    let grid = belief_grid(scene, n)?;
    let sensor = Sensor { r_max: grid.px(s.camera.range_m), fov_deg: s.camera.fov_deg, k_r: s.k_r, k_theta: s.k_theta };
    sensor.validate()?;
    // 2. jobs: every team size x run
    let mut jobs = Vec::new();
    for (ti, &k) in s.teams.iter().enumerate() {
        for run in (0..s.runs).filter(|r| s.shard.is_none_or(|sh| r % sh.count == sh.index)) {
            let home = home_pose(&grid, n, s.home, s.seed, run)?;
            jobs.push(Job {
                team: ti,
                k,
                run,
                home,
                wind: run_wind(s.wind_m_s, s.seed, run),
                belief: belief.weights(),
                poses: vec![home; k],
                airborne: false,
                time_s: 0.0,
                rounds: 0,
                planned: vec![Vec::new(); k],
                flown: vec![Vec::new(); k],
                length_m: vec![0.0; k],
                found: None,
                ended: None,
                p_det: 0.0,
                redundancy: 0.0,
            });
        }
    }
    if jobs.is_empty() {
        return Err(Error::invalid("shard", format!("no run of the {} falls in this shard", s.runs)));
    }
    // the files are those of the first run flown here (run 0 unsharded)
    let first_run = jobs[0].run;
    // one planner per team size, each with its round length
    let round_px: Vec<f64> = s
        .teams
        .iter()
        .map(|&k| s.round_m.map_or_else(|| s.classical.total_budget.unwrap_or(paper_round_px(k, n)), |m| grid.px(m)))
        .collect();
    let mut planners: Vec<Box<dyn TeamPlanner>> = Vec::new();
    let refine_gpu = crate::app::plan::refine_objective(&s.classical, false, engine)?;
    // the diffusion planner's guidance uses the sensor of this grid
    let diffusion = s.diffusion.as_ref().map(|d| Diffusion {
        weights: d.weights.clone(),
        sample: crate::planner::diffusion::SampleOpts { sensor, ..d.sample.clone() },
        candidates: d.candidates,
        samplers: d.samplers,
    });
    for &r in &round_px {
        let mut c = s.classical.clone();
        c.total_budget = Some(r);
        planners.push(team_planner(
            s.planner,
            &c,
            diffusion.as_ref(),
            r,
            sensor,
            Some(c.spacing),
            engine,
            refine_gpu.clone(),
        )?);
    }
    let lift_at = Lift { metres_per_px: grid.metres_per_px, origin: grid.origin, altitude: s.altitude };
    let (mut planning_s, mut simulation_s) = (0.0, 0.0);
    bar.set_length((jobs.len() * 2) as u64);
    for round in 0..s.max_rounds {
        let active: Vec<usize> = (0..jobs.len()).filter(|&j| jobs[j].ended.is_none()).collect();
        if active.is_empty() {
            break;
        }
        bar.set_message(format!("round {}: planning {} teams", round + 1, active.len()));
        let t_plan = std::time::Instant::now();
        // which teams fly another round, and how far (battery left as path, a margin kept
        // for climbing, landing and speeding up)
        let mut todo = Vec::new();
        for &j in &active {
            let job = &mut jobs[j];
            let left_px = grid.px((s.flight_time_s - job.time_s - RESERVE_S) * s.speed);
            let home_px = job.poses.iter().map(|p| (p.x - job.home.x).hypot(p.y - job.home.y)).fold(0.0, f64::max);
            if left_px - home_px < 2.0 * sensor.r_max {
                if round == 0 {
                    return Err(Error::invalid(
                        "flight_time",
                        format!(
                            "{} s of battery leave no time to search ({RESERVE_S} s are kept for take-off and landing)",
                            s.flight_time_s
                        ),
                    ));
                }
                job.ended = Some("battery");
                bar.inc(2);
                continue;
            }
            todo.push((j, round_px[job.team].min(left_px), left_px));
        }
        // the teams plan on their own beliefs, independently: in parallel, each from its seed
        use rayon::prelude::*;
        let planned: Vec<Result<(usize, Vec<Vec<Pose>>, Option<(f64, f64)>)>> = todo
            .par_iter()
            .map(|&(j, budget_px, left_px)| {
                let job = &jobs[j];
                let map = BeliefMap { height: n, width: n, data: job.belief.clone() };
                let seed = crate::seeds::map_seed(s.seed, job.run * 1000 + round * 64 + job.k);
                let set = planners[job.team].plan(&map, &job.poses, seed)?;
                // each path ends where the way home still fits the battery
                let paths: Vec<Vec<Pose>> = set
                    .trajectories
                    .iter()
                    .map(|t| cut_for_return(&cut_at(&t.poses, budget_px), left_px, job.home))
                    .collect();
                let scored = if round == 0 {
                    let set0 = TrajectorySet::new(
                        paths.iter().enumerate().map(|(i, p)| Trajectory { id: i as u32, poses: p.clone() }).collect(),
                    );
                    let sc = crate::app::score::score(None, &belief, &set0, sensor, false)?;
                    let m = Metrics::from_sums(&sc.sums, &set0, &sensor, n, n);
                    Some((m.union.p_det, m.union.redundancy))
                } else {
                    None
                };
                Ok((j, paths, scored))
            })
            .collect();
        let mut batch: Vec<(usize, Vec<Vec<Pose>>)> = Vec::with_capacity(planned.len());
        for r in planned {
            let (j, paths, scored) = r?;
            if let Some((p_det, red)) = scored {
                jobs[j].p_det = p_det;
                jobs[j].redundancy = red;
            }
            batch.push((j, paths));
        }
        planning_s += t_plan.elapsed().as_secs_f64();
        if batch.is_empty() {
            break;
        }
        // every drone of every team of this round in one simulation
        bar.set_message(format!(
            "round {}: flying {} drones",
            round + 1,
            batch.iter().map(|b| b.1.len()).sum::<usize>()
        ));
        let t_sim = std::time::Instant::now();
        let (mut refs, mut winds) = (Vec::new(), Vec::new());
        for (j, paths) in &batch {
            for p in paths {
                winds.push(jobs[*j].wind);
                let mut v = lift(&Trajectory { id: 0, poses: p.clone() }, &lift_at);
                if jobs[*j].airborne {
                    v.remove(0);
                }
                refs.push(PathRef::new(v, s.speed, s.accel));
            }
        }
        // the teams of this round: their drones' range in the batch and how many frames
        // their round lasts (the slowest drone's path plus 1 s)
        let sub = ((1.0 / (s.log_hz * s.dt)).round() as usize).max(1);
        let frame_dt = sub as f64 * s.dt;
        let mut teams_now = Vec::with_capacity(batch.len());
        let mut d0 = 0;
        for (j, paths) in &batch {
            let k = paths.len();
            let dur = (d0..d0 + k).map(|d| refs[d].profile.duration()).fold(0.0, f64::max) + 1.0;
            let keep = jobs[*j].run == first_run;
            teams_now.push(RoundTeam {
                job: *j,
                d0,
                k,
                frames: (dur / frame_dt).ceil() as usize,
                found: None,
                drones: (0..k).map(|_| DroneRound::new(scene.targets.len(), keep)).collect(),
            });
            d0 += k;
        }
        let frames = teams_now.iter().map(|t| t.frames).max().unwrap_or(0);
        let sim = GpuSim::with_paths_in(&eng, &s.airframe, &refs, &winds, s.dt, sub)?;
        // the log read back in chunks of at most sim::gpu::LOG_CHUNK_BYTES, each frame streamed into
        // the teams' detection, path length, seen poses and tracks
        let chunk = crate::sim::gpu::chunk_frames(refs.len());
        let mut done = 0;
        while done < frames && teams_now.iter().any(|t| t.found.is_none() && done < t.frames) {
            let m = chunk.min(frames - done);
            let log = sim.run(&eng.ctx, m, true)?;
            for (fi, fr) in log.iter().enumerate() {
                let f = done + fi;
                for t in teams_now.iter_mut().filter(|t| t.found.is_none() && f < t.frames) {
                    let t0 = jobs[t.job].time_s;
                    for i in 0..t.k {
                        let d = t.d0 + i;
                        let (st, _) = unpack(&fr[d * STATE_LEN..(d + 1) * STATE_LEN]);
                        if let Some(why) = crate::sim::divergence(&st, None) {
                            return Err(Error::invalid(
                                "simulation",
                                format!(
                                    "drone {} of run {} diverged ({why}): try a smaller --dt or another airframe",
                                    i + 1,
                                    jobs[t.job].run
                                ),
                            ));
                        }
                        let x = Sample { t: t0 + (f + 1) as f64 * frame_dt, p: st.p, yaw: st.euler[2] };
                        let dr = &mut t.drones[i];
                        dr.push(&x, &grid, s.classical.spacing);
                        if let Some(det) = s.camera.step(&mut dr.since, &x, &scene.targets) {
                            if t.found.is_none() {
                                t.found = Some((det, i));
                            }
                        }
                    }
                }
            }
            done += m;
        }
        drop(sim);
        simulation_s += t_sim.elapsed().as_secs_f64();
        // time, belief left, next starts
        for (t, (_, paths)) in teams_now.into_iter().zip(batch) {
            let job = &mut jobs[t.job];
            for (i, (path, dr)) in paths.iter().zip(t.drones).enumerate() {
                let mut pl = path.clone();
                if !job.planned[i].is_empty() {
                    pl.remove(0);
                }
                job.planned[i].extend(pl);
                // the belief left after what this drone saw, at the plans' pose spacing
                let mut left: Vec<f64> = job.belief.iter().map(|&v| v as f64).collect();
                crate::reference::visibility::observe(&mut left, n, n, &dr.seen, &sensor);
                job.belief = left.into_iter().map(|v| v as f32).collect();
                if let Some(last) = dr.last {
                    let p = grid.to_grid(last.p[0], last.p[1], last.yaw);
                    job.poses[i] = Pose::new(p.x.clamp(0.0, (n - 1) as f64), p.y.clamp(0.0, (n - 1) as f64), p.theta);
                }
                job.length_m[i] += dr.length_m;
                if let Some(track) = dr.track {
                    job.flown[i].extend(track);
                }
            }
            job.rounds += 1;
            job.airborne = true;
            match t.found {
                Some((det, i)) => {
                    job.time_s = det.time_s;
                    job.found = Some((det, i));
                    job.ended = Some("found");
                    bar.inc(2);
                }
                None => job.time_s += t.frames as f64 * frame_dt,
            }
        }
    }
    for j in jobs.iter_mut().filter(|j| j.ended.is_none()) {
        j.ended = Some("rounds");
        bar.inc(2);
    }
    bar.finish_and_clear();
    // 3. outputs
    let mut teams = Vec::new();
    for (ti, &k) in s.teams.iter().enumerate() {
        let runs: Vec<&Job> = jobs.iter().filter(|j| j.team == ti).collect();
        let per_run: Vec<RunResult> = runs.iter().map(|j| run_result(j, &grid)).collect();
        let det: Vec<Option<f64>> = per_run.iter().map(|r| r.first_detection_s).collect();
        let found: Vec<f64> = det.iter().flatten().copied().collect();
        let col = |f: &dyn Fn(&RunResult) -> f64| Stats::of(&per_run.iter().map(f).collect::<Vec<_>>());
        let lengths: Vec<f64> = per_run.iter().flat_map(|r| r.path_length_m.clone()).collect();
        let sub = format!("k{k}");
        let files = write_team_files(scene, &belief, &grid, s, runs[0], &dir.join(&sub))?
            .into_iter()
            .map(|f| format!("{sub}/{f}"))
            .collect();
        teams.push(TeamSummary {
            drones: k,
            runs: per_run.len(),
            found: found.len(),
            first_detection_s: Detections { stats: Stats::of(&found), per_run: det },
            flight_time_s: col(&|r| r.flight_time_s),
            path_length_m: Stats::of(&lengths),
            rounds: col(&|r| r.rounds as f64),
            p_det: col(&|r| r.p_det),
            redundancy: col(&|r| r.redundancy),
            per_run,
            files,
        });
    }
    let runs_csv = match s.shard {
        Some(sh) => format!("runs-{}-of-{}.csv", sh.index, sh.count),
        None => "runs.csv".to_string(),
    };
    write_runs_csv(&dir.join(runs_csv), &teams)?;
    let frame = scene.georef.frame;
    let targets_latlon = scene.targets.iter().map(|t| frame.to_latlon(t[0], t[1])).collect::<Result<_>>()?;
    Ok(Summary {
        world: scene.label.clone(),
        query: s.query.clone(),
        targets: scene.targets.clone(),
        targets_latlon,
        target_source: scene.target_source.clone(),
        planner: s.planner,
        frame,
        belief_size: n,
        metres_per_cell: grid.metres_per_px,
        altitude_m: s.altitude,
        speed_m_s: s.speed,
        flight_time_limit_s: s.flight_time_s,
        round_m: s.teams.iter().zip(&round_px).map(|(&k, &r)| (k, grid.metres(r))).collect(),
        sensor: SensorReport {
            range_m: s.camera.range_m,
            fov_deg: s.camera.fov_deg,
            dwell_s: s.camera.dwell_s,
            r_max_px: sensor.r_max,
            k_r: s.k_r,
            k_theta: s.k_theta,
        },
        seed: s.seed,
        shard: s.shard.map(|sh| format!("{}/{}", sh.index, sh.count)),
        teams,
        adapter: eng.adapter_label(),
        belief_s,
        planning_s,
        simulation_s,
        wall_s: t_all.elapsed().as_secs_f64(),
        out: String::new(),
    })
}

/// Seconds of every drone's battery kept beyond the path and the way home: the climb after
/// take-off, speeding up and slowing down, the landing.
pub const RESERVE_S: f64 = 30.0;

/// The longest prefix of `poses` after which the straight way back to `home` still fits in
/// `left` (path length so far plus the distance home), at least the first pose.
pub fn cut_for_return(poses: &[Pose], left: f64, home: Pose) -> Vec<Pose> {
    let mut out = Vec::with_capacity(poses.len());
    let mut used = 0.0;
    for (k, p) in poses.iter().enumerate() {
        if k > 0 {
            used += (p.x - poses[k - 1].x).hypot(p.y - poses[k - 1].y);
        }
        if k > 0 && used + (p.x - home.x).hypot(p.y - home.y) > left {
            break;
        }
        out.push(*p);
    }
    out
}

/// One team's drones in one round.
struct RoundTeam {
    job: usize,
    d0: usize,
    k: usize,
    frames: usize,
    found: Option<(Detection, usize)>,
    drones: Vec<DroneRound>,
}

/// What one drone's round leaves, accumulated frame by frame.
struct DroneRound {
    since: Vec<Option<f64>>,
    seen: Vec<Pose>,
    last: Option<Sample>,
    length_m: f64,
    /// The whole track, kept for the runs whose files are written (run 0).
    track: Option<Vec<Sample>>,
}

impl DroneRound {
    fn new(targets: usize, keep: bool) -> Self {
        DroneRound {
            since: vec![None; targets],
            seen: Vec::new(),
            last: None,
            length_m: 0.0,
            track: keep.then(Vec::new),
        }
    }

    /// One flown state: path length, the pose seen (one every `spacing` cells), the track.
    fn push(&mut self, x: &Sample, grid: &GridScale, spacing: f64) {
        if let Some(q) = self.last {
            self.length_m += ((x.p[0] - q.p[0]).powi(2) + (x.p[1] - q.p[1]).powi(2) + (x.p[2] - q.p[2]).powi(2)).sqrt();
        }
        let p = grid.to_grid(x.p[0], x.p[1], x.yaw);
        if self.seen.last().is_none_or(|q| (p.x - q.x).hypot(p.y - q.y) >= spacing) {
            self.seen.push(p);
        }
        self.last = Some(*x);
        if let Some(t) = &mut self.track {
            t.push(*x);
        }
    }
}

fn run_result(j: &Job, grid: &GridScale) -> RunResult {
    let e = grid.to_enu(j.home);
    RunResult {
        run: j.run,
        home: [e[0], e[1]],
        wind: j.wind.mean,
        gusts: j.wind.gust,
        found: j.found.is_some(),
        first_detection_s: j.found.map(|(d, _)| d.time_s),
        found_by: j.found.map(|(_, i)| i + 1),
        detection: j.found.map(|(d, _)| d),
        rounds: j.rounds,
        flight_time_s: j.time_s,
        path_length_m: j.length_m.clone(),
        p_det: j.p_det,
        redundancy: j.redundancy,
        ended: j.ended.unwrap_or("rounds"),
    }
}

fn write_runs_csv(path: &Path, teams: &[TeamSummary]) -> Result<()> {
    let header = [
        "drones",
        "run",
        "home_east",
        "home_north",
        "found",
        "first_detection_s",
        "found_by",
        "rounds",
        "flight_time_s",
        "p_det",
        "redundancy",
        "ended",
    ];
    let rows = teams.iter().flat_map(|t| {
        t.per_run.iter().map(move |r| {
            vec![
                t.drones.to_string(),
                r.run.to_string(),
                format!("{:.2}", r.home[0]),
                format!("{:.2}", r.home[1]),
                r.found.to_string(),
                r.first_detection_s.map_or(String::new(), |v| format!("{v:.2}")),
                r.found_by.map_or(String::new(), |v| v.to_string()),
                r.rounds.to_string(),
                format!("{:.2}", r.flight_time_s),
                format!("{:.4}", r.p_det),
                format!("{:.4}", r.redundancy),
                r.ended.to_string(),
            ]
        })
    });
    crate::io::write_csv(path, &header, rows)
}

/// Frames and side (px) of flight.gif: 50 frames of 320 px are about 4 MB for a 1 km town.
const GIF_FRAMES: usize = 50;
const GIF_SIDE: u32 = 320;

/// Writes animation frames as a looping GIF (8 frames a second), atomically.
fn write_gif(path: &Path, frames: Vec<RgbImage>) -> Result<()> {
    crate::io::atomic_write(path, |w| {
        let mut enc = image::codecs::gif::GifEncoder::new_with_speed(w, 10);
        enc.set_repeat(image::codecs::gif::Repeat::Infinite).map_err(std::io::Error::other)?;
        let frames = frames.into_iter().map(|f| {
            let rgba = image::DynamicImage::ImageRgb8(f).to_rgba8();
            image::Frame::from_parts(rgba, 0, 0, image::Delay::from_numer_denom_ms(125, 1))
        });
        enc.encode_frames(frames).map_err(std::io::Error::other)
    })
}

/// Run 0's files of one team size: planned and flown paths, a QGroundControl plan per
/// drone, the GeoJSON, the render. Returns their names.
fn write_team_files(
    scene: &Scene,
    belief: &BeliefMap,
    grid: &GridScale,
    s: &Settings,
    job: &Job,
    dir: &Path,
) -> Result<Vec<String>> {
    std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    let mut files = Vec::new();
    // the belief this team left in run 0
    let left = BeliefMap { height: belief.height, width: belief.width, data: job.belief.clone() };
    left.save_npy(&dir.join("belief_left.npy"))?;
    left.save_png(&dir.join("belief_left.png"))?;
    files.extend(["belief_left.npy".to_string(), "belief_left.png".to_string()]);
    let planned = TrajectorySet::new(
        job.planned.iter().enumerate().map(|(i, p)| Trajectory { id: i as u32, poses: p.clone() }).collect(),
    );
    planned.write_csv(&dir.join("planned.csv"))?;
    files.push("planned.csv".to_string());
    let rows = job.flown.iter().enumerate().flat_map(|(i, f)| {
        f.iter().map(move |x| flight_log::Row {
            traj: i as u32,
            time: x.t,
            p: x.p,
            v: [0.0; 3],
            euler: [0.0, 0.0, x.yaw],
            cmd: [0.0; 4],
        })
    });
    flight_log::write(&dir.join("flown.csv"), rows)?;
    files.push("flown.csv".to_string());
    let frame = scene.georef.frame;
    let home_enu = grid.to_enu(job.home);
    let home_ll = frame.to_latlon(home_enu[0], home_enu[1])?;
    let ll3 = |e: f64, n: f64, alt: f64| -> Result<[f64; 3]> {
        let [lat, lon] = frame.to_latlon(e, n)?;
        Ok([lon, lat, alt])
    };
    let mut features = vec![crate::export::geojson::point(
        ll3(home_enu[0], home_enu[1], 0.0)?,
        serde_json::json!({"kind": "home", "run": job.run}),
    )];
    for (k, t) in scene.targets.iter().enumerate() {
        features.push(crate::export::geojson::point(
            ll3(t[0], t[1], 0.0)?,
            serde_json::json!({"kind": "target", "target": k}),
        ));
    }
    let spacing_px = grid.px(s.waypoint_spacing_m).max(1e-3);
    for (i, p) in job.planned.iter().enumerate() {
        let wp = crate::planner::resample_spacing(p, spacing_px);
        let mut waypoints = Vec::with_capacity(wp.len());
        let mut line = Vec::with_capacity(wp.len());
        for q in &wp {
            let e = grid.to_enu(*q);
            let [lat, lon] = frame.to_latlon(e[0], e[1])?;
            waypoints.push(crate::export::qgc::Waypoint {
                lat,
                lon,
                alt: s.altitude,
                yaw_deg: Some(crate::export::qgc::compass_deg(e[2])),
            });
            line.push([lon, lat, s.altitude]);
        }
        let plan = crate::export::qgc::PlanFile::new([home_ll[0], home_ll[1], 0.0], &waypoints, s.speed)?;
        let name = format!("drone-{}.plan", i + 1);
        plan.write(&dir.join(&name))?;
        files.push(name);
        features.push(crate::export::geojson::line(
            &line,
            serde_json::json!({"kind": "planned", "drone": i + 1, "length_m": grid.metres(path_length(p))}),
        ));
        let flown: Vec<[f64; 3]> =
            job.flown[i].iter().step_by(10).map(|x| ll3(x.p[0], x.p[1], x.p[2])).collect::<Result<_>>()?;
        if !flown.is_empty() {
            features.push(crate::export::geojson::line(&flown, serde_json::json!({"kind": "flown", "drone": i + 1})));
        }
    }
    if let Some((d, i)) = job.found {
        features.push(crate::export::geojson::point(
            ll3(d.at[0], d.at[1], d.at[2])?,
            serde_json::json!({"kind": "detection", "drone": i + 1, "time_s": d.time_s, "target": d.target}),
        ));
    }
    crate::export::geojson::write(&dir.join("mission.geojson"), features)?;
    files.push("mission.geojson".to_string());
    let flown_xy: Vec<Vec<[f64; 2]>> = job.flown.iter().map(|f| f.iter().map(|x| [x.p[0], x.p[1]]).collect()).collect();
    let view = crate::render::mission::MissionView {
        image: &scene.image,
        belief,
        grid: *grid,
        image_scale: scene.georef.pixels,
        planned: &job.planned,
        flown: &flown_xy,
        home: [home_enu[0], home_enu[1]],
        targets: &scene.targets,
        detection: job.found.map(|(d, i)| ([d.at[0], d.at[1]], i)),
        title: format!(
            "\"{}\" - {} - {} drone{} - {}",
            s.query,
            crate::named::Named::name(s.planner),
            job.k,
            if job.k == 1 { "" } else { "s" },
            match job.found {
                Some((d, _)) => format!("first detection {:.0} s ({:.1} min)", d.time_s, d.time_s / 60.0),
                None => "not found".to_string(),
            }
        ),
    };
    let png = crate::render::mission::render(&view)?;
    crate::io::image::save_png(&image::DynamicImage::ImageRgb8(png), &dir.join("render.png"))?;
    files.push("render.png".to_string());
    if s.svg {
        let svg = crate::render::mission::render_svg(&view)?;
        crate::io::atomic_write(&dir.join("render.svg"), |w| w.write_all(svg.as_bytes()))?;
        files.push("render.svg".to_string());
    }
    if s.gif {
        let tracks: Vec<crate::render::mission::Track> =
            job.flown.iter().map(|f| f.iter().map(|x| (x.t, [x.p[0], x.p[1]], x.yaw)).collect()).collect();
        let frames =
            crate::render::mission::animate(&view, &tracks, s.camera.range_m, s.camera.fov_deg, GIF_FRAMES, GIF_SIDE)?;
        write_gif(&dir.join("flight.gif"), frames)?;
        files.push("flight.gif".to_string());
    }
    Ok(files)
}
