//! Flying a plan: every trajectory lifted to metres and flown by a simulated quadrotor on
//! the GPU, the flown states logged, and a summary per drone.

use std::path::Path;

use serde::Serialize;

use crate::error::{Error, Result};
use crate::gpu::Engine;
use crate::io::flight_log;
use crate::sim::gpu::{unpack, GpuSim, STATE_LEN};
use crate::sim::path::{lift, Lift, PathRef};
use crate::sim::Airframe;
use crate::trajectory::TrajectorySet;

/// How the plan is flown.
#[derive(Debug, Clone)]
pub struct Flight {
    /// Metres per pixel of the grid, and the world position (east, north) of cell (0, 0).
    pub metres_per_px: f64,
    pub origin: [f64; 2],
    /// Flight altitude, m.
    pub altitude: f64,
    /// Cruise speed and acceleration of the reference, m/s and m/s^2.
    pub speed: f64,
    pub accel: f64,
    /// Integration step, s.
    pub dt: f64,
    /// Logged states per second.
    pub log_hz: f64,
    /// Time limit, s (None: the longest reference plus 5 s).
    pub max_time: Option<f64>,
    pub airframe: Airframe,
}

#[derive(Debug, Clone, Serialize)]
pub struct DroneSummary {
    pub traj: u32,
    pub flight_time_s: f64,
    pub path_length_flown_m: f64,
    pub path_length_planned_m: f64,
    pub max_tracking_error_m: f64,
    pub completed: bool,
}

#[derive(Debug, Clone, Serialize)]
pub struct FlightReport {
    pub drones: usize,
    pub dt: f64,
    pub log_hz: f64,
    pub simulated_s: f64,
    pub wall_s: f64,
    pub metres_per_px: f64,
    pub origin: [f64; 2],
    pub altitude: f64,
    pub speed: f64,
    pub per_drone: Vec<DroneSummary>,
    pub out: String,
}

fn dist(a: [f64; 3], b: [f64; 3]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
}

/// Lifted paths may reach this far from the frame's origin, m: positions are f32 on the GPU
/// (8 mm steps at 100 km); a mission's frame is local.
pub const MAX_EXTENT_M: f64 = 100_000.0;
/// Integration steps a drone may fly at most (a day at the default 2 ms step is 4.3e7).
pub use crate::limits::MAX_SIM_STEPS as MAX_STEPS;
/// A drone's flight is done this long after its reference reaches the path's end, s.
pub const SETTLE_S: f64 = 5.0;

/// Flies `set` as `f` says and writes the flight log to `out` as it flies: rows in time
/// order, every drone at each logged instant, read back from the GPU in bounded chunks
/// (memory does not grow with the flight's length). The flight ends when every drone has
/// held its path's end for [`SETTLE_S`], or at `max_time`. A diverged drone (see
/// [`crate::sim::divergence`]) is an error and leaves no log.
pub fn simulate(engine: &Engine, set: &TrajectorySet, f: &Flight, out: &Path) -> Result<FlightReport> {
    simulate_with(engine, set, f, out, &indicatif::ProgressBar::hidden())
}

