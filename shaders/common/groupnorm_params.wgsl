// The parameters of the GroupNorm kernels (nn_groupnorm, nn_groupnorm_rows) and their
// shared output pass (groupnorm_out.wgsl).
#import flags

// keep in sync with GroupNormParams in src/kernels/nn/params.rs
struct GroupNormParams {
    batch: u32,
    c: u32,
    t: u32,
    groups: u32,
    eps: f32,
    flags: u32,
    tb_off: u32,
    tb_sb: u32,
    film_off: u32,
    film_sb: u32,
    _pad0: u32,
    _pad1: u32,
}

@group(0) @binding(0) var<uniform> prm: GroupNormParams;
