// Conv1d and ConvTranspose1d on channels-first (B, C, T) as an implicit GEMM: M = Cout,
// N = B * Tout, Kd = Cin * K. The input channels are the concatenation of src (C1) and
// src2 (C2), so the UNet's skip concatenation costs no copy.
// Words: 0 B, 1 C1, 2 C2, 3 Cout, 4 Tin, 5 Tout, 6 K, 7 stride, 8 pad,
//        9 flags (1 bias, 2 add res (same shape as dst), 4 transposed: weight (Cin, Cout, K)).
#import nn_bindings
#import gemm_tile

fn load_a(m: u32, kk: u32) -> f32 {
    let cin = pu(1u) + pu(2u);
    let k = pu(6u);
    if m >= pu(3u) || kk >= cin * k {
        return 0.0;
    }
    if (pu(9u) & 4u) != 0u {
        let ci = kk / k;
        let j = kk % k;
        return wt[(ci * pu(3u) + m) * k + j];
    }
    return wt[m * cin * k + kk];
}

fn load_b(kk: u32, n: u32) -> f32 {
    let c1 = pu(1u);
    let c2 = pu(2u);
    let k = pu(6u);
    let tin = pu(4u);
    let tout = pu(5u);
    if kk >= (c1 + c2) * k || n >= pu(0u) * tout {
        return 0.0;
    }
    let ci = kk / k;
    let j = kk % k;
    let b = n / tout;
    let t = n % tout;
    var tt: i32;
    if (pu(9u) & 4u) != 0u {
        let num = i32(t) + i32(pu(8u)) - i32(j);
        if num < 0 || (num % i32(pu(7u))) != 0 {
            return 0.0;
        }
        tt = num / i32(pu(7u));
    } else {
        tt = i32(t * pu(7u) + j) - i32(pu(8u));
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
    let tout = pu(5u);
    let b = n / tout;
    let t = n % tout;
    let i = (b * pu(3u) + m) * tout + t;
    var y = v;
    if (pu(9u) & 1u) != 0u {
        y += bias[m];
    }
    if (pu(9u) & 2u) != 0u {
        y += res[i];
    }
    dst[i] = y;
}

@compute @workgroup_size(64)
fn main(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    gemm_tile(pu(3u), pu(0u) * pu(5u), (pu(1u) + pu(2u)) * pu(6u), wg, lid);
}
