// LayerNorm over the channels of (B, C, T) at every (b, t) (biased variance), times g[c]
// plus b[c] (wt, bias). One invocation per (b, t).
// Parameters: LayerNormParams.
#import nn_bindings

// keep in sync with LayerNormParams in src/kernels/nn/params.rs
struct LayerNormParams {
    batch: u32,
    c: u32,
    t: u32,
    eps: f32,
}

@group(0) @binding(0) var<uniform> prm: LayerNormParams;

// invocations per workgroup (the host sizes its grids by it: Kernel::groups in src/kernels/nn/mod.rs)
const WG: u32 = 64u;

@compute @workgroup_size(WG)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let c_all = prm.c;
    let t = prm.t;
    let n = gid.x;
    if n >= prm.batch * t {
        return;
    }
    let base = (n / t) * c_all * t + n % t;
    var s = 0.0;
    for (var c = 0u; c < c_all; c++) {
        s += src[base + c * t];
    }
    let mean = s / f32(c_all);
    var q = 0.0;
    for (var c = 0u; c < c_all; c++) {
        let d = src[base + c * t] - mean;
        q += d * d;
    }
    let rstd = inverseSqrt(q / f32(c_all) + prm.eps);
    for (var c = 0u; c < c_all; c++) {
        dst[base + c * t] = (src[base + c * t] - mean) * rstd * wt[c] + bias[c];
    }
}
