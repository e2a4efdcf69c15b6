//! Rust side of the network kernels (shaders/nn_*.wgsl): one bind group layout for all of them
//! (a parameter struct per kernel family, [`params`], six inputs and one output), a recorded
//! list of dispatches ([`Graph`]) that replays with one compute pass, and the layer builder.

pub mod builder;
pub mod params;
pub mod winograd;

use crate::error::{Error, Result};
use crate::gpu::{storage_buffer, GpuContext};
use crate::named::Named;

/// Kernels of the family, in the order of [`NnKernels::pipelines`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Kernel {
    Conv1d,
    Linear,
    GroupNorm,
    GroupNormRows,
    LayerNorm,
    LinAttn,
    LinAttnSg,
    CrossAttn,
    AttnRows,
    AttnRowsSg,
    Conv2d,
    Pool,
    TimeEmb,
    Gemm,
    GemmSg,
    Im2col,
    Im2colConv,
    WinoIn,
    WinoOut,
    WinoIn3,
    WinoOut3,
    Embed,
    Mha,
    Gather,
    Crops,
    SimStep,
    DiffInit,
    DiffStep,
    DiffPoses,
    PoseFeat,
}

const KERNELS: [(Kernel, &str); 30] = [
    (Kernel::Conv1d, "nn_conv1d"),
    (Kernel::Linear, "nn_linear"),
    (Kernel::GroupNorm, "nn_groupnorm"),
    (Kernel::GroupNormRows, "nn_groupnorm_rows"),
    (Kernel::LayerNorm, "nn_layernorm"),
    (Kernel::LinAttn, "nn_linattn"),
    (Kernel::LinAttnSg, "nn_linattn_sg"),
    (Kernel::CrossAttn, "nn_xattn"),
    (Kernel::AttnRows, "nn_attn_rows"),
    (Kernel::AttnRowsSg, "nn_attn_rows_sg"),
    (Kernel::Conv2d, "nn_conv2d"),
    (Kernel::Pool, "nn_pool"),
    (Kernel::TimeEmb, "nn_timeemb"),
    (Kernel::Gemm, "nn_gemm"),
    (Kernel::GemmSg, "nn_gemm_sg"),
    (Kernel::Im2col, "nn_im2col"),
    (Kernel::Im2colConv, "nn_im2col_conv"),
    (Kernel::WinoIn, "nn_wino_in"),
    (Kernel::WinoOut, "nn_wino_out"),
    (Kernel::WinoIn3, "nn_wino3_in"),
    (Kernel::WinoOut3, "nn_wino3_out"),
    (Kernel::Embed, "nn_embed"),
    (Kernel::Mha, "nn_mha"),
    (Kernel::Gather, "nn_gather"),
    (Kernel::Crops, "nn_crops"),
    (Kernel::SimStep, "sim_step"),
    (Kernel::DiffInit, "diff_init"),
    (Kernel::DiffStep, "diff_step"),
    (Kernel::DiffPoses, "diff_poses"),
    (Kernel::PoseFeat, "nn_posefeat"),
];

impl Kernel {
    /// The kernel of this name (its Debug name, any case: `GemmSg`, `groupnormrows`).
    pub fn from_name(name: &str) -> Option<Kernel> {
        KERNELS.iter().map(|(k, _)| *k).find(|k| format!("{k:?}").eq_ignore_ascii_case(name))
    }

    /// Every kernel's Debug name, for messages.
    pub fn names() -> Vec<String> {
        KERNELS.iter().map(|(k, _)| format!("{k:?}")).collect()
    }

    /// Workgroups of this kernel's 1-D grid of `invocations` invocations: its shader's
    /// workgroup size `WG`, read from the shader (build.rs), not kept here.
    pub fn groups(self, invocations: usize) -> u32 {
        use crate::gpu::shaders::consts as c;
        let wg = match self {
            Kernel::DiffInit => c::diff_init::WG,
            Kernel::DiffPoses => c::diff_poses::WG,
            Kernel::DiffStep => c::diff_step::WG,
            Kernel::Im2col => c::nn_im2col::WG,
            Kernel::Im2colConv => c::nn_im2col_conv::WG,
            Kernel::GroupNormRows => c::nn_groupnorm_rows::WG,
            Kernel::LayerNorm => c::nn_layernorm::WG,
            Kernel::Conv2d => c::nn_conv2d::WG,
            Kernel::Pool => c::nn_pool::WG,
            Kernel::AttnRows => c::nn_attn_rows::WG,
            Kernel::AttnRowsSg => c::nn_attn_rows_sg::WG,
            Kernel::TimeEmb => c::nn_timeemb::WG,
            Kernel::Embed => c::nn_embed::WG,
            Kernel::Gather => c::nn_gather::WG,
            Kernel::PoseFeat => c::nn_posefeat::WG,
            Kernel::Crops => c::nn_crops::WG,
            Kernel::SimStep => c::sim_step::WG,
            _ => panic!("{self:?} is not dispatched over a 1-D grid of invocations"),
        };
        crate::gpu::workgroups(invocations, wg)
    }

