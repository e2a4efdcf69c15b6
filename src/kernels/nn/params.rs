//! The parameter struct of each network kernel, the `#[repr(C)]` twin of the WGSL struct of
//! the same name (build.rs takes each WGSL struct's size from naga; the test below compares).
//! Sizes and counts are u32 in the shaders: [`u`] converts.

use bytemuck::{Pod, Zeroable};

/// A size or count as the shaders take it; panics only on a programming error (sizes are
/// checked against the adapter's limits before anything is recorded).
pub fn u(v: usize) -> u32 {
    u32::try_from(v).expect("kernel parameter fits u32")
}

/// Keep in sync with `GemmParams` in shaders/common/gemm_direct.wgsl.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, Pod, Zeroable)]
pub struct GemmParams {
    pub m: u32,
    pub n: u32,
    pub kd: u32,
    pub m4: u32,
    pub n4: u32,
    pub t: u32,
    pub y_sb: u32,
    pub y_st: u32,
    pub y_so: u32,
    pub y_off: u32,
    pub flags: u32,
    pub a_z: u32,
    pub b_z: u32,
    pub y_z: u32,
    pub _pad0: u32,
    pub _pad1: u32,
}

/// Keep in sync with `LinearParams` in shaders/nn_linear.wgsl.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, Pod, Zeroable)]
pub struct LinearParams {
    pub n: u32,
    pub inputs: u32,
    pub outputs: u32,
    pub t: u32,
    pub x_sb: u32,
    pub x_st: u32,
    pub x_si: u32,
    pub y_sb: u32,
    pub y_st: u32,
    pub y_so: u32,
    pub flags: u32,
    pub y_off: u32,
}

/// Keep in sync with `Conv1dParams` in shaders/nn_conv1d.wgsl.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, Pod, Zeroable)]
pub struct Conv1dParams {
    pub batch: u32,
    pub c1: u32,
    pub c2: u32,
    pub cout: u32,
    pub tin: u32,
    pub tout: u32,
    pub k: u32,
    pub stride: u32,
    pub pad: u32,
    pub flags: u32,
    pub _pad0: u32,
    pub _pad1: u32,
}

/// Keep in sync with `Im2colParams` in shaders/common/im2col_params.wgsl.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, Pod, Zeroable)]
pub struct Im2colParams {
    pub mode: u32,
    pub n4: u32,
    pub kd: u32,
    pub n: u32,
    pub c1: u32,
    pub c2: u32,
    pub tin: u32,
    pub tout: u32,
    pub k: u32,
    pub stride: u32,
    pub pad: u32,
    pub transposed: u32,
    pub lin_t: u32,
    pub lin_sb: u32,
    pub lin_st: u32,
    pub lin_si: u32,
    pub lin_mish: u32,
    pub img_h: u32,
    pub img_w: u32,
    pub img_wo: u32,
    pub patch_c: u32,
    pub patch_s: u32,
    pub patch_p: u32,
    pub _pad0: u32,
}

/// Keep in sync with `WinoInParams` in shaders/common/wino_in.wgsl.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, Pod, Zeroable)]
pub struct WinoInParams {
    pub ncols: u32,
    pub kd: u32,
    pub point_stride: u32,
    pub c1: u32,
    pub c2: u32,
    pub t: u32,
    pub tiles: u32,
    pub quads: u32,
}

/// Keep in sync with `WinoOutParams` in shaders/common/wino_out.wgsl.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, Pod, Zeroable)]
pub struct WinoOutParams {
    pub cout: u32,
    pub ncols: u32,
    pub tiles: u32,
    pub t: u32,
    pub flags: u32,
    pub quads: u32,
    pub _pad0: u32,
    pub _pad1: u32,
}

/// Keep in sync with `GroupNormParams` in shaders/common/groupnorm_params.wgsl.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, Pod, Zeroable)]
pub struct GroupNormParams {
    pub batch: u32,
    pub c: u32,
    pub t: u32,
    pub groups: u32,
    pub eps: f32,
    pub flags: u32,
    pub tb_off: u32,
    pub tb_sb: u32,
    pub film_off: u32,
    pub film_sb: u32,
    pub _pad0: u32,
    pub _pad1: u32,
}

/// Keep in sync with `LayerNormParams` in shaders/nn_layernorm.wgsl.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, Pod, Zeroable)]
pub struct LayerNormParams {
    pub batch: u32,
    pub c: u32,
    pub t: u32,
    pub eps: f32,
}

/// Keep in sync with `AttnRowsParams` in shaders/common/attn_rows.wgsl.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, Pod, Zeroable)]
pub struct AttnRowsParams {
    pub rows: u32,
    pub keys: u32,
    pub heads: u32,
    pub dh: u32,
    pub scale: f32,
    pub q_stride: u32,
    pub kv_stride: u32,
    pub k_off: u32,
    pub v_off: u32,
    pub seq: u32,
    pub kv_per_batch: u32,
    pub causal: u32,
}

/// Keep in sync with `LinAttnParams` in shaders/common/linattn_params.wgsl.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, Pod, Zeroable)]
pub struct LinAttnParams {
    pub batch: u32,
    pub heads: u32,
    pub dh: u32,
    pub t: u32,
    pub scale: f32,
    pub _pad0: u32,
    pub _pad1: u32,
    pub _pad2: u32,
}

