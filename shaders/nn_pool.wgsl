// Adaptive average pooling of (B, C, H, W) to a G x G grid (PyTorch's bins
// [floor(i H / G), ceil((i + 1) H / G))). Output channels-first (B, C, G, G), or with
// layout 1 as tokens (B, G G, C). One invocation per output: x over G G, y = channel, z = batch.
// Parameters: PoolParams (`tokens`: write (B, G G, C)).
#import nn_bindings

// keep in sync with PoolParams in src/kernels/nn/params.rs
struct PoolParams {
    batch: u32,
    c: u32,
    h: u32,
    w: u32,
    g: u32,
    tokens: u32,
    _pad0: u32,
    _pad1: u32,
}

@group(0) @binding(0) var<uniform> prm: PoolParams;

// invocations per workgroup (the host sizes its grids by it: Kernel::groups in src/kernels/nn/mod.rs)
const WG: u32 = 64u;

@compute @workgroup_size(WG)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let c_all = prm.c;
    let h = prm.h;
    let w = prm.w;
    let g = prm.g;
    if gid.x >= g * g {
        return;
    }
    let c = gid.y;
    let b = gid.z;
    let i = gid.x / g;
    let j = gid.x % g;
    let r0 = i * h / g;
    let r1 = ((i + 1u) * h + g - 1u) / g;
    let c0 = j * w / g;
    let c1 = ((j + 1u) * w + g - 1u) / g;
    let base = (b * c_all + c) * h * w;
    var s = 0.0;
    for (var r = r0; r < r1; r++) {
        for (var q = c0; q < c1; q++) {
            s += src[base + r * w + q];
        }
    }
    let v = s / f32((r1 - r0) * (c1 - c0));
    if prm.tokens == 1u {
        dst[(b * g * g + gid.x) * c_all + c] = v;
    } else {
        dst[(b * c_all + c) * g * g + gid.x] = v;
    }
}