    /// Workgroups of a kernel that numbers its invocations (wg.y nwg.x + wg.x) WG + local
    /// index (the Winograd transforms): up to 65535 a row, in as many rows as it takes.
    pub fn grid(self, invocations: usize) -> [u32; 3] {
        use crate::gpu::shaders::consts as c;
        let wg = match self {
            Kernel::WinoIn | Kernel::WinoIn3 | Kernel::WinoOut | Kernel::WinoOut3 => c::grid2d::WG,
            _ => panic!("{self:?} is not dispatched over a numbered 2-D grid"),
        };
        let groups = invocations.div_ceil(wg as usize).max(1);
        let x = groups.min(65535);
        [x as u32, u32::try_from(groups.div_ceil(x)).expect("workgroup rows fit u32"), 1]
    }
}

/// Most loop iterations one invocation of a barrier-free CPU-adapter kernel (nn_attn_rows,
/// nn_groupnorm_rows) may run: llvmpipe silently ends an invocation's loops after 65535 in all,
/// so the callers pick the workgroup kernels beyond this.
pub const LOOP_BUDGET: usize = 60_000;

/// How convolutions and linear layers run: `Tiled` GEMM tiles in workgroup memory (GPUs), or
/// `Direct`: an im2col pass then barrier-free 4 x 4 register blocks (CPU adapters such as
/// llvmpipe, where barriers are expensive). The CLI's `DIFFIPPO_GEMM=tiled|direct` overrides
/// the adapter's choice.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum GemmPath {
    Tiled,
    Direct,
}

pub const GEMM_ENV: &str = "DIFFIPPO_GEMM";

impl GemmPath {
    /// The path for `ctx`'s adapter.
    pub fn for_adapter(ctx: &GpuContext) -> Self {
        if ctx.info.device_type == wgpu::DeviceType::Cpu {
            GemmPath::Direct
        } else {
            GemmPath::Tiled
        }
    }
}

/// The names `DIFFIPPO_GEMM` and `bench unet --against gemm=` take.
impl Named for GemmPath {
    const NAMES: &'static [(&'static str, Self)] = &[("tiled", GemmPath::Tiled), ("direct", GemmPath::Direct)];
}

/// The value a setting `name` (e.g. an environment variable) names if it is given and not
/// empty, or an error naming the setting and the values it takes.
pub fn parse_setting<T: Named>(name: &str, value: Option<std::ffi::OsString>) -> Result<Option<T>> {
    let Some(v) = value.filter(|v| !v.is_empty()) else { return Ok(None) };
    let bad = || Error::invalid(name, format!("{v:?} is not one of {}", T::names()));
    v.to_str().and_then(T::parse).map(Some).ok_or_else(bad)
}

/// The kernels and their shared layout; each pipeline is compiled the first time a graph
/// records a dispatch of it.
pub struct NnKernels {
    pub layout: wgpu::BindGroupLayout,
    device: wgpu::Device,
    pipelines: Vec<std::sync::OnceLock<wgpu::ComputePipeline>>,
    pub gemm: GemmPath,
    /// The direct path uses nn_gemm_sg, nn_attn_rows_sg and nn_linattn_sg (subgroups of exactly
    /// 8 lanes).
    pub subgroups: bool,
    /// Where the direct path runs the block convolutions by Winograd, and with which tile.
    pub winograd: Winograd,
}

/// The choices [`NnKernels`] are built with; the default is the adapter's best.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct NnOptions {
    /// The GEMM path (None: the adapter's, [`GemmPath::for_adapter`]).
    pub gemm: Option<GemmPath>,
    pub winograd: Winograd,
    /// Use the 8-lane subgroup kernels where the adapter has them.
    pub subgroups: bool,
}

