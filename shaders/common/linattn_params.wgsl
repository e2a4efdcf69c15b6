// The parameters of the linear-attention kernels (nn_linattn, nn_linattn_sg).
// keep in sync with LinAttnParams in src/kernels/nn/params.rs
struct LinAttnParams {
    batch: u32,
    heads: u32,
    dh: u32,
    t: u32,
    scale: f32,
    _pad0: u32,
    _pad1: u32,
    _pad2: u32,
}

@group(0) @binding(0) var<uniform> prm: LinAttnParams;
