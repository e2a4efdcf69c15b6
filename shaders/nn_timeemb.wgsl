// Sinusoidal embedding of the diffusion step k for every batch row: (B, dim) with
// [sin(k f_n), cos(k f_n)], f_n = exp(-ln(10000) n / (dim / 2 - 1)).
// Words: 0 B, 1 dim, 2 k (f32).
#import nn_bindings

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let dim = pu(1u);
    if gid.x >= pu(0u) * dim {
        return;
    }
    let half = dim / 2u;
    let i = gid.x % dim;
    let n = i % half;
    let f = exp(-log(10000.0) * f32(n) / f32(half - 1u));
    let a = pf(2u) * f;
    if i < half {
        dst[gid.x] = sin(a);
    } else {
        dst[gid.x] = cos(a);
    }
}
