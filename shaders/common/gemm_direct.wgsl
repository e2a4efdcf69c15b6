// Bindings and output of the barrier-free GEMMs (nn_gemm, nn_gemm_sg): B (Kd x N, from
// nn_im2col) and A^T (Kd x M) as vec4 arrays in panels of 32 columns: the vec4 of columns
// 4j..4j+3 of row kk is element (j / 8) 8 Kd + 8 kk + j % 8 (panel_at), N and M padded to
// multiples of 32 (A with zeros; B's padding columns hold whatever the shared im2col buffer
// held, and their outputs are dropped). A subgroup of nn_gemm_sg reads one panel of each, so it
// walks memory in order; in plain row-major matrices its rows lay N * 4 bytes apart, which the
// CPU's prefetchers do not follow, and llvmpipe spent a third of the GEMM's time waiting on
// those loads (BENCHMARKS.md).
// Output row n = (nb, t) with nb = n / T, t = n % T goes to dst[y_off + nb y_sb + t y_st + m y_so].
// Parameters: GemmParams (m4, n4: M and N in vec4s; flags: epilogue.wgsl's; a_z / b_z / y_z:
// the strides of A (vec4s), B (vec4s) and dst (floats) between the GEMMs of a batch, one per
// workgroup z (Winograd's 8 points)).
// keep in sync with GemmParams in src/kernels/nn/params.rs
struct GemmParams {
    m: u32,
    n: u32,
    kd: u32,
    m4: u32,
    n4: u32,
    t: u32,
    y_sb: u32,
    y_st: u32,
    y_so: u32,
    y_off: u32,
    flags: u32,
    a_z: u32,
    b_z: u32,
    y_z: u32,
    _pad0: u32,
    _pad1: u32,
}

@group(0) @binding(0) var<uniform> prm: GemmParams;

@group(0) @binding(1) var<storage, read> bmat: array<vec4<f32>>;
@group(0) @binding(3) var<storage, read> amat: array<vec4<f32>>;
@group(0) @binding(4) var<storage, read> bias: array<f32>;
@group(0) @binding(5) var<storage, read> res: array<f32>;
@group(0) @binding(7) var<storage, read_write> dst: array<f32>;

#import panel

#import epilogue

// Output (m, n) of GEMM z of the batch.
fn put(m: u32, n: u32, z: u32, v: f32) {
    if m >= prm.m || n >= prm.n {
        return;
    }
    let t = prm.t;
    epilogue(v, m, prm.y_off + z * prm.y_z + (n / t) * prm.y_sb + (n % t) * prm.y_st + m * prm.y_so, prm.flags);
}
