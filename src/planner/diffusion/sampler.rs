//! Sampling on the GPU: seeded noise, the network, DDPM or DDIM updates, start-pose
//! inpainting, coverage guidance through the visibility gradient kernel and optional
//! smoothness guidance, with one command encoder and one submit per step and no readback
//! until the end. The CPU twins of the sampler kernels are here too.

use std::sync::Arc;

use super::kernels::{DiffInputs, DiffKernel, DiffKernels, DiffParams};
use super::schedule::{Sampler, Schedule, StepCoefs};
use crate::error::{Error, Result};
use crate::gpu::{download, scratch, Dispatch, Engine};
use crate::kernels::nn::NnKernels;
use crate::kernels::visibility::{VisRequest, VisibilityKernels, VisibilityPlan};
use crate::map::BeliefMap;
use crate::model::unet::GpuUnet;
use crate::model::unet::Weights;
use crate::seeds::seed32;
use crate::sensor::Sensor;
use crate::trajectory::{Pose, Trajectory, TrajectorySet};

/// How a guided step weights the coverage gradient (s is `guidance_scale`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum GuidanceWeight {
    /// s * var_t * dJ/dx_t, var_t the DDPM posterior variance of the step (Diffuser's
    /// `scale_grad_by_std`; at most 0.02 on the authors' schedule).
    #[default]
    Var,
    /// s * sqrt(abar_i) * dJ/dx_t with i the loop index (0 at the noisiest step), as the
    /// authors' released sampler does: about s at every step.
    Authors,
}

impl GuidanceWeight {
    /// The factor of dJ/dx_t at the `i`-th reverse step (`coefs`) of a schedule.
    pub fn factor(self, scale: f64, i: usize, coefs: &StepCoefs, schedule: &Schedule) -> f64 {
        match self {
            GuidanceWeight::Var => scale * coefs.var,
            GuidanceWeight::Authors => scale * schedule.alphas_cumprod[i.min(schedule.len() - 1)].sqrt(),
        }
    }
}

/// Sampling settings (the CLI's flags).
#[derive(Debug, Clone)]
pub struct SampleOpts {
    pub horizon: usize,
    pub sampler: Sampler,
    /// Coverage guidance scale s (0 = off); a guided step adds s w_t dJ/dx_t, with w_t as
    /// `guidance_weight` says.
    pub guidance_scale: f64,
    pub guidance_weight: GuidanceWeight,
    /// Guide every g-th step (counted from the first).
    pub guidance_every: usize,
    /// Smoothness guidance weight (0 = off).
    pub smooth_scale: f64,
    pub seed: u64,
    pub sensor: Sensor,
}

impl SampleOpts {
    /// Checks the settings; an error names the value (`guidance_every`).
    pub fn validate(&self) -> Result<()> {
        if self.horizon == 0 || self.horizon % 8 != 0 {
            return Err(Error::invalid("horizon", format!("{} is not a positive multiple of 8", self.horizon)));
        }
        if self.guidance_every == 0 {
            return Err(Error::invalid("guidance_every", "must be at least 1"));
        }
        let eta = match self.sampler {
            Sampler::Ddim { steps: 0, .. } => return Err(Error::invalid("steps", "must be at least 1")),
            Sampler::Ddim { eta, .. } => eta,
            Sampler::Ddpm => 0.0,
        };
        for (what, v) in [("guidance_scale", self.guidance_scale), ("smooth_scale", self.smooth_scale), ("eta", eta)] {
            if !v.is_finite() || v < 0.0 {
                return Err(Error::invalid(what, format!("{v} is not a non-negative number")));
            }
        }
        Ok(())
    }
}

impl Default for SampleOpts {
    fn default() -> Self {
        // `plan`'s defaults: the best guidance of a sweep with the shipped planner
        SampleOpts {
            horizon: 144,
            sampler: Sampler::Ddpm,
            guidance_scale: 1.0,
            guidance_weight: GuidanceWeight::Authors,
            guidance_every: 5,
            smooth_scale: 0.0,
            seed: 0,
            sensor: Sensor::default(),
        }
    }
}

// ---- CPU twins of the sampler kernels (shaders/common/rng.wgsl, diff_*.wgsl) ----

