// nn_gemm for adapters with subgroups of at least 8 lanes: the 8 lanes of a row of the 8 x 8
// invocation grid share an m block, so each lane loads the A vec4 of one of 8 consecutive kk
// and the row walks them with subgroupShuffle: one A load per 8 kk instead of one per kk.
// Each invocation computes 16 x 4 outputs, so one B vec4 load feeds 64 multiply-adds.
// Needs subgroup lane = local index mod subgroup size (checked by the tests on the adapter).
#import gemm_direct

@compute @workgroup_size(64)
fn main(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_index) li: u32,
        @builtin(subgroup_invocation_id) sg_lane: u32) {
    // each invocation: 16 rows (4 m blocks from mb) x 4 columns
    let m4 = pu(3u);
    let n4 = pu(4u);
    let nb = wg.x * 8u + li % 8u;
    let mb = (wg.y * 8u + li / 8u) * 4u;
    let l8 = sg_lane % 8u;
    let base = sg_lane - l8;
    let nbc = min(nb, n4 - 1u);
    let kd = pu(2u);
    var c0 = vec4<f32>(0.0);
    var c1 = vec4<f32>(0.0);
    var c2 = vec4<f32>(0.0);
    var c3 = vec4<f32>(0.0);
    var c4 = vec4<f32>(0.0);
    var c5 = vec4<f32>(0.0);
    var c6 = vec4<f32>(0.0);
    var c7 = vec4<f32>(0.0);
    var c8 = vec4<f32>(0.0);
    var c9 = vec4<f32>(0.0);
    var c10 = vec4<f32>(0.0);
    var c11 = vec4<f32>(0.0);
    var c12 = vec4<f32>(0.0);
    var c13 = vec4<f32>(0.0);
    var c14 = vec4<f32>(0.0);
    var c15 = vec4<f32>(0.0);
    for (var k0 = 0u; k0 < kd; k0 += 8u) {
        var mine0 = vec4<f32>(0.0);
        var mine1 = vec4<f32>(0.0);
        var mine2 = vec4<f32>(0.0);
        var mine3 = vec4<f32>(0.0);
        if k0 + l8 < kd {
            if mb + 0u < m4 {
                mine0 = amat[(k0 + l8) * m4 + mb + 0u];
            }
            if mb + 1u < m4 {
                mine1 = amat[(k0 + l8) * m4 + mb + 1u];
            }
            if mb + 2u < m4 {
                mine2 = amat[(k0 + l8) * m4 + mb + 2u];
            }
            if mb + 3u < m4 {
                mine3 = amat[(k0 + l8) * m4 + mb + 3u];
            }
        }
        let cnt = min(8u, kd - k0);
        var ib = k0 * n4 + nbc;
        for (var j = 0u; j < cnt; j++) {
            let a0 = subgroupShuffle(mine0, base + j);
            let a1 = subgroupShuffle(mine1, base + j);
            let a2 = subgroupShuffle(mine2, base + j);
            let a3 = subgroupShuffle(mine3, base + j);
            let b = bmat[ib];
            c0 = fma(vec4<f32>(a0.x), b, c0);
            c1 = fma(vec4<f32>(a0.y), b, c1);
            c2 = fma(vec4<f32>(a0.z), b, c2);
            c3 = fma(vec4<f32>(a0.w), b, c3);
            c4 = fma(vec4<f32>(a1.x), b, c4);
            c5 = fma(vec4<f32>(a1.y), b, c5);
            c6 = fma(vec4<f32>(a1.z), b, c6);
            c7 = fma(vec4<f32>(a1.w), b, c7);
            c8 = fma(vec4<f32>(a2.x), b, c8);
            c9 = fma(vec4<f32>(a2.y), b, c9);
            c10 = fma(vec4<f32>(a2.z), b, c10);
            c11 = fma(vec4<f32>(a2.w), b, c11);
            c12 = fma(vec4<f32>(a3.x), b, c12);
            c13 = fma(vec4<f32>(a3.y), b, c13);
            c14 = fma(vec4<f32>(a3.z), b, c14);
            c15 = fma(vec4<f32>(a3.w), b, c15);
            ib += n4;
        }
    }
    if nb >= n4 {
        return;
    }
    let m = mb * 4u;
    let n = nb * 4u;
    let rows = array<vec4<f32>, 16>(c0, c1, c2, c3, c4, c5, c6, c7, c8, c9, c10, c11, c12, c13, c14, c15);
    for (var i = 0u; i < 16u; i++) {
        put(m + i, n, rows[i].x);
        put(m + i, n + 1u, rows[i].y);
        put(m + i, n + 2u, rows[i].z);
        put(m + i, n + 3u, rows[i].w);
    }
}
