// LayerNorm over the channels of (B, C, T) at every (b, t) (biased variance), times g[c]
// plus b[c] (wt, bias). One invocation per (b, t).
// Words: 0 B, 1 C, 2 T, 3 eps (f32).
#import nn_bindings

// invocations per workgroup (the host sizes its grids by it: Kernel::groups in nn.rs)
const WG: u32 = 64u;

@compute @workgroup_size(WG)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let c_all = pu(1u);
    let t = pu(2u);
    let n = gid.x;
    if n >= pu(0u) * t {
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
    let rstd = inverseSqrt(q / f32(c_all) + pf(3u));
    for (var c = 0u; c < c_all; c++) {
        dst[base + c * t] = (src[base + c * t] - mean) * rstd * wt[c] + bias[c];
    }
}
