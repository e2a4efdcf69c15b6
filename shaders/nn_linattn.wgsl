// LinearAttention core on qkv (B, 3 heads dh, T) (channel = part * heads dh + head dh + d):
// k softmax over time, context[d, e] = sum_n k[d, n] v[e, n], out[e, n] = sum_d context[d, e]
// q[d, n] scale, written to dst (B, heads dh, T). One workgroup per (head, b); dh <= 32.
// Both products run in 4 x 4 register blocks, so each load feeds four products.
// Parameters: LinAttnParams (common/linattn_params.wgsl).
#import linattn_params
#import nn_bindings
#import linattn_softmax

@compute @workgroup_size(64)
fn main(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let heads = prm.heads;
    let dh = prm.dh;
    let t = prm.t;
    let h = wg.x;
    let b = wg.y;
    let hidden = heads * dh;
    let qb = (b * 3u * hidden + h * dh) * t;
    let kb = qb + hidden * t;
    let vb = kb + hidden * t;
    for (var d = lid; d < dh; d += 64u) {
        k_softmax_stats(kb, d, t);
    }
    workgroupBarrier();
    // context[d, e] in 4 x 4 blocks, one block per invocation (dh <= 32: at most 8 x 8
    // blocks): each time step loads 4 k and 4 v values and takes 4 exps for 16 products.
    let nb = (dh + 3u) / 4u;
    let db = lid / 8u;
    let eb = lid % 8u;
    if db < nb && eb < nb {
        let d0 = db * 4u;
        let e0 = eb * 4u;
        // rows past dh read row dh - 1 and are masked to 0
        let dr = min(vec4<u32>(d0, d0 + 1u, d0 + 2u, d0 + 3u), vec4<u32>(dh - 1u));
        let er = min(vec4<u32>(e0, e0 + 1u, e0 + 2u, e0 + 3u), vec4<u32>(dh - 1u));
        let dm = select(vec4<f32>(0.0), vec4<f32>(1.0), vec4<u32>(d0, d0 + 1u, d0 + 2u, d0 + 3u) < vec4<u32>(dh));
        let km = vec4<f32>(kmax[dr.x], kmax[dr.y], kmax[dr.z], kmax[dr.w]);
        var a0 = vec4<f32>(0.0);
        var a1 = vec4<f32>(0.0);
        var a2 = vec4<f32>(0.0);
        var a3 = vec4<f32>(0.0);
        for (var n = 0u; n < t; n++) {
            let kk = exp(vec4<f32>(src[kb + dr.x * t + n], src[kb + dr.y * t + n], src[kb + dr.z * t + n],
                src[kb + dr.w * t + n]) - km) * dm;
            let vv = vec4<f32>(src[vb + er.x * t + n], src[vb + er.y * t + n], src[vb + er.z * t + n],
                src[vb + er.w * t + n]);
            a0 += kk.x * vv;
            a1 += kk.y * vv;
            a2 += kk.z * vv;
            a3 += kk.w * vv;
        }
        let rows = array<vec4<f32>, 4>(a0, a1, a2, a3);
        for (var r = 0u; r < 4u; r++) {
            for (var c = 0u; c < 4u; c++) {
                if d0 + r < dh && e0 + c < dh {
                    ctx[(d0 + r) * dh + e0 + c] = rows[r][c] * kinv[d0 + r];
                }
            }
        }
    }
    workgroupBarrier();
    // out[e, n] = scale sum_d context[d, e] q[d, n], in 4 (e) x 4 (n) blocks.
    let scale = prm.scale;
    let ob = (b * hidden + h * dh) * t;
    let nt = (t + 3u) / 4u;
    for (var blk = lid; blk < nb * nt; blk += 64u) {
        let e0 = (blk % nb) * 4u;
        let n0 = (blk / nb) * 4u;
        let er = min(vec4<u32>(e0, e0 + 1u, e0 + 2u, e0 + 3u), vec4<u32>(dh - 1u));
        let nr = min(vec4<u32>(n0, n0 + 1u, n0 + 2u, n0 + 3u), vec4<u32>(t - 1u));
        var a0 = vec4<f32>(0.0);
        var a1 = vec4<f32>(0.0);
        var a2 = vec4<f32>(0.0);
        var a3 = vec4<f32>(0.0);
        for (var d = 0u; d < dh; d++) {
            let cv = vec4<f32>(ctx[d * dh + er.x], ctx[d * dh + er.y], ctx[d * dh + er.z], ctx[d * dh + er.w]);
            let qo = qb + d * t;
            let qv = vec4<f32>(src[qo + nr.x], src[qo + nr.y], src[qo + nr.z], src[qo + nr.w]);
            a0 += cv.x * qv;
            a1 += cv.y * qv;
            a2 += cv.z * qv;
            a3 += cv.w * qv;
        }
        let rows = array<vec4<f32>, 4>(a0, a1, a2, a3);
        for (var r = 0u; r < 4u; r++) {
            for (var c = 0u; c < 4u; c++) {
                if e0 + r < dh && n0 + c < t {
                    dst[ob + (e0 + r) * t + n0 + c] = rows[r][c] * scale;
                }
            }
        }
    }
}