impl Default for NnOptions {
    fn default() -> Self {
        NnOptions { gemm: None, winograd: Winograd::Auto, subgroups: true }
    }
}

impl NnOptions {
    /// The options the settings `DIFFIPPO_GEMM` and `DIFFIPPO_WINOGRAD` name (unset or empty:
    /// the defaults); an unknown value is an error naming the setting and the values it takes.
    pub fn from_settings(gemm: Option<std::ffi::OsString>, winograd: Option<std::ffi::OsString>) -> Result<Self> {
        Ok(NnOptions {
            gemm: parse_setting(GEMM_ENV, gemm)?,
            winograd: parse_setting(WINOGRAD_ENV, winograd)?.unwrap_or(Winograd::Auto),
            ..Default::default()
        })
    }
}

impl crate::gpu::KernelSet for NnKernels {
    type Options = NnOptions;

    fn build(ctx: &GpuContext, options: &NnOptions) -> Result<Self> {
        let k = Self::with_subgroups(ctx, options.subgroups)?;
        Ok(NnKernels { gemm: options.gemm.unwrap_or(k.gemm), winograd: options.winograd, ..k })
    }
}

/// Which block convolutions (Conv1d K 5, stride 1, pad 2) the direct path runs by Winograd
/// (src/kernels/nn/winograd.rs): `Auto` those where it does less GEMM work than im2col, by the
/// tile that fills panels best ([`winograd::choose`]; not at small batches of short
/// sequences); `Always` all, by the best tile; `Never` none; `F4` / `F3` all, by that tile
/// (tests run each). The CLI's `DIFFIPPO_WINOGRAD=auto|always|never|f4|f3` overrides the choice.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Winograd {
    Auto,
    Always,
    Never,
    F4,
    F3,
}

pub const WINOGRAD_ENV: &str = "DIFFIPPO_WINOGRAD";

impl Winograd {
    /// The tile a block convolution over `t` steps of a batch of `batch` runs by, if any.
    pub fn tile(self, batch: usize, t: usize) -> Option<winograd::Tile> {
        use winograd::{best, choose, Tile};
        match self {
            Winograd::Auto => choose(batch, t),
            Winograd::Always => Some(best(batch, t)),
            Winograd::Never => None,
            Winograd::F4 => Some(Tile::F4),
            Winograd::F3 => Some(Tile::F3),
        }
    }
}

/// The names `DIFFIPPO_WINOGRAD` and `bench unet --against winograd=` take.
impl Named for Winograd {
    const NAMES: &'static [(&'static str, Self)] = &[
        ("auto", Winograd::Auto),
        ("always", Winograd::Always),
        ("never", Winograd::Never),
        ("f4", Winograd::F4),
        ("f3", Winograd::F3),
    ];
}

impl NnKernels {
    pub fn new(ctx: &GpuContext) -> Result<Self> {
        Self::with_subgroups(ctx, true)
    }

