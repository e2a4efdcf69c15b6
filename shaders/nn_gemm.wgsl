// C = A B + epilogue, without workgroup memory or barriers: every invocation computes a 4 x 4
// block from vec4 loads of A^T (Kd x M4, m contiguous) and B (Kd x N4, n contiguous, written by
// nn_im2col). This is the fast form on CPU adapters (llvmpipe runs a workgroup as coroutines
// and pays for every barrier); GPUs use the tiled nn_conv1d / nn_linear.
// Output row n = (nb, t) with nb = n / T, t = n % T goes to
// dst[y_off + nb y_sb + t y_st + m y_so] (+ bias[m], Mish, + res at the same index).
// Words: 0 M, 1 N, 2 Kd, 3 M4 / 4, 4 N4 / 4, 5 T, 6 y_sb, 7 y_st, 8 y_so, 9 y_off,
//        10 flags (1 bias, 4 mish / 16 quick_gelu / 32 gelu, 8 res).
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

#import activations

fn put(m: u32, n: u32, v: f32) {
    if m >= pu(0u) || n >= pu(1u) {
        return;
    }
    let t = pu(5u);
    let i = pu(9u) + (n / t) * pu(6u) + (n % t) * pu(7u) + m * pu(8u);
    let f = pu(10u);
    var y = v;
    if (f & 1u) != 0u {
        y += bias[m];
    }
    y = activate(y, f);
    if (f & 8u) != 0u {
        y += res[i];
    }
    dst[i] = y;
}

@compute @workgroup_size(8, 8)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let nb = gid.x;
    let mb = gid.y;
    let m4 = pu(3u);
    let n4 = pu(4u);
    if nb >= n4 || mb >= m4 {
        return;
    }
    let kd = pu(2u);
    var c0 = vec4<f32>(0.0);
    var c1 = vec4<f32>(0.0);
    var c2 = vec4<f32>(0.0);
    var c3 = vec4<f32>(0.0);
    var ia = mb;
    var ib = nb;
    for (var k = 0u; k < kd; k++) {
        let a = amat[ia];
        let b = bmat[ib];
        c0 = fma(vec4<f32>(a.x), b, c0);
        c1 = fma(vec4<f32>(a.y), b, c1);
        c2 = fma(vec4<f32>(a.z), b, c2);
        c3 = fma(vec4<f32>(a.w), b, c3);
        ia += m4;
        ib += n4;
    }
    let m = mb * 4u;
    let n = nb * 4u;
    let rows = array<vec4<f32>, 4>(c0, c1, c2, c3);
    for (var i = 0u; i < 4u; i++) {
        put(m + i, n, rows[i].x);
        put(m + i, n + 1u, rows[i].y);
        put(m + i, n + 2u, rows[i].z);
        put(m + i, n + 3u, rows[i].w);
    }
}
