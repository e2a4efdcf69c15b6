// Sinusoidal embedding of the diffusion step k_r of every row r: (B, dim) with
// [sin(k_r f_n), cos(k_r f_n)], f_n = exp(-ln(10000) n / (dim / 2 - 1)), k_r = k0 + r dk
// (dk = 0: one step for the whole batch; k0 = 0, dk = 1: the table of every step).
// Words: 0 B, 1 dim, 2 k0 (f32), 3 dk (f32).
#import nn_bindings

// invocations per workgroup (the host sizes its grids by it: Kernel::groups in nn.rs)
const WG: u32 = 64u;

@compute @workgroup_size(WG)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let dim = pu(1u);
    if gid.x >= pu(0u) * dim {
        return;
    }
    let half = dim / 2u;
    let i = gid.x % dim;
    let n = i % half;
    let f = exp(-log(10000.0) * f32(n) / f32(half - 1u));
    let a = (pf(2u) + f32(gid.x / dim) * pf(3u)) * f;
    if i < half {
        dst[gid.x] = sin(a);
    } else {
        dst[gid.x] = cos(a);
    }
}
