// Sinusoidal embedding of the diffusion step k_r of every row r: (B, dim) with
// [sin(k_r f_n), cos(k_r f_n)], f_n = exp(-ln(10000) n / (dim / 2 - 1)), k_r = k0 + r dk
// (dk = 0: one step for the whole batch; k0 = 0, dk = 1: the table of every step).
// Parameters: TimeEmbParams.
#import nn_bindings

// keep in sync with TimeEmbParams in src/kernels/nn/params.rs
struct TimeEmbParams {
    batch: u32,
    dim: u32,
    k0: f32,
    dk: f32,
}

@group(0) @binding(0) var<uniform> prm: TimeEmbParams;

// invocations per workgroup (the host sizes its grids by it: Kernel::groups in src/kernels/nn/mod.rs)
const WG: u32 = 64u;

@compute @workgroup_size(WG)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let dim = prm.dim;
    if gid.x >= prm.batch * dim {
        return;
    }
    let half = dim / 2u;
    let i = gid.x % dim;
    let n = i % half;
    let f = exp(-log(10000.0) * f32(n) / f32(half - 1u));
    let a = (prm.k0 + f32(gid.x / dim) * prm.dk) * f;
    if i < half {
        dst[gid.x] = sin(a);
    } else {
        dst[gid.x] = cos(a);
    }
}
