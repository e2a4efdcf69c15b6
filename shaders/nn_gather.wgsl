// Rows of a row-major (N, D) matrix picked by index: dst[i] = src[idx[i]] with idx in wt (as
// f32). CLIP pools the class token / the end token this way. Parameters: GatherParams.
#import nn_bindings

// keep in sync with GatherParams in src/kernels/nn/params.rs
struct GatherParams {
    rows: u32,
    d: u32,
    _pad0: u32,
    _pad1: u32,
}

@group(0) @binding(0) var<uniform> prm: GatherParams;

// invocations per workgroup (the host sizes its grids by it: Kernel::groups in nn.rs)
const WG: u32 = 64u;

@compute @workgroup_size(WG)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let d_all = prm.d;
    if gid.x >= prm.rows * d_all {
        return;
    }
    let i = gid.x / d_all;
    let d = gid.x % d_all;
    dst[gid.x] = src[u32(wt[i]) * d_all + d];
}