/// [`simulate`] reporting simulated seconds on `bar`.
pub fn simulate_with(
    engine: &Engine,
    set: &TrajectorySet,
    f: &Flight,
    out: &Path,
    bar: &indicatif::ProgressBar,
) -> Result<FlightReport> {
    let positive = [
        ("metres_per_px", f.metres_per_px),
        ("altitude", f.altitude),
        ("speed", f.speed),
        ("accel", f.accel),
        ("dt", f.dt),
        ("log_hz", f.log_hz),
        ("max_time", f.max_time.unwrap_or(1.0)),
    ];
    for (what, v) in positive {
        if !(v.is_finite() && v > 0.0) {
            return Err(Error::invalid(what, format!("{v} is not a positive number")));
        }
    }
    if set.trajectories.is_empty() {
        return Err(Error::invalid("trajectories", "no trajectory to fly"));
    }
    let l = Lift { metres_per_px: f.metres_per_px, origin: f.origin, altitude: f.altitude };
    let mut paths = Vec::with_capacity(set.trajectories.len());
    for t in &set.trajectories {
        let verts = lift(t, &l);
        if let Some(v) = verts.iter().find(|v| !v[..3].iter().all(|x| x.is_finite() && x.abs() <= MAX_EXTENT_M)) {
            return Err(Error::invalid(
                "trajectories",
                format!(
                    "trajectory {} reaches ({:.3e}, {:.3e}, {:.3e}) m, beyond the {MAX_EXTENT_M} m from the \
                     origin the simulation flies in: check --metres-per-px, --origin and the poses",
                    t.id, v[0], v[1], v[2]
                ),
            ));
        }
        paths.push(PathRef::new(verts, f.speed, f.accel));
    }
    let sub = ((1.0 / (f.log_hz * f.dt)).round() as usize).max(1);
    let frame_s = sub as f64 * f.dt;
    let longest = paths.iter().map(|p| p.profile.duration()).fold(0.0, f64::max);
    let limit = f.max_time.unwrap_or(f64::INFINITY).min(longest + SETTLE_S);
    let steps = limit / f.dt;
    if steps > MAX_STEPS {
        return Err(Error::invalid(
            "dt",
            format!(
                "{limit:.0} s of flight at --dt {} is {steps:.2e} steps a drone, past the {MAX_STEPS:.0e} allowed: \
                 a larger --dt, a higher --speed or a shorter plan (--max-time)",
                f.dt
            ),
        ));
    }
    let frames = ((limit / frame_s).ceil() as usize).max(1);
    let t0 = std::time::Instant::now();
    let sim = GpuSim::with_paths(engine, &f.airframe, &paths, f.dt, sub)?;
    let n = paths.len();
    let ids: Vec<u32> = set.trajectories.iter().map(|t| t.id).collect();
    let (mut len, mut worst) = (vec![0.0f64; n], vec![0.0f64; n]);
    let mut prev: Vec<Option<[f64; 3]>> = vec![None; n];
    let mut segs = vec![0usize; n];
    let chunk = crate::sim::gpu::chunk_frames(n);
    bar.set_length(frames as u64);
    let mut failure = None;
    let written = flight_log::write_with(out, |w| {
        let mut done = 0;
        while done < frames {
            let m = chunk.min(frames - done);
            let log = sim
                .run(&engine.ctx, m, true)
                .map_err(|e| failure.insert(e).to_string())
                .map_err(std::io::Error::other)?;
            for (fi, frame) in log.iter().enumerate() {
                let time = (done + fi + 1) as f64 * frame_s;
                for d in 0..n {
                    let (s, cmd) = unpack(&frame[d * STATE_LEN..(d + 1) * STATE_LEN]);
                    let goal = paths[d].setpoint(time, &mut segs[d]).p;
                    if let Some(why) = crate::sim::divergence(&s, Some(goal)) {
                        let e = Error::invalid(
                            "simulation",
                            format!(
                                "drone {} (trajectory {}) was lost at t = {time:.2} s: {why}; this airframe cannot \
                                 fly this path at --dt {} and this --speed (no log written)",
                                d + 1,
                                ids[d],
                                f.dt
                            ),
                        );
                        return Err(std::io::Error::other(failure.insert(e).to_string()));
                    }
                    if let Some(q) = prev[d] {
                        len[d] += dist(s.p, q);
                    }
                    prev[d] = Some(s.p);
                    worst[d] = worst[d].max(dist(s.p, goal));
                    w(flight_log::Row { traj: ids[d], time, p: s.p, v: s.v, euler: s.euler, cmd })?;
                }
            }
            done += m;
            bar.set_position(done as u64);
        }
        Ok(())
    });
    if let Some(e) = failure {
        return Err(e);
    }
    written?;
    bar.finish_and_clear();
    let wall_s = t0.elapsed().as_secs_f64();
    let per_drone = set
        .trajectories
        .iter()
        .zip(&paths)
        .enumerate()
        .map(|(d, (t, p))| DroneSummary {
            traj: t.id,
            flight_time_s: p.profile.duration().min(limit),
            path_length_flown_m: len[d],
            path_length_planned_m: p.profile.len,
            max_tracking_error_m: worst[d],
            completed: p.profile.duration() <= limit,
        })
        .collect();
    Ok(FlightReport {
        drones: n,
        dt: f.dt,
        log_hz: f.log_hz,
        simulated_s: frames as f64 * frame_s,
        wall_s,
        metres_per_px: f.metres_per_px,
        origin: f.origin,
        altitude: f.altitude,
        speed: f.speed,
        per_drone,
        out: out.display().to_string(),
    })
}