    /// The kernels, with the 8-lane subgroup variants (nn_gemm_sg, nn_attn_rows_sg) where
    /// `allow` and the adapter has them, else their plain twins (tests run both).
    pub fn with_subgroups(ctx: &GpuContext, allow: bool) -> Result<Self> {
        let storage = |binding: u32, read_only: bool| wgpu::BindGroupLayoutEntry {
            binding,
            visibility: wgpu::ShaderStages::COMPUTE,
            ty: wgpu::BindingType::Buffer {
                ty: wgpu::BufferBindingType::Storage { read_only },
                has_dynamic_offset: false,
                min_binding_size: None,
            },
            count: None,
        };
        let mut entries = vec![wgpu::BindGroupLayoutEntry {
            binding: 0,
            visibility: wgpu::ShaderStages::COMPUTE,
            ty: wgpu::BindingType::Buffer {
                ty: wgpu::BufferBindingType::Uniform,
                has_dynamic_offset: false,
                min_binding_size: None,
            },
            count: None,
        }];
        entries.extend((1..7).map(|b| storage(b, true)));
        entries.push(storage(7, false));
        let layout = ctx
            .device
            .create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor { label: Some("nn"), entries: &entries });
        // nn_gemm_sg, nn_attn_rows_sg and nn_linattn_sg broadcast from constant lanes 0..7 to the
        // lanes of one block, so they need subgroups of exactly 8 lanes (llvmpipe on AVX2).
        let sg = allow
            && ctx.device.features().contains(wgpu::Features::SUBGROUP)
            && ctx.info.subgroup_min_size == 8
            && ctx.info.subgroup_max_size == 8;
        Ok(NnKernels {
            layout,
            device: ctx.device.clone(),
            pipelines: KERNELS.iter().map(|_| Default::default()).collect(),
            gemm: GemmPath::for_adapter(ctx),
            subgroups: sg,
            winograd: Winograd::Auto,
        })
    }

    /// The same kernels with the GEMM path forced (tests run both).
    pub fn with_gemm(mut self, gemm: GemmPath) -> Self {
        self.gemm = gemm;
        self
    }

    /// The pipeline of `k`, compiled on first use.
    pub fn pipeline(&self, k: Kernel) -> &wgpu::ComputePipeline {
        let i = KERNELS.iter().position(|(x, _)| *x == k).expect("every kernel is listed");
        self.pipelines[i].get_or_init(|| {
            // without subgroups the plain kernels stand in for the subgroup ones
            let name = match k {
                Kernel::GemmSg if !self.subgroups => "nn_gemm",
                Kernel::AttnRowsSg if !self.subgroups => "nn_attn_rows",
                Kernel::LinAttnSg if !self.subgroups => "nn_linattn",
                _ => KERNELS[i].1,
            };
            crate::gpu::compile(&self.device, name, &self.layout)
        })
    }
}

/// Buffer slots of a dispatch: src, src2, wt, bias, res, extra (read) and dst (written).
#[derive(Default, Clone, Copy)]
pub struct Slots<'a> {
    pub src: Option<&'a wgpu::Buffer>,
    pub src2: Option<&'a wgpu::Buffer>,
    pub wt: Option<&'a wgpu::Buffer>,
    pub bias: Option<&'a wgpu::Buffer>,
    pub res: Option<&'a wgpu::Buffer>,
    pub extra: Option<&'a wgpu::Buffer>,
}

impl<'a> Slots<'a> {
    /// nn_crops: the RGB `image` and the windows' `origins`.
    pub fn crops(image: &'a wgpu::Buffer, origins: &'a wgpu::Buffer) -> Self {
        Slots { src: Some(image), wt: Some(origins), ..Default::default() }
    }

    /// nn_posefeat: the `sample` (B, C, T) and the pose-feature `planes`.
    pub fn pose_features(sample: &'a wgpu::Buffer, planes: &'a wgpu::Buffer) -> Self {
        Slots { src: Some(sample), wt: Some(planes), ..Default::default() }
    }

    /// nn_gather: the `rows` and the `indices` of those to pick.
    pub fn gather(rows: &'a wgpu::Buffer, indices: &'a wgpu::Buffer) -> Self {
        Slots { src: Some(rows), wt: Some(indices), ..Default::default() }
    }

    /// nn_embed: the `input` (patch rows or token ids), the embedding `table` and the
    /// `positions`.
    pub fn embed(input: &'a wgpu::Buffer, table: &'a wgpu::Buffer, positions: &'a wgpu::Buffer) -> Self {
        Slots { src: Some(input), wt: Some(table), bias: Some(positions), ..Default::default() }
    }
}

/// One recorded dispatch.
pub struct Op {
    pub kernel: Kernel,
    pub label: String,
    pub params: wgpu::Buffer,
    pub bind: wgpu::BindGroup,
    pub groups: [u32; 3],
    /// The buffer it writes (tests read intermediate results through it).
    pub dst: wgpu::Buffer,
}

/// A list of dispatches over buffers that live as long as the graph.
pub struct Graph {
    pub ops: Vec<Op>,
    dummy: wgpu::Buffer,
}

impl Graph {
    pub fn new(ctx: &GpuContext) -> Self {
        Graph { ops: Vec::new(), dummy: storage_buffer(ctx, "nn dummy", 16) }
    }

