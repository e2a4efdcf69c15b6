// Linear layer y[n, o] = sum_i x[n, i] W[o, i] + b[o] with strided addressing, so it reads
// and writes both row-major (N, I) and channels-first (B, I, T) tensors: row n = (nb, t)
// with nb = n / T, t = n % T. M = O, N = rows, Kd = I.
// Words: 0 N, 1 I, 2 O, 3 T, 4 x_sb, 5 x_st, 6 x_si, 7 y_sb, 8 y_st, 9 y_so,
//        10 flags (1 bias, 2 mish on x, 4 mish / 16 quick_gelu / 32 gelu on y, 8 add res indexed like y), 11 y_off.
#import nn_bindings
#import gemm_tile
#import epilogue

fn load_a(m: u32, kk: u32) -> f32 {
    if m >= pu(2u) || kk >= pu(1u) {
        return 0.0;
    }
    return wt[m * pu(1u) + kk];
}

fn load_b(kk: u32, n: u32) -> f32 {
    if kk >= pu(1u) || n >= pu(0u) {
        return 0.0;
    }
    let t = pu(3u);
    let v = src[(n / t) * pu(4u) + (n % t) * pu(5u) + kk * pu(6u)];
    if (pu(10u) & 2u) != 0u {
        return mish(v);
    }
    return v;
}

fn store(m: u32, n: u32, v: f32) {
    let t = pu(3u);
    epilogue(v, m, pu(11u) + (n / t) * pu(7u) + (n % t) * pu(8u) + m * pu(9u), pu(10u));
}

@compute @workgroup_size(64)
fn main(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    gemm_tile(pu(2u), pu(0u), pu(1u), wg, lid);
}
