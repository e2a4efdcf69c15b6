// Conv2d 3 x 3, stride 2, padding 1, + bias, then Mish, on (B, Cin, H, W) -> (B, Cout, Ho, Wo).
// One invocation per output: x over Ho Wo, y = output channel, z = batch.
// Parameters: Conv2dParams.
#import nn_bindings

// keep in sync with Conv2dParams in src/kernels/nn/params.rs
struct Conv2dParams {
    batch: u32,
    cin: u32,
    h: u32,
    w: u32,
    cout: u32,
    ho: u32,
    wo: u32,
    _pad0: u32,
}

@group(0) @binding(0) var<uniform> prm: Conv2dParams;

// invocations per workgroup (the host sizes its grids by it: Kernel::groups in src/kernels/nn/mod.rs)
const WG: u32 = 64u;

@compute @workgroup_size(WG)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let cin = prm.cin;
    let h = prm.h;
    let w = prm.w;
    let ho = prm.ho;
    let wo = prm.wo;
    if gid.x >= ho * wo {
        return;
    }
    let co = gid.y;
    let b = gid.z;
    let oy = gid.x / wo;
    let ox = gid.x % wo;
    var s = bias[co];
    for (var ci = 0u; ci < cin; ci++) {
        let ib = (b * cin + ci) * h * w;
        let wb = (co * cin + ci) * 9u;
        for (var ky = 0u; ky < 3u; ky++) {
            let iy = i32(oy * 2u + ky) - 1;
            if iy < 0 || iy >= i32(h) {
                continue;
            }
            for (var kx = 0u; kx < 3u; kx++) {
                let ix = i32(ox * 2u + kx) - 1;
                if ix < 0 || ix >= i32(w) {
                    continue;
                }
                s += src[ib + u32(iy) * w + u32(ix)] * wt[wb + ky * 3u + kx];
            }
        }
    }
    dst[((b * prm.cout + co) * ho + oy) * wo + ox] = mish(s);
}
