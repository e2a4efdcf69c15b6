// Linear layer y[n, o] = sum_i x[n, i] W[o, i] + b[o] with strided addressing, so it reads
// and writes both row-major (N, I) and channels-first (B, I, T) tensors: row n = (nb, t)
// with nb = n / T, t = n % T. M = O, N = rows, Kd = I.
// Parameters: LinearParams (x and y strides as above); flags EPI_MISH_IN on x, and the
// epilogue's (epilogue.wgsl) on y; res is indexed like y.
#import nn_bindings
#import gemm_tile
#import epilogue

// keep in sync with LinearParams in src/kernels/nn/params.rs
struct LinearParams {
    n: u32,
    inputs: u32,
    outputs: u32,
    t: u32,
    x_sb: u32,
    x_st: u32,
    x_si: u32,
    y_sb: u32,
    y_st: u32,
    y_so: u32,
    flags: u32,
    y_off: u32,
}

@group(0) @binding(0) var<uniform> prm: LinearParams;

fn load_a(m: u32, kk: u32) -> f32 {
    if m >= prm.outputs || kk >= prm.inputs {
        return 0.0;
    }
    return wt[m * prm.inputs + kk];
}

fn load_b(kk: u32, n: u32) -> f32 {
    if kk >= prm.inputs || n >= prm.n {
        return 0.0;
    }
    let t = prm.t;
    let v = src[(n / t) * prm.x_sb + (n % t) * prm.x_st + kk * prm.x_si];
    if (prm.flags & EPI_MISH_IN) != 0u {
        return mish(v);
    }
    return v;
}

fn store(m: u32, n: u32, v: f32) {
    let t = prm.t;
    epilogue(v, m, prm.y_off + (n / t) * prm.y_sb + (n % t) * prm.y_st + m * prm.y_so, prm.flags);
}

@compute @workgroup_size(64)
fn main(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    gemm_tile(prm.outputs, prm.n, prm.inputs, wg, lid);
}
