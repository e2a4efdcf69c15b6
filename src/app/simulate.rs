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

/// Flies `set` as `f` says and writes the flight log to `out`.
pub fn simulate(engine: &Engine, set: &TrajectorySet, f: &Flight, out: &Path) -> Result<FlightReport> {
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
    let l = Lift { metres_per_px: f.metres_per_px, origin: f.origin, altitude: f.altitude };
    let paths: Vec<PathRef> = set.trajectories.iter().map(|t| PathRef::new(lift(t, &l), f.speed, f.accel)).collect();
    let sub = ((1.0 / (f.log_hz * f.dt)).round() as usize).max(1);
    let longest = paths.iter().map(|p| p.profile.duration()).fold(0.0, f64::max);
    let limit = f.max_time.unwrap_or(longest + 5.0);
    let frames = ((limit / (sub as f64 * f.dt)).ceil() as usize).max(1);
    let t0 = std::time::Instant::now();
    let sim = GpuSim::with_paths(engine, &f.airframe, &paths, f.dt, sub)?;
    let log = sim.run(&engine.ctx, frames, true)?;
    let wall_s = t0.elapsed().as_secs_f64();
    let time = |frame: usize| (frame + 1) as f64 * sub as f64 * f.dt;
    let mut per_drone = Vec::new();
    for (d, (t, p)) in set.trajectories.iter().zip(&paths).enumerate() {
        let (mut len, mut worst, mut prev) = (0.0, 0.0f64, None::<[f64; 3]>);
        for (fi, frame) in log.iter().enumerate() {
            let (s, _) = unpack(&frame[d * STATE_LEN..(d + 1) * STATE_LEN]);
            if let Some(q) = prev {
                len += dist(s.p, q);
            }
            prev = Some(s.p);
            worst = worst.max(dist(s.p, p.setpoint_at(time(fi)).p));
        }
        per_drone.push(DroneSummary {
            traj: t.id,
            flight_time_s: p.profile.duration().min(limit),
            path_length_flown_m: len,
            path_length_planned_m: p.profile.len,
            max_tracking_error_m: worst,
            completed: p.profile.duration() <= limit,
        });
    }
    // rows drone by drone, each in time order
    let rows = set.trajectories.iter().enumerate().flat_map(|(d, t)| {
        log.iter().enumerate().map(move |(fi, frame)| {
            let (s, cmd) = unpack(&frame[d * STATE_LEN..(d + 1) * STATE_LEN]);
            flight_log::Row { traj: t.id, time: time(fi), p: s.p, v: s.v, euler: s.euler, cmd }
        })
    });
    flight_log::write(out, rows)?;
    Ok(FlightReport {
        drones: paths.len(),
        dt: f.dt,
        log_hz: f.log_hz,
        simulated_s: frames as f64 * sub as f64 * f.dt,
        wall_s,
        metres_per_px: f.metres_per_px,
        origin: f.origin,
        altitude: f.altitude,
        speed: f.speed,
        per_drone,
        out: out.display().to_string(),
    })
}