    /// Records `kernel` with its `params` (the kernel's struct of [`params`]) over `groups`
    /// workgroups writing `dst`.
    #[allow(clippy::too_many_arguments)]
    pub fn push<P: bytemuck::Pod>(
        &mut self,
        ctx: &GpuContext,
        kernels: &NnKernels,
        kernel: Kernel,
        label: &str,
        params: P,
        slots: Slots,
        dst: &wgpu::Buffer,
        groups: [u32; 3],
    ) -> usize {
        let bytes = bytemuck::bytes_of(&params);
        let params = ctx.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some(label),
            size: bytes.len() as u64,
            usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        ctx.queue.write_buffer(&params, 0, bytes);
        let d = &self.dummy;
        let bufs = [
            slots.src.unwrap_or(d),
            slots.src2.unwrap_or(d),
            slots.wt.unwrap_or(d),
            slots.bias.unwrap_or(d),
            slots.res.unwrap_or(d),
            slots.extra.unwrap_or(d),
            dst,
        ];
        let mut entries = vec![wgpu::BindGroupEntry { binding: 0, resource: params.as_entire_binding() }];
        entries.extend(
            bufs.iter()
                .enumerate()
                .map(|(i, b)| wgpu::BindGroupEntry { binding: i as u32 + 1, resource: b.as_entire_binding() }),
        );
        let bind = ctx.device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some(label),
            layout: &kernels.layout,
            entries: &entries,
        });
        // compiled here, while the graph is built, rather than in a timed replay
        kernels.pipeline(kernel);
        self.ops.push(Op { kernel, label: label.to_string(), params, bind, groups, dst: dst.clone() });
        self.ops.len() - 1
    }

    /// Records ops `range` into one compute pass of `enc`.
    pub fn record(&self, kernels: &NnKernels, enc: &mut wgpu::CommandEncoder, range: std::ops::Range<usize>) {
        record_ops(kernels, enc, &self.ops[range]);
    }
}

/// Records `ops` (of any graphs, in this order) into one compute pass of `enc`.
pub fn record_ops<'a>(kernels: &NnKernels, enc: &mut wgpu::CommandEncoder, ops: impl IntoIterator<Item = &'a Op>) {
    let mut pass = enc.begin_compute_pass(&wgpu::ComputePassDescriptor { label: Some("nn"), timestamp_writes: None });
    for op in ops {
        pass.set_pipeline(kernels.pipeline(op.kernel));
        pass.set_bind_group(0, &op.bind, &[]);
        let [x, y, z] = op.groups;
        pass.dispatch_workgroups(x, y, z);
    }
}

impl Graph {
    /// Runs every op alone (one submit each, waiting after each) and returns its wall time in
    /// ms, for `bench unet --profile`.
    pub fn profile(&self, ctx: &GpuContext, kernels: &NnKernels) -> Result<Vec<(String, Kernel, f64)>> {
        let mut out = Vec::new();
        ctx.wait()?;
        for i in 0..self.ops.len() {
            let t0 = std::time::Instant::now();
            let mut enc = ctx.device.create_command_encoder(&Default::default());
            self.record(kernels, &mut enc, i..i + 1);
            ctx.queue.submit([enc.finish()]);
            ctx.wait()?;
            out.push((self.ops[i].label.clone(), self.ops[i].kernel, t0.elapsed().as_secs_f64() * 1e3));
        }
        Ok(out)
    }
}

/// Workgroups of a GEMM-tiled kernel (TM x TN outputs each, gemm_tile.wgsl) for M x N outputs.
pub fn gemm_groups(m: usize, n: usize) -> [u32; 3] {
    use crate::gpu::shaders::consts::gemm_tile::{TM, TN};
    [n.div_ceil(TN as usize) as u32, m.div_ceil(TM as usize) as u32, 1]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn environment_choices_are_checked() {
        assert_eq!(parse_setting::<GemmPath>("V", None).unwrap(), None);
        assert_eq!(parse_setting::<GemmPath>("V", Some("".into())).unwrap(), None);
        assert_eq!(parse_setting::<GemmPath>("V", Some("direct".into())).unwrap(), Some(GemmPath::Direct));
        assert_eq!(parse_setting::<Winograd>("V", Some("f3".into())).unwrap(), Some(Winograd::F3));
        let err = parse_setting::<GemmPath>("DIFFIPPO_GEMM", Some("fast".into())).unwrap_err().to_string();
        assert!(err.contains("DIFFIPPO_GEMM") && err.contains("fast") && err.contains("tiled, direct"), "{err}");
    }
}
