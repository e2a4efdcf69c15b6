// Bindings and output of the barrier-free GEMMs (nn_gemm, nn_gemm_sg): B (Kd x N4, from
// nn_im2col) and A^T (Kd x M4) as vec4 arrays. Output row n = (nb, t) with nb = n / T,
// t = n % T goes to dst[y_off + nb y_sb + t y_st + m y_so].
// Words: 0 M, 1 N, 2 Kd, 3 M4 / 4, 4 N4 / 4, 5 T, 6 y_sb, 7 y_st, 8 y_so, 9 y_off,
//        10 flags (see epilogue.wgsl).
struct NnParams {
    w: array<vec4<u32>, 4>,
}

@group(0) @binding(0) var<uniform> prm: NnParams;
@group(0) @binding(1) var<storage, read> bmat: array<vec4<f32>>;
@group(0) @binding(3) var<storage, read> amat: array<vec4<f32>>;
@group(0) @binding(4) var<storage, read> bias: array<f32>;
@group(0) @binding(5) var<storage, read> res: array<f32>;
@group(0) @binding(7) var<storage, read_write> dst: array<f32>;

fn pu(i: u32) -> u32 {
    return prm.w[i / 4u][i % 4u];
}

#import epilogue

fn put(m: u32, n: u32, v: f32) {
    if m >= pu(0u) || n >= pu(1u) {
        return;
    }
    let t = pu(5u);
    epilogue(v, m, pu(9u) + (n / t) * pu(6u) + (n % t) * pu(7u) + m * pu(8u), pu(10u));
}
