// LinearAttention core on qkv (B, 3 heads dh, T) (channel = part * heads dh + head dh + d):
// k softmax over time, context[d, e] = sum_n k[d, n] v[e, n], out[e, n] = sum_d context[d, e]
// q[d, n] scale, written to dst (B, heads dh, T). One workgroup per (head, b); dh <= 32.
// Words: 0 B, 1 heads, 2 dh, 3 T, 4 scale (f32).
#import nn_bindings

var<workgroup> kmax: array<f32, 32>;
var<workgroup> kinv: array<f32, 32>;
var<workgroup> ctx: array<f32, 1024>;

@compute @workgroup_size(64)
fn main(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let heads = pu(1u);
    let dh = pu(2u);
    let t = pu(3u);
    let h = wg.x;
    let b = wg.y;
    let hidden = heads * dh;
    let qb = (b * 3u * hidden + h * dh) * t;
    let kb = qb + hidden * t;
    let vb = kb + hidden * t;
    for (var d = lid; d < dh; d += 64u) {
        var m = -3.4e38;
        for (var n = 0u; n < t; n++) {
            m = max(m, src[kb + d * t + n]);
        }
        var s = 0.0;
        for (var n = 0u; n < t; n++) {
            s += exp(src[kb + d * t + n] - m);
        }
        kmax[d] = m;
        kinv[d] = 1.0 / s;
    }
    workgroupBarrier();
    for (var i = lid; i < dh * dh; i += 64u) {
        let d = i / dh;
        let e = i % dh;
        let m = kmax[d];
        var s = 0.0;
        for (var n = 0u; n < t; n++) {
            s += exp(src[kb + d * t + n] - m) * src[vb + e * t + n];
        }
        ctx[i] = s * kinv[d];
    }
    workgroupBarrier();
    let scale = pf(4u);
    let ob = (b * hidden + h * dh) * t;
    for (var i = lid; i < dh * t; i += 64u) {
        let e = i / t;
        let n = i % t;
        var s = 0.0;
        for (var d = 0u; d < dh; d++) {
            s += ctx[d * dh + e] * src[qb + d * t + n];
        }
        dst[ob + i] = s * scale;
    }
}
