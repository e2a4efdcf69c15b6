// The parameters of the im2col kernels (nn_im2col, nn_im2col_conv): the B operand's shape
// (N4, Kd, N), then the fields of each mode.
#import flags

// keep in sync with Im2colParams in src/kernels/nn/params.rs
struct Im2colParams {
    mode: u32,
    n4: u32,
    kd: u32,
    n: u32,
    c1: u32,
    c2: u32,
    tin: u32,
    tout: u32,
    k: u32,
    stride: u32,
    pad: u32,
    transposed: u32,
    lin_t: u32,
    lin_sb: u32,
    lin_st: u32,
    lin_si: u32,
    lin_mish: u32,
    img_h: u32,
    img_w: u32,
    img_wo: u32,
    patch_c: u32,
    patch_s: u32,
    patch_p: u32,
    _pad0: u32,
}

@group(0) @binding(0) var<uniform> prm: Im2colParams;
