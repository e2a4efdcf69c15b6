// nn_linattn for adapters whose subgroups have exactly 8 lanes (llvmpipe on AVX2) and heads of
// dh = 32 (the authors' 4 x 32): same inputs, parameters and results. In both products the 8 lanes
// of a subgroup share one operand (the context block's 4 k rows, the output block's 4 time
// steps of q), so each lane loads one of its values for two steps of the loop and takes the
// others from their lanes with subgroupBroadcast at constant lanes: on llvmpipe every storage
// load with a per-lane address is a loop over the lanes, so this loads 9 values a lane per two
// steps instead of 16, and takes one exp instead of eight.
#import linattn_params
#import nn_bindings
#import linattn_softmax

@compute @workgroup_size(64)
fn main(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_index) lid: u32,
        @builtin(subgroup_invocation_id) sg_lane: u32) {
    let heads = prm.heads;
    let t = prm.t;
    let h = wg.x;
    let b = wg.y;
    let hidden = heads * 32u;
    let qb = (b * 3u * hidden + h * 32u) * t;
    let kb = qb + hidden * t;
    let vb = kb + hidden * t;
    if lid < 32u {
        k_softmax_stats(kb, lid, t);
    }
    workgroupBarrier();
    let l = sg_lane % 8u;
    // context[d, e] in 4 x 4 blocks: subgroup lid / 8 takes rows d0.., lane l columns e0..;
    // lane l loads k[d0 + l % 4] at step n + l / 4
    let d0 = (lid / 8u) * 4u;
    let e0 = l * 4u;
    let kr = d0 + l % 4u;
    let kmx = kmax[kr];
    let last = t - 1u;
    var a0 = vec4<f32>(0.0);
    var a1 = vec4<f32>(0.0);
    var a2 = vec4<f32>(0.0);
    var a3 = vec4<f32>(0.0);
    for (var n = 0u; n < t; n += 2u) {
        let ek = exp(src[kb + kr * t + min(n + l / 4u, last)] - kmx);
        let v0 = vec4<f32>(src[vb + e0 * t + n], src[vb + (e0 + 1u) * t + n], src[vb + (e0 + 2u) * t + n],
            src[vb + (e0 + 3u) * t + n]);
        // step n + 1 past the end (odd T) adds 0
        let n1 = min(n + 1u, last);
        let v1 = select(vec4<f32>(0.0), vec4<f32>(src[vb + e0 * t + n1], src[vb + (e0 + 1u) * t + n1],
            src[vb + (e0 + 2u) * t + n1], src[vb + (e0 + 3u) * t + n1]), n + 1u < t);
        a0 += subgroupBroadcast(ek, 0u) * v0 + subgroupBroadcast(ek, 4u) * v1;
        a1 += subgroupBroadcast(ek, 1u) * v0 + subgroupBroadcast(ek, 5u) * v1;
        a2 += subgroupBroadcast(ek, 2u) * v0 + subgroupBroadcast(ek, 6u) * v1;
        a3 += subgroupBroadcast(ek, 3u) * v0 + subgroupBroadcast(ek, 7u) * v1;
    }
    let rows = array<vec4<f32>, 4>(a0, a1, a2, a3);
    for (var r = 0u; r < 4u; r++) {
        let ki = kinv[d0 + r];
        for (var c = 0u; c < 4u; c++) {
            ctx[(d0 + r) * 32u + e0 + c] = rows[r][c] * ki;
        }
    }
    workgroupBarrier();
    // out[e, n] = scale sum_d context[d, e] q[d, n] in 4 (e) x 4 (n) blocks: block blk has
    // e0 = (blk % 8) 4 (lane l) and n0 = (blk / 8) 4 (the same on the subgroup's lanes); lane
    // l loads q[d + l / 4, n0 + l % 4]
    let scale = prm.scale;
    let ob = (b * hidden + h * 32u) * t;
    let nt = (t + 3u) / 4u;
    for (var blk = lid; blk < 8u * nt; blk += 64u) {
        let n0 = (blk / 8u) * 4u;
        let qn = min(n0 + l % 4u, last);
        var o0 = vec4<f32>(0.0);
        var o1 = vec4<f32>(0.0);
        var o2 = vec4<f32>(0.0);
        var o3 = vec4<f32>(0.0);
        for (var d = 0u; d < 32u; d += 2u) {
            let qq = src[qb + (d + l / 4u) * t + qn];
            let q0 = vec4<f32>(subgroupBroadcast(qq, 0u), subgroupBroadcast(qq, 1u), subgroupBroadcast(qq, 2u),
                subgroupBroadcast(qq, 3u));
            let q1 = vec4<f32>(subgroupBroadcast(qq, 4u), subgroupBroadcast(qq, 5u), subgroupBroadcast(qq, 6u),
                subgroupBroadcast(qq, 7u));
            let r0 = d * 32u + e0;
            let r1 = r0 + 32u;
            let c0 = vec4<f32>(ctx[r0], ctx[r0 + 1u], ctx[r0 + 2u], ctx[r0 + 3u]);
            let c1 = vec4<f32>(ctx[r1], ctx[r1 + 1u], ctx[r1 + 2u], ctx[r1 + 3u]);
            o0 += c0.x * q0 + c1.x * q1;
            o1 += c0.y * q0 + c1.y * q1;
            o2 += c0.z * q0 + c1.z * q1;
            o3 += c0.w * q0 + c1.w * q1;
        }
        let outs = array<vec4<f32>, 4>(o0, o1, o2, o3);
        for (var r = 0u; r < 4u; r++) {
            for (var c = 0u; c < 4u; c++) {
                if n0 + c < t {
                    dst[ob + (e0 + r) * t + n0 + c] = outs[r][c] * scale;
                }
            }
        }
    }
}