pub fn lowbias32(v: u32) -> u32 {
    let mut x = v;
    x ^= x >> 16;
    x = x.wrapping_mul(0x7feb352d);
    x ^= x >> 15;
    x = x.wrapping_mul(0x846ca68b);
    x ^= x >> 16;
    x
}

fn uniform01(seed: u32, stream: u32, idx: u32, j: u32) -> f64 {
    let h =
        lowbias32(seed ^ lowbias32(stream.wrapping_mul(0x9e3779b9) ^ lowbias32(idx.wrapping_mul(2).wrapping_add(j))));
    ((h >> 8) as f64 + 0.5) / 16777216.0
}

/// The N(0, 1) draw of (seed, stream, idx), as rng.wgsl computes it.
pub fn gauss(seed: u32, stream: u32, idx: u32) -> f64 {
    let (u1, u2) = (uniform01(seed, stream, idx, 0), uniform01(seed, stream, idx, 1));
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

/// What one reverse step needs besides x_t and eps.
#[derive(Debug, Clone, Copy)]
pub struct StepInputs<'a> {
    pub coefs: StepCoefs,
    pub seed: u32,
    pub stream: u32,
    pub noise: bool,
    /// Start channels (B, C) to impose on t = 0.
    pub starts: Option<&'a [f32]>,
    /// dJ/d(x, y, theta, 0) per pose (B T) and the effective scale (the user's scale times
    /// the step's posterior variance, see [`StepCoefs::var`]).
    pub guidance: Option<(&'a [f32], f64)>,
    pub smooth: f64,
    pub width: f64,
    pub height: f64,
}

/// The range the sampler clips x0's channel `ch` to: the data's, the map ([-0.5, 0.5]) for
/// the positions, [-1, 1] for the heading's sin and cos. (The authors clip every channel to
/// [-1, 1], their data's range; clipping positions there let plans run off the map by half
/// its width, where neither the belief nor the guidance reaches, and stick at its edge.)
pub fn x0_limit(ch: usize) -> f64 {
    if ch < 2 {
        0.5
    } else {
        1.0
    }
}

/// CPU twin of diff_step.wgsl on (B, C, T) channels-first.
pub fn step_cpu(x: &[f32], eps: &[f32], b: usize, c: usize, t: usize, s: &StepInputs) -> Vec<f64> {
    let k = &s.coefs;
    let x0 = |i: usize| {
        let lim = x0_limit((i / t) % c);
        ((x[i] as f64 - k.sqrt_one_minus_abar * eps[i] as f64) / k.sqrt_abar).clamp(-lim, lim)
    };
    let accel = |row: usize, si: i64| -> f64 {
        if si < 1 || si > t as i64 - 2 {
            return 0.0;
        }
        let i = row + si as usize;
        x0(i + 1) - 2.0 * x0(i) + x0(i - 1)
    };
    let mut out = vec![0f64; x.len()];
    for bi in 0..b {
        for ch in 0..c {
            for ti in 0..t {
                let i = (bi * c + ch) * t + ti;
                let xv = x[i] as f64;
                let x0v = x0(i);
                let eps_hat = (xv - k.sqrt_abar * x0v) / k.sqrt_one_minus_abar;
                let mut y = k.a * x0v + k.c * xv + k.d * eps_hat;
                if s.noise {
                    y += k.sigma * gauss(s.seed, s.stream, i as u32);
                }
                if let Some((g, scale)) = s.guidance {
                    let gi = (bi * t + ti) * 4;
                    let dj = match ch {
                        0 => g[gi] as f64 * s.width,
                        1 => g[gi + 1] as f64 * s.height,
                        _ => {
                            let base = (bi * c + 2) * t + ti;
                            let (sn, co) = (x0(base), x0(base + t));
                            let r2 = (sn * sn + co * co).max(1e-6);
                            if ch == 2 {
                                g[gi + 2] as f64 * co / r2
                            } else {
                                -(g[gi + 2] as f64) * sn / r2
                            }
                        }
                    };
                    y += scale * dj / k.sqrt_abar;
                }
                if s.smooth != 0.0 && ch < 2 {
                    let row = i - ti;
                    let tt = ti as i64;
                    let ds = 2.0 * (accel(row, tt - 1) - 2.0 * accel(row, tt) + accel(row, tt + 1));
                    y -= s.smooth * ds / k.sqrt_abar;
                }
                if let Some(st) = s.starts {
                    if ti == 0 {
                        y = st[bi * c + ch] as f64;
                    }
                }
                out[i] = y;
            }
        }
    }
    out
}

/// CPU twin of diff_poses.wgsl: the poses (x, y, theta) of clip(x0) for every (b, t), clamped
/// into the map as [`decode_pose`] clamps the output.
pub fn poses_cpu(
    x: &[f32],
    eps: &[f32],
    b: usize,
    c: usize,
    t: usize,
    coefs: &StepCoefs,
    w: f64,
    h: f64,
) -> Vec<[f64; 3]> {
    let x0 = |i: usize| {
        let lim = x0_limit((i / t) % c);
        ((x[i] as f64 - coefs.sqrt_one_minus_abar * eps[i] as f64) / coefs.sqrt_abar).clamp(-lim, lim)
    };
    let mut out = Vec::with_capacity(b * t);
    for bi in 0..b {
        for ti in 0..t {
            let base = bi * c * t + ti;
            out.push([
                ((x0(base) + 0.5) * w).clamp(0.0, w - 1.0),
                ((x0(base + t) + 0.5) * h).clamp(0.0, h - 1.0),
                x0(base + 2 * t).atan2(x0(base + 3 * t)),
            ]);
        }
    }
    out
}

/// Pose -> network channels (x/W - 0.5, y/H - 0.5, sin theta, cos theta).
pub fn encode_pose(p: &Pose, w: usize, h: usize) -> [f32; 4] {
    [(p.x / w as f64 - 0.5) as f32, (p.y / h as f64 - 0.5) as f32, p.theta.sin() as f32, p.theta.cos() as f32]
}

/// Network channels -> pose, clamped into the map.
pub fn decode_pose(c: [f32; 4], w: usize, h: usize) -> Pose {
    let x = ((c[0] as f64 + 0.5) * w as f64).clamp(0.0, (w - 1) as f64);
    let y = ((c[1] as f64 + 0.5) * h as f64).clamp(0.0, (h - 1) as f64);
    Pose::new(x, y, (c[2] as f64).atan2(c[3] as f64))
}

/// Everything one plan shape needs on the GPU, reusable across plans of that shape: one
/// network batch of `groups` teams of `team` trajectories, each team guided by the J of its
/// own union (one visibility plan a team).
pub struct GpuSampler {
    pub net: GpuUnet,
    kernels: Arc<NnKernels>,
    vis_kernels: Arc<VisibilityKernels>,
    diff: Arc<DiffKernels>,
    vis: Vec<VisibilityPlan>,
    team: usize,
    /// With several teams: every team's raw poses (as a visibility plan's pose buffer) and
    /// every team's gradient, copied to and from the teams' own plans.
    grouped: Option<(wgpu::Buffer, wgpu::Buffer)>,
    init_op: Dispatch,
    poses_op: Dispatch,
    step_op: Dispatch,
    x_next: wgpu::Buffer,
    starts: wgpu::Buffer,
    schedule: Schedule,
}

/// Time spent in the parts of one plan.
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct PlanTiming {
    pub encode_s: f64,
    pub sample_s: f64,
    /// The whole plan from the moment the planner had its sampler (encoders, every
    /// candidate's sampling, cuts, selection and refinement); 0 where only sampling ran.
    pub total_s: f64,
    pub steps: usize,
    pub guided_steps: usize,
}

impl GpuSampler {
    /// Builds the network for `k` trajectories of `horizon` poses over `belief`.
    pub fn new(
        engine: &Engine,
        weights: &Weights,
        belief: &BeliefMap,
        k: usize,
        horizon: usize,
        sensor: Sensor,
    ) -> Result<Self> {
        Self::grouped(engine, weights, belief, k, 1, horizon, sensor)
    }

    /// Builds the network for `groups` teams of `team` trajectories sampled as one batch,
    /// each team guided on its own union. The first team's trajectories are those a
    /// [`GpuSampler::new`] sampler of `team` samples for the same seed, bit for bit (the
    /// network picks its Winograd tiles for a team, not for the batch); the others come from
    /// other noise.
    pub fn grouped(
        engine: &Engine,
        weights: &Weights,
        belief: &BeliefMap,
        team: usize,
        groups: usize,
        horizon: usize,
        sensor: Sensor,
    ) -> Result<Self> {
        let ctx = &engine.ctx;
        if team == 0 || groups == 0 {
            return Err(Error::invalid("trajectories", "a sampler needs at least one team of one trajectory"));
        }
        let k = team * groups;
        let kernels = engine.kernels::<NnKernels>()?;
        let (h, w) = (belief.height, belief.width);
        // each team's sums as alone: the first team is the plain plan's, bit for bit
        let net = GpuUnet::with_tile_batch(ctx, &kernels, weights, k, team, horizon, h, w)?;
        net.set_belief(ctx, &kernels, &belief.weights())?;
        let vis_kernels = engine.kernels::<VisibilityKernels>()?;
        let vis = (0..groups)
            .map(|_| VisibilityPlan::new(ctx, &vis_kernels, belief, &vec![horizon; team], sensor, None))
            .collect::<Result<Vec<_>>>()?;
        let grouped = (groups > 1).then(|| {
            let p = k * horizon;
            (scratch(ctx, "team poses", p * 8), scratch(ctx, "team grads", p * 4))
        });
        let (pose_out, grad_in) = match &grouped {
            Some((poses, grads)) => (poses, grads),
            None => (vis[0].pose_buffer(), vis[0].grad_buffer()),
        };
        let c = weights.config.transition_dim;
        if c != 4 {
            return Err(Error::invalid("network config", format!("transition_dim {c}: poses need 4 channels")));
        }
        let diff = engine.kernels::<DiffKernels>()?;
        let n = k * c * horizon;
        let x_next = scratch(ctx, "x next", n);
        let starts = scratch(ctx, "starts", k * c);
        let none = DiffParams::default();
        let init_op = diff.dispatch(
            ctx,
            DiffKernel::Init,
            &none,
            DiffInputs { starts: Some(&starts), ..Default::default() },
            &net.x,
            n,
        );
        let poses_op = diff.dispatch(
            ctx,
            DiffKernel::Poses,
            &none,
            DiffInputs { x_t: Some(&net.x), eps: Some(&net.eps), ..Default::default() },
            pose_out,
            k * horizon,
        );
        let step_op = diff.dispatch(
            ctx,
            DiffKernel::Step,
            &none,
            DiffInputs { x_t: Some(&net.x), eps: Some(&net.eps), starts: Some(&starts), pose_grad: Some(grad_in) },
            &x_next,
            n,
        );
        ctx.check()?;
        Ok(GpuSampler {
            net,
            kernels,
            vis_kernels,
            diff,
            vis,
            team,
            grouped,
            init_op,
            poses_op,
            step_op,
            x_next,
            starts,
            schedule: Schedule::of(&weights.config),
        })
    }

    /// Which GEMM path the network runs on.
    pub fn gemm_label(&self) -> String {
        format!("{:?}{}", self.kernels.gemm, if self.kernels.subgroups { " (subgroups)" } else { "" })
    }

    /// One whole plan on `belief` (same size as built for): encoders, then sampling; the
    /// timing's `encode_s` is the encoder part.
    pub fn plan(
        &mut self,
        engine: &Engine,
        belief: &BeliefMap,
        starts: &[Pose],
        opts: &SampleOpts,
    ) -> Result<(TrajectorySet, PlanTiming)> {
        let t0 = std::time::Instant::now();
        self.set_belief(engine, belief)?;
        engine.ctx.wait()?;
        let encode_s = t0.elapsed().as_secs_f64();
        let (set, mut timing) = self.sample(engine, Some(starts), opts, None)?;
        timing.encode_s = encode_s;
        Ok((set, timing))
    }

    /// Replaces the belief (same size): uploads it and reruns the encoders.
    pub fn set_belief(&mut self, engine: &Engine, belief: &BeliefMap) -> Result<()> {
        let ctx = &engine.ctx;
        for v in &mut self.vis {
            v.set_belief(ctx, belief)?;
        }
        self.net.set_belief(ctx, &self.kernels, &belief.weights())
    }

    /// Samples every team's trajectories from `starts` (one per trajectory of a team, the
    /// same for every team; None: free start): team g's are trajectories g K .. (g + 1) K.
    pub fn sample(
        &self,
        engine: &Engine,
        starts: Option<&[Pose]>,
        opts: &SampleOpts,
        progress: Option<&indicatif::ProgressBar>,
    ) -> Result<(TrajectorySet, PlanTiming)> {
        let ctx = &engine.ctx;
        let (k, t, c) = (self.net.batch, self.net.horizon, 4usize);
        // poses are encoded in the map's frame, not in that of the (possibly box-filtered)
        // belief the encoders see
        let (h, w) = self.net.full;
        let n = k * c * t;
        if let Some(s) = starts {
            if s.len() != self.team {
                let team = self.team;
                return Err(Error::invalid("starts", format!("{} start poses for {team} trajectories", s.len())));
            }
            let enc: Vec<f32> = s.iter().cycle().take(k).flat_map(|p| encode_pose(p, w, h)).collect();
            ctx.queue.write_buffer(&self.starts, 0, bytemuck::cast_slice(&enc));
        }
        if opts.guidance_every == 0 {
            return Err(Error::invalid("guidance_every", "must be at least 1"));
        }
        let inpaint = starts.is_some();
        let seed = seed32(opts.seed);
        let steps = self.schedule.steps(opts.sampler);
        let t0 = std::time::Instant::now();
        self.init_op.set_params(ctx, &DiffParams::init(n, c, t, seed, inpaint));
        let mut enc = ctx.device.create_command_encoder(&Default::default());
        self.diff.record(&mut enc, &self.init_op);
        ctx.queue.submit([enc.finish()]);
        let banded = self.vis[0].n_bands() > 1;
        // bytes of one team's poses (vec4 each)
        let team_bytes = (self.team * t * 16) as u64;
        let mut guided_steps = 0;
        let dummy_grad: [f32; 0] = [];
        for (i, coefs) in steps.iter().enumerate() {
            let guided = opts.guidance_scale != 0.0 && i % opts.guidance_every == 0;
            guided_steps += guided as usize;
            let inputs = StepInputs {
                coefs: *coefs,
                seed,
                stream: i as u32 + 1,
                noise: coefs.sigma > 0.0,
                starts: None,
                guidance: if guided {
                    Some((&dummy_grad, opts.guidance_weight.factor(opts.guidance_scale, i, coefs, &self.schedule)))
                } else {
                    None
                },
                smooth: opts.smooth_scale,
                width: w as f64,
                height: h as f64,
            };
            self.net.set_step(coefs.t)?;
            self.step_op.set_params(ctx, &DiffParams::step(n, c, t, &inputs, inpaint));
            if guided {
                self.poses_op.set_params(ctx, &DiffParams::poses(k * t, c, t, coefs, w as f64, h as f64));
            }
            let mut enc = ctx.device.create_command_encoder(&Default::default());
            self.net.record(&self.kernels, &mut enc);
            if guided {
                self.diff.record(&mut enc, &self.poses_op);
                if let Some((poses, _)) = &self.grouped {
                    // raw poses sit after the K T prepared ones, in both layouts
                    let raw = (k * t * 16) as u64;
                    for (g, v) in self.vis.iter().enumerate() {
                        enc.copy_buffer_to_buffer(
                            poses,
                            raw + g as u64 * team_bytes,
                            v.pose_buffer(),
                            team_bytes,
                            team_bytes,
                        );
                    }
                }
                if !banded {
                    self.vis.iter().for_each(|v| _ = v.record_gradient(&self.vis_kernels, &mut enc));
                }
            }
            if guided && banded {
                // maps beyond one binding: the banded visibility path reads back its sums
                ctx.queue.submit([enc.finish()]);
                for v in &self.vis {
                    v.execute(
                        ctx,
                        &self.vis_kernels,
                        VisRequest { gradient: true, union_map: false, traj_maps: false },
                    )?;
                }
                enc = ctx.device.create_command_encoder(&Default::default());
            }
            if let (true, Some((_, grads))) = (guided, &self.grouped) {
                for (g, v) in self.vis.iter().enumerate() {
                    enc.copy_buffer_to_buffer(v.grad_buffer(), 0, grads, g as u64 * team_bytes, team_bytes);
                }
            }
            self.diff.record(&mut enc, &self.step_op);
            enc.copy_buffer_to_buffer(&self.x_next, 0, &self.net.x, 0, (n * 4) as u64);
            ctx.queue.submit([enc.finish()]);
            if let Some(p) = progress {
                p.inc(1);
            }
        }
        let x = download(ctx, &self.net.x, n)?;
        ctx.check()?;
        let sample_s = t0.elapsed().as_secs_f64();
        let trajectories = (0..k)
            .map(|b| {
                let poses = (0..t)
                    .map(|ti| {
                        let ch = |cc: usize| x[(b * c + cc) * t + ti];
                        decode_pose([ch(0), ch(1), ch(2), ch(3)], w, h)
                    })
                    .collect();
                Trajectory { id: b as u32, poses }
            })
            .collect();
        Ok((
            TrajectorySet { trajectories },
            PlanTiming { encode_s: 0.0, sample_s, total_s: 0.0, steps: steps.len(), guided_steps },
        ))
    }
}

/// The same sampling loop on the CPU: candle network, the f64 twins of the sampler kernels
/// and of the visibility gradient. Runs at most `max_steps` steps (all when None) and returns
/// the wall time and the number of steps done; the CPU baseline of `bench plan`.
pub fn sample_cpu(
    reference: &crate::model::unet::candle::CandleUnet,
    belief: &BeliefMap,
    starts: &[Pose],
    opts: &SampleOpts,
    max_steps: Option<usize>,
) -> Result<(f64, usize)> {
    let (k, t, c) = (starts.len(), opts.horizon, 4usize);
    let (h, w) = (belief.height, belief.width);
    let t0 = std::time::Instant::now();
    let enc = reference.encode(&belief.weights(), h, w)?;
    let schedule = Schedule::of(&reference.config);
    let steps = schedule.steps(opts.sampler);
    let seed = seed32(opts.seed);
    let st: Vec<f32> = starts.iter().flat_map(|p| encode_pose(p, w, h)).collect();
    let n = k * c * t;
    let mut x: Vec<f32> = (0..n)
        .map(|i| if i % t == 0 { st[(i / (c * t)) * c + (i / t) % c] } else { gauss(seed, 0, i as u32) as f32 })
        .collect();
    let limit = max_steps.unwrap_or(steps.len()).min(steps.len());
    for (i, coefs) in steps.iter().take(limit).enumerate() {
        let eps_tm =
            reference.step(&crate::model::unet::gpu::to_time_major(&x, k, t, c), k, t, coefs.t as f32, &enc)?;
        let eps = crate::model::unet::gpu::to_channels_first(&eps_tm, k, t, c);
        let guided = opts.guidance_scale != 0.0 && i % opts.guidance_every == 0;
        let grad: Vec<f32> = if guided {
            let poses = poses_cpu(&x, &eps, k, c, t, coefs, w as f64, h as f64);
            let trajs: Vec<Vec<Pose>> = (0..k)
                .map(|b| {
                    (0..t)
                        .map(|ti| {
                            let p = poses[b * t + ti];
                            Pose::new(p[0], p[1], p[2])
                        })
                        .collect()
                })
                .collect();
            let fwd = crate::reference::visibility::forward(belief, &trajs, &opts.sensor);
            let g = crate::reference::visibility::gradient(belief, &trajs, &opts.sensor, &fwd);
            g.iter().flat_map(|v| [v[0] as f32, v[1] as f32, v[2] as f32, 0.0]).collect()
        } else {
            Vec::new()
        };
        let inputs = StepInputs {
            coefs: *coefs,
            seed,
            stream: i as u32 + 1,
            noise: coefs.sigma > 0.0,
            starts: Some(&st),
            guidance: if guided {
                Some((&grad, opts.guidance_weight.factor(opts.guidance_scale, i, coefs, &schedule)))
            } else {
                None
            },
            smooth: opts.smooth_scale,
            width: w as f64,
            height: h as f64,
        };
        x = step_cpu(&x, &eps, k, c, t, &inputs).into_iter().map(|v| v as f32).collect();
    }
    Ok((t0.elapsed().as_secs_f64(), limit))
}
