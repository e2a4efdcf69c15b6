// Cross-attention core: q (B Tq, heads dh) row-major attends over kv (N, 2 heads dh)
// (k then v, shared by the batch), out (B Tq, heads dh) = softmax(q k^T scale) v.
// One workgroup per (query row, head); N <= 2048.
// Parameters: XAttnParams (`rows` = B Tq, `keys` = N).
#import nn_bindings
#import wg_reduce

// keep in sync with XAttnParams in src/kernels/nn/params.rs
struct XAttnParams {
    rows: u32,
    keys: u32,
    heads: u32,
    dh: u32,
    scale: f32,
    _pad0: u32,
    _pad1: u32,
    _pad2: u32,
}

@group(0) @binding(0) var<uniform> prm: XAttnParams;

var<workgroup> score: array<f32, 2048>;
var<workgroup> part: array<f32, 64>;

@compute @workgroup_size(64)
fn main(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let n_tok = prm.keys;
    let heads = prm.heads;
    let dh = prm.dh;
    let inner = heads * dh;
    let row = wg.x;
    let h = wg.y;
    let qo = row * inner + h * dh;
    let scale = prm.scale;
    var m = -3.4e38;
    for (var j = lid; j < n_tok; j += 64u) {
        let ko = j * 2u * inner + h * dh;
        var s = 0.0;
        for (var d = 0u; d < dh; d++) {
            s += src[qo + d] * src2[ko + d];
        }
        s *= scale;
        score[j] = s;
        m = max(m, s);
    }
    part[lid] = m;
    workgroupBarrier();
    for (var s = 32u; s > 0u; s >>= 1u) {
        if lid < s {
            part[lid] = max(part[lid], part[lid + s]);
        }
        workgroupBarrier();
    }
    let mx = part[0];
    var z = 0.0;
    for (var j = lid; j < n_tok; j += 64u) {
        let e = exp(score[j] - mx);
        score[j] = e;
        z += e;
    }
    let total = wg_sum(z, lid);
    // 64 invocations: output dim d = lid % dh over the key slice lid / dh
    let slices = 64u / dh;
    let d = lid % dh;
    let sl = lid / dh;
    var acc = 0.0;
    if sl < slices {
        for (var j = sl; j < n_tok; j += slices) {
            acc += score[j] * src2[j * 2u * inner + inner + h * dh + d];
        }
    }
    part[lid] = acc;
    workgroupBarrier();
    if lid < dh {
        var s = 0.0;
        for (var k = 0u; k < slices; k++) {
            s += part[k * dh + lid];
        }
        dst[qo + lid] = s / total;
    }
}
