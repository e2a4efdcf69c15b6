//! N drones on the GPU (shaders/sim_step.wgsl): every dispatch runs `substeps` RK4 steps of
//! every drone, and the states are copied to a log after each dispatch; a whole flight is one
//! command encoder and one submit.

use super::path::PathRef;
use super::{Airframe, Setpoint, State, Wind};
use crate::error::{Error, Result};
use crate::gpu::shaders::consts::sim_step::{SIM_FIXED, SIM_PATHS, WG};
use crate::gpu::{read_buffer, storage_buffer, upload, workgroups, Dispatch, Engine, Family, GpuContext, KernelSet};

enum Goal<'a> {
    Fixed(&'a [Setpoint]),
    Paths(&'a [PathRef]),
}

/// The parameters of one sim_step dispatch; keep in sync with `SimParams` in
/// shaders/sim_step.wgsl.
#[repr(C)]
#[derive(Debug, Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
pub struct SimParams {
    pub drones: u32,
    pub substeps: u32,
    pub dt: f32,
    pub mode: u32,
}

/// The simulation kernel: inputs vertices, paths, setpoints, airframe; output the states.
pub struct SimKernels {
    family: Family,
}

impl KernelSet for SimKernels {
    type Options = ();

    fn build(ctx: &GpuContext, _: &()) -> Result<Self> {
        let family = ctx.scoped("building kernel sim_step", || Family::new(ctx, "sim", 5, &["sim_step"]))?;
        Ok(SimKernels { family })
    }
}

/// f32 values per drone in the state buffer (and in every log frame).
pub const STATE_LEN: usize = 24;

pub fn pack(s: &State) -> [f32; STATE_LEN] {
    let mut o = [0f32; STATE_LEN];
    for i in 0..3 {
        o[i] = s.p[i] as f32;
        o[3 + i] = s.v[i] as f32;
        o[6 + i] = s.euler[i] as f32;
        o[9 + i] = s.w[i] as f32;
    }
    for i in 0..4 {
        o[12 + i] = s.motors[i] as f32;
    }
    o
}

pub fn unpack(v: &[f32]) -> (State, [f64; 4]) {
    let f = |i: usize| v[i] as f64;
    (
        State {
            p: [f(0), f(1), f(2)],
            v: [f(3), f(4), f(5)],
            euler: [f(6), f(7), f(8)],
            w: [f(9), f(10), f(11)],
            motors: [f(12), f(13), f(14), f(15)],
        },
        [f(16), f(17), f(18), f(19)],
    )
}

/// At rest at the path's first vertex, yawed as it, motors at hover thrust.
pub fn start_state(af: &Airframe, p: &PathRef) -> State {
    let v = p.verts[0];
    State {
        p: [v[0], v[1], v[2]],
        euler: [0.0, 0.0, v[3]],
        motors: [af.mass * super::GRAVITY / 4.0; 4],
        ..Default::default()
    }
}

fn airframe_words(af: &Airframe) -> Vec<f32> {
    let mut v = vec![af.mass, af.arm];
    v.extend(af.inertia);
    v.extend([af.torque_coeff / af.thrust_coeff, af.min_thrust, af.max_thrust, af.motor_tau]);
    for g in [af.kp, af.kv, af.kr, af.kw] {
        v.extend(g);
    }
    v.extend([af.max_accel, af.max_speed, af.drag]);
    v.into_iter().map(|x| x as f32).collect()
}

/// RK4 steps one dispatch takes at most. The step loop plus the path's segment search must
/// stay well under llvmpipe's 65535 loop iterations per invocation, past which it quietly
/// stops looping (a 100000-step dispatch flew drones hundreds of metres off course).
pub const MAX_STEPS_PER_DISPATCH: usize = 16384;

/// `substeps` cut into near-equal dispatches of at most [`MAX_STEPS_PER_DISPATCH`].
pub fn dispatch_chunks(substeps: usize) -> Vec<usize> {
    let d = substeps.div_ceil(MAX_STEPS_PER_DISPATCH).max(1);
    (0..d).map(|i| substeps / d + usize::from(i < substeps % d)).collect()
}

/// Flight logs are read back from the GPU in chunks of at most this many bytes (plus one
/// frame), so that memory stays bounded however long the flight.
pub const LOG_CHUNK_BYTES: usize = 64 << 20;

/// Frames of `drones` states per chunk of [`LOG_CHUNK_BYTES`] (at least 1, at most 600 so
/// that one command encoder stays small).
pub fn chunk_frames(drones: usize) -> usize {
    (LOG_CHUNK_BYTES / (drones.max(1) * STATE_LEN * 4)).clamp(1, 600)
}

pub struct GpuSim {
    kernels: std::sync::Arc<SimKernels>,
    dispatches: Vec<Dispatch>,
    state: wgpu::Buffer,
    pub n: usize,
    pub substeps: usize,
    pub dt: f64,
}

impl GpuSim {
    /// Drones starting at `states`, each holding its setpoint (position and yaw).
    pub fn new(
        engine: &Engine,
        af: &Airframe,
        states: &[State],
        setpoints: &[Setpoint],
        dt: f64,
        substeps: usize,
    ) -> Result<Self> {
        if states.len() != setpoints.len() {
            return Err(Error::invalid("drones", "one setpoint per drone"));
        }
        Self::build(engine, af, states, Goal::Fixed(setpoints), &[], dt, substeps)
    }

    /// Drones following their paths, from rest at each path's first vertex.
    pub fn with_paths(engine: &Engine, af: &Airframe, paths: &[PathRef], dt: f64, substeps: usize) -> Result<Self> {
        Self::with_paths_in(engine, af, paths, &[], dt, substeps)
    }

    /// [`GpuSim::with_paths`] with one wind per drone (empty: still air).
    pub fn with_paths_in(
        engine: &Engine,
        af: &Airframe,
        paths: &[PathRef],
        winds: &[Wind],
        dt: f64,
        substeps: usize,
    ) -> Result<Self> {
        let states: Vec<State> = paths.iter().map(|p| start_state(af, p)).collect();
        Self::build(engine, af, &states, Goal::Paths(paths), winds, dt, substeps)
    }

    /// [`GpuSim::new`] with one wind per drone (empty: still air).
    pub fn new_in(
        engine: &Engine,
        af: &Airframe,
        states: &[State],
        setpoints: &[Setpoint],
        winds: &[Wind],
        dt: f64,
        substeps: usize,
    ) -> Result<Self> {
        if states.len() != setpoints.len() {
            return Err(Error::invalid("drones", "one setpoint per drone"));
        }
        Self::build(engine, af, states, Goal::Fixed(setpoints), winds, dt, substeps)
    }

    fn build(
        engine: &Engine,
        af: &Airframe,
        states: &[State],
        goal: Goal,
        winds: &[Wind],
        dt: f64,
        substeps: usize,
    ) -> Result<Self> {
        let ctx = &engine.ctx;
        af.validate()?;
        if states.is_empty() {
            return Err(Error::invalid("drones", "at least one drone"));
        }
        if !(dt > 0.0 && dt.is_finite()) || substeps == 0 {
            return Err(Error::invalid("dt", "the step must be positive and substeps at least 1"));
        }
        let stable = af.max_stable_dt();
        if dt > stable {
            return Err(Error::invalid(
                "dt",
                format!(
                    "a step of {dt} s is past what this airframe's controller stays stable at ({stable:.4} s: \
                     its commands are held over each step); use a smaller --dt"
                ),
            ));
        }
        let n = states.len();
        if (n * STATE_LEN * 4) as u64 > ctx.max_binding() {
            return Err(Error::invalid("drones", format!("{n} drones exceed one GPU binding")));
        }
        let kernels = engine.kernels::<SimKernels>()?;
        let packed: Vec<f32> = states.iter().flat_map(pack).collect();
        let state = upload(ctx, "drone states", &packed);
        let (sp, verts, info, mode) = match goal {
            Goal::Fixed(sps) => {
                let sp = sps.iter().flat_map(|s| [s.p[0] as f32, s.p[1] as f32, s.p[2] as f32, s.yaw as f32]).collect();
                (sp, vec![], vec![], SIM_FIXED)
            }
            Goal::Paths(paths) => {
                let (mut verts, mut info) = (Vec::new(), Vec::new());
                for p in paths {
                    let pr = &p.profile;
                    let first = (verts.len() / 8) as f32;
                    info.extend([
                        first,
                        p.verts.len() as f32,
                        pr.len as f32,
                        pr.vmax as f32,
                        pr.amax as f32,
                        pr.ta as f32,
                        pr.tc as f32,
                        0.0,
                    ]);
                    for (v, c) in p.verts.iter().zip(&p.cum) {
                        verts.extend([v[0] as f32, v[1] as f32, v[2] as f32, v[3] as f32, *c as f32, 0.0, 0.0, 0.0]);
                    }
                }
                (vec![], verts, info, SIM_PATHS)
            }
        };
        let spb = upload(ctx, "setpoints", &sp);
        let vb = upload(ctx, "path vertices", &verts);
        let ib = upload(ctx, "paths", &info);
        let afb = upload(ctx, "airframe", &airframe_words(af));
        if !winds.is_empty() && winds.len() != n {
            return Err(Error::invalid("wind", format!("{} winds for {n} drones", winds.len())));
        }
        let still = [Wind::default()];
        let words: Vec<f32> =
            (0..n).flat_map(|d| if winds.is_empty() { still[0].words() } else { winds[d].words() }).collect();
        let wb = upload(ctx, "wind", &words);
        // A frame of `substeps` steps is cut into dispatches of at most MAX_STEPS_PER_DISPATCH:
        // llvmpipe stops any invocation's loops after 65535 iterations in all, silently.
        let groups = [workgroups(n, WG), 1, 1];
        let dispatches = dispatch_chunks(substeps)
            .into_iter()
            .map(|steps| {
                let params = SimParams { drones: n as u32, substeps: steps as u32, dt: dt as f32, mode };
                let inputs = [Some(&vb), Some(&ib), Some(&spb), Some(&afb), Some(&wb)];
                kernels.family.dispatch(ctx, 0, "sim_step", &params, &inputs, &state, groups)
            })
            .collect();
        ctx.check()?;
        Ok(GpuSim { kernels, dispatches, state, n, substeps, dt })
    }

    /// Runs `frames` dispatches (frames x substeps steps) in one submit; returns every frame's
    /// states when `log`, else only the last.
    pub fn run(&self, ctx: &GpuContext, frames: usize, log: bool) -> Result<Vec<Vec<f32>>> {
        let frame_bytes = (self.n * STATE_LEN * 4) as u64;
        let kept = if log { frames } else { 1 };
        let logbuf = storage_buffer(ctx, "flight log", frame_bytes * kept as u64);
        ctx.scoped("simulation", || {
            let mut enc = ctx.device.create_command_encoder(&Default::default());
            for f in 0..frames {
                self.kernels.family.record(&mut enc, &self.dispatches);
                if log || f + 1 == frames {
                    let at = if log { f as u64 * frame_bytes } else { 0 };
                    enc.copy_buffer_to_buffer(&self.state, 0, &logbuf, at, frame_bytes);
                }
            }
            ctx.queue.submit([enc.finish()]);
        })?;
        let raw = read_buffer(ctx, &logbuf, 0, frame_bytes * kept as u64)?;
        let all: &[f32] = bytemuck::cast_slice(&raw);
        Ok(all.chunks(self.n * STATE_LEN).map(|c| c.to_vec()).collect())
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn parameters_match_the_shader() {
        assert_eq!(std::mem::size_of::<super::SimParams>(), crate::gpu::shaders::struct_sizes::SimParams);
    }
}
