// C = A B + epilogue, without workgroup memory or barriers: every invocation computes a 4 x 4
// block from vec4 loads of A^T and B (written by nn_im2col), both in the 32-column panels of
// gemm_direct.wgsl. This is the fast form on CPU adapters (llvmpipe runs a workgroup as coroutines
// and pays for every barrier); GPUs use the tiled nn_conv1d / nn_linear.
#import gemm_direct

// the host sizes its grids by these (consts::nn_gemm): GRID x GRID invocations a workgroup,
// each ROWS rows of C
const GRID: u32 = 8u;
const ROWS: u32 = 4u;

@compute @workgroup_size(GRID, GRID)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let nb = gid.x;
    let mb = gid.y;
    let m4 = prm.m4;
    let n4 = prm.n4;
    if nb >= n4 || mb >= m4 {
        return;
    }
    let kd = prm.kd;
    var c0 = vec4<f32>(0.0);
    var c1 = vec4<f32>(0.0);
    var c2 = vec4<f32>(0.0);
    var c3 = vec4<f32>(0.0);
    let z = gid.z;
    var ia = panel_at(mb, 0u, kd) + z * prm.a_z;
    var ib = panel_at(nb, 0u, kd) + z * prm.b_z;
    for (var k = 0u; k < kd; k++) {
        let a = amat[ia];
        let b = bmat[ib];
        c0 = fma(vec4<f32>(a.x), b, c0);
        c1 = fma(vec4<f32>(a.y), b, c1);
        c2 = fma(vec4<f32>(a.z), b, c2);
        c3 = fma(vec4<f32>(a.w), b, c3);
        ia += 8u;
        ib += 8u;
    }
    let m = mb * 4u;
    let n = nb * 4u;
    let rows = array<vec4<f32>, 4>(c0, c1, c2, c3);
    for (var i = 0u; i < 4u; i++) {
        put(m + i, n, z, rows[i].x);
        put(m + i, n + 1u, z, rows[i].y);
        put(m + i, n + 2u, z, rows[i].z);
        put(m + i, n + 3u, z, rows[i].w);
    }
}
