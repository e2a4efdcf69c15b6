//! The sampler kernels (shaders/diff_*.wgsl): starting noise, the poses of the predicted x0
//! for guidance, and one reverse step. One family: inputs x_t, eps, starts, pose_grad;
//! one output. Their CPU twins are in [`super::sampler`].

use super::sampler::StepInputs;
use super::schedule::StepCoefs;
use crate::error::Result;
use crate::gpu::shaders::consts::diff_bindings::{DIFF_GUIDANCE, DIFF_INPAINT, DIFF_NOISE, DIFF_SMOOTH};
use crate::gpu::shaders::consts::{diff_init, diff_poses, diff_step};
use crate::gpu::{download, scratch, upload, workgroups, Dispatch, Family, GpuContext, KernelSet};

/// The kernels of the family, in the order of their pipelines.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DiffKernel {
    Init = 0,
    Poses = 1,
    Step = 2,
}

impl DiffKernel {
    /// Workgroups for `n` invocations (each shader's `WG`).
    pub fn groups(self, n: usize) -> [u32; 3] {
        let wg = match self {
            DiffKernel::Init => diff_init::WG,
            DiffKernel::Poses => diff_poses::WG,
            DiffKernel::Step => diff_step::WG,
        };
        [workgroups(n, wg), 1, 1]
    }
}

/// Parameters of one sampler dispatch; keep in sync with `DiffParams` in
/// shaders/common/diff_bindings.wgsl.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
pub struct DiffParams {
    pub n: u32,
    pub channels: u32,
    pub horizon: u32,
    pub seed: u32,
    pub stream: u32,
    pub flags: u32,
    pub sqrt_abar: f32,
    pub sqrt_one_minus_abar: f32,
    pub a: f32,
    pub c: f32,
    pub d: f32,
    pub sigma: f32,
    pub scale: f32,
    pub width: f32,
    pub height: f32,
    pub smooth_scale: f32,
}

fn u(v: usize) -> u32 {
    u32::try_from(v).expect("parameter fits u32")
}

impl DiffParams {
    /// diff_init over (B, C, T) = `n` values: noise of stream 0 of `seed`, starts imposed
    /// when `inpaint`.
    pub fn init(n: usize, c: usize, t: usize, seed: u32, inpaint: bool) -> Self {
        let flags = if inpaint { DIFF_INPAINT } else { 0 };
        DiffParams { n: u(n), channels: u(c), horizon: u(t), seed, flags, ..Default::default() }
    }

    /// diff_poses over `poses` = B T poses of a `width` x `height` map at the step's `coefs`.
    pub fn poses(poses: usize, c: usize, t: usize, coefs: &StepCoefs, width: f64, height: f64) -> Self {
        DiffParams {
            n: u(poses),
            channels: u(c),
            horizon: u(t),
            sqrt_abar: coefs.sqrt_abar as f32,
            sqrt_one_minus_abar: coefs.sqrt_one_minus_abar as f32,
            width: width as f32,
            height: height as f32,
            ..Default::default()
        }
    }

    /// diff_step over (B, C, T) = `n` values.
    pub fn step(n: usize, c: usize, t: usize, s: &StepInputs, inpaint: bool) -> Self {
        let k = &s.coefs;
        let flag = |on: bool, f: u32| if on { f } else { 0 };
        DiffParams {
            n: u(n),
            channels: u(c),
            horizon: u(t),
            seed: s.seed,
            stream: s.stream,
            flags: flag(inpaint, DIFF_INPAINT)
                | flag(s.guidance.is_some(), DIFF_GUIDANCE)
                | flag(s.noise, DIFF_NOISE)
                | flag(s.smooth != 0.0, DIFF_SMOOTH),
            sqrt_abar: k.sqrt_abar as f32,
            sqrt_one_minus_abar: k.sqrt_one_minus_abar as f32,
            a: k.a as f32,
            c: k.c as f32,
            d: k.d as f32,
            sigma: k.sigma as f32,
            scale: s.guidance.map_or(0.0, |g| g.1) as f32,
            width: s.width as f32,
            height: s.height as f32,
            smooth_scale: s.smooth as f32,
        }
    }
}

/// The buffers a sampler dispatch reads (None: not read).
#[derive(Default, Clone, Copy)]
pub struct DiffInputs<'a> {
    pub x_t: Option<&'a wgpu::Buffer>,
    pub eps: Option<&'a wgpu::Buffer>,
    pub starts: Option<&'a wgpu::Buffer>,
    pub pose_grad: Option<&'a wgpu::Buffer>,
}

pub struct DiffKernels {
    family: Family,
}

impl KernelSet for DiffKernels {
    type Options = ();

    fn build(ctx: &GpuContext, _: &()) -> Result<Self> {
        let family = ctx.scoped("building the sampler kernels", || {
            Family::new(ctx, "diffusion sampler", 4, &["diff_init", "diff_poses", "diff_step"])
        })?;
        Ok(DiffKernels { family })
    }
}

impl DiffKernels {
    /// A dispatch of `kernel` over `n` invocations writing `out`.
    pub fn dispatch(
        &self,
        ctx: &GpuContext,
        kernel: DiffKernel,
        params: &DiffParams,
        inputs: DiffInputs,
        out: &wgpu::Buffer,
        n: usize,
    ) -> Dispatch {
        let label = match kernel {
            DiffKernel::Init => "diff_init",
            DiffKernel::Poses => "diff_poses",
            DiffKernel::Step => "diff_step",
        };
        let ins = [inputs.x_t, inputs.eps, inputs.starts, inputs.pose_grad];
        self.family.dispatch(ctx, kernel as usize, label, params, &ins, out, kernel.groups(n))
    }

    /// Records `dispatch` into its own compute pass of `enc`.
    pub fn record(&self, enc: &mut wgpu::CommandEncoder, dispatch: &Dispatch) {
        self.family.record(enc, [dispatch]);
    }

    /// Runs `kernel` once on host data over `n` invocations and reads its `out_len` outputs
    /// back (the tests of the kernels against their twins).
    pub fn run_once(
        &self,
        ctx: &GpuContext,
        kernel: DiffKernel,
        params: &DiffParams,
        data: [&[f32]; 4],
        n: usize,
        out_len: usize,
    ) -> Result<Vec<f32>> {
        let bufs: Vec<wgpu::Buffer> = data.iter().map(|d| upload(ctx, "sampler input", d)).collect();
        let out = scratch(ctx, "sampler output", out_len);
        let used = |i: usize| (!data[i].is_empty()).then_some(&bufs[i]);
        let inputs = DiffInputs { x_t: used(0), eps: used(1), starts: used(2), pose_grad: used(3) };
        let d = self.dispatch(ctx, kernel, params, inputs, &out, n);
        ctx.scoped(&format!("{kernel:?} kernel"), || {
            let mut enc = ctx.device.create_command_encoder(&Default::default());
            self.record(&mut enc, &d);
            ctx.queue.submit([enc.finish()]);
        })?;
        download(ctx, &out, out_len)
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn parameters_match_the_shaders() {
        assert_eq!(std::mem::size_of::<super::DiffParams>(), crate::gpu::shaders::struct_sizes::DiffParams);
    }
}