/// Keep in sync with `XAttnParams` in shaders/nn_xattn.wgsl.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, Pod, Zeroable)]
pub struct XAttnParams {
    pub rows: u32,
    pub keys: u32,
    pub heads: u32,
    pub dh: u32,
    pub scale: f32,
    pub _pad0: u32,
    pub _pad1: u32,
    pub _pad2: u32,
}

/// Keep in sync with `MhaParams` in shaders/nn_mha.wgsl.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, Pod, Zeroable)]
pub struct MhaParams {
    pub rows: u32,
    pub l: u32,
    pub heads: u32,
    pub dh: u32,
    pub scale: f32,
    pub causal: u32,
    pub _pad0: u32,
    pub _pad1: u32,
}

/// Keep in sync with `Conv2dParams` in shaders/nn_conv2d.wgsl.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, Pod, Zeroable)]
pub struct Conv2dParams {
    pub batch: u32,
    pub cin: u32,
    pub h: u32,
    pub w: u32,
    pub cout: u32,
    pub ho: u32,
    pub wo: u32,
    pub _pad0: u32,
}

/// Keep in sync with `PoolParams` in shaders/nn_pool.wgsl.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, Pod, Zeroable)]
pub struct PoolParams {
    pub batch: u32,
    pub c: u32,
    pub h: u32,
    pub w: u32,
    pub g: u32,
    pub tokens: u32,
    pub _pad0: u32,
    pub _pad1: u32,
}

/// Keep in sync with `TimeEmbParams` in shaders/nn_timeemb.wgsl.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, Pod, Zeroable)]
pub struct TimeEmbParams {
    pub batch: u32,
    pub dim: u32,
    pub k0: f32,
    pub dk: f32,
}

/// Keep in sync with `EmbedParams` in shaders/nn_embed.wgsl.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, Pod, Zeroable)]
pub struct EmbedParams {
    pub batch: u32,
    pub l: u32,
    pub d: u32,
    pub mode: u32,
}

/// Keep in sync with `GatherParams` in shaders/nn_gather.wgsl.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, Pod, Zeroable)]
pub struct GatherParams {
    pub rows: u32,
    pub d: u32,
    pub _pad0: u32,
    pub _pad1: u32,
}

/// Keep in sync with `CropsParams` in shaders/nn_crops.wgsl.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, Pod, Zeroable)]
pub struct CropsParams {
    pub batch: u32,
    pub h: u32,
    pub w: u32,
    pub win: u32,
    pub s: u32,
    pub _pad0: u32,
    pub _pad1: u32,
    pub _pad2: u32,
}

/// Keep in sync with `PoseFeatParams` in shaders/nn_posefeat.wgsl.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, Pod, Zeroable)]
pub struct PoseFeatParams {
    pub batch: u32,
    pub t: u32,
    pub c: u32,
    pub f: u32,
    pub gh: u32,
    pub gw: u32,
    pub _pad0: u32,
    pub _pad1: u32,
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::gpu::shaders::struct_sizes as wgsl;

    #[test]
    fn parameter_structs_match_the_shaders() {
        assert_eq!(std::mem::size_of::<GemmParams>(), wgsl::GemmParams, "GemmParams");
        assert_eq!(std::mem::size_of::<LinearParams>(), wgsl::LinearParams, "LinearParams");
        assert_eq!(std::mem::size_of::<Conv1dParams>(), wgsl::Conv1dParams, "Conv1dParams");
        assert_eq!(std::mem::size_of::<Im2colParams>(), wgsl::Im2colParams, "Im2colParams");
        assert_eq!(std::mem::size_of::<WinoInParams>(), wgsl::WinoInParams, "WinoInParams");
        assert_eq!(std::mem::size_of::<WinoOutParams>(), wgsl::WinoOutParams, "WinoOutParams");
        assert_eq!(std::mem::size_of::<GroupNormParams>(), wgsl::GroupNormParams, "GroupNormParams");
        assert_eq!(std::mem::size_of::<LayerNormParams>(), wgsl::LayerNormParams, "LayerNormParams");
        assert_eq!(std::mem::size_of::<AttnRowsParams>(), wgsl::AttnRowsParams, "AttnRowsParams");
        assert_eq!(std::mem::size_of::<LinAttnParams>(), wgsl::LinAttnParams, "LinAttnParams");
        assert_eq!(std::mem::size_of::<XAttnParams>(), wgsl::XAttnParams, "XAttnParams");
        assert_eq!(std::mem::size_of::<MhaParams>(), wgsl::MhaParams, "MhaParams");
        assert_eq!(std::mem::size_of::<Conv2dParams>(), wgsl::Conv2dParams, "Conv2dParams");
        assert_eq!(std::mem::size_of::<PoolParams>(), wgsl::PoolParams, "PoolParams");
        assert_eq!(std::mem::size_of::<TimeEmbParams>(), wgsl::TimeEmbParams, "TimeEmbParams");
        assert_eq!(std::mem::size_of::<EmbedParams>(), wgsl::EmbedParams, "EmbedParams");
        assert_eq!(std::mem::size_of::<GatherParams>(), wgsl::GatherParams, "GatherParams");
        assert_eq!(std::mem::size_of::<CropsParams>(), wgsl::CropsParams, "CropsParams");
        assert_eq!(std::mem::size_of::<PoseFeatParams>(), wgsl::PoseFeatParams, "PoseFeatParams");
    }
}
