// Conv1d and ConvTranspose1d on channels-first (B, C, T) as an implicit GEMM: M = Cout,
// N = B * Tout, Kd = Cin * K. The input channels are the concatenation of src (C1) and
// src2 (C2), so the UNet's skip concatenation costs no copy.
// Parameters: Conv1dParams; flags CONV_BIAS, CONV_RES (res has dst's shape), CONV_TRANSPOSED
// (weight (Cin, Cout, K)).
#import flags
#import nn_bindings
#import gemm_tile

// keep in sync with Conv1dParams in src/kernels/nn/params.rs
struct Conv1dParams {
    batch: u32,
    c1: u32,
    c2: u32,
    cout: u32,
    tin: u32,
    tout: u32,
    k: u32,
    stride: u32,
    pad: u32,
    flags: u32,
    _pad0: u32,
    _pad1: u32,
}

@group(0) @binding(0) var<uniform> prm: Conv1dParams;

fn load_a(m: u32, kk: u32) -> f32 {
    let cin = prm.c1 + prm.c2;
    let k = prm.k;
    if m >= prm.cout || kk >= cin * k {
        return 0.0;
    }
    if (prm.flags & CONV_TRANSPOSED) != 0u {
        let ci = kk / k;
        let j = kk % k;
        return wt[(ci * prm.cout + m) * k + j];
    }
    return wt[m * cin * k + kk];
}

fn load_b(kk: u32, n: u32) -> f32 {
    let c1 = prm.c1;
    let c2 = prm.c2;
    let k = prm.k;
    let tin = prm.tin;
    let tout = prm.tout;
    if kk >= (c1 + c2) * k || n >= prm.batch * tout {
        return 0.0;
    }
    let ci = kk / k;
    let j = kk % k;
    let b = n / tout;
    let t = n % tout;
    var tt: i32;
    if (prm.flags & CONV_TRANSPOSED) != 0u {
        let num = i32(t) + i32(prm.pad) - i32(j);
        if num < 0 || (num % i32(prm.stride)) != 0 {
            return 0.0;
        }
        tt = num / i32(prm.stride);
    } else {
        tt = i32(t * prm.stride + j) - i32(prm.pad);
    }
    if tt < 0 || tt >= i32(tin) {
        return 0.0;
    }
    if ci < c1 {
        return src[(b * c1 + ci) * tin + u32(tt)];
    }
    return src2[(b * c2 + ci - c1) * tin + u32(tt)];
}

fn store(m: u32, n: u32, v: f32) {
    let tout = prm.tout;
    let b = n / tout;
    let t = n % tout;
    let i = (b * prm.cout + m) * tout + t;
    var y = v;
    if (prm.flags & CONV_BIAS) != 0u {
        y += bias[m];
    }
    if (prm.flags & CONV_RES) != 0u {
        y += res[i];
    }
    dst[i] = y;
}

@compute @workgroup_size(64)
fn main(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    gemm_tile(prm.cout, prm.batch * prm.tout, (prm.c1 + prm.c2) * prm.k, wg, lid);
}
