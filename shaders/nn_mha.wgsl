// Multi-head self-attention of the CLIP towers on qkv (B L, 3 D) row-major (q | k | v, head h
// at columns h dh..), optionally causal (key j <= query l): out (B L, D) =
// softmax(q k^T scale) v per head. One workgroup per 8 consecutive rows and a head (fewer,
// larger workgroups: llvmpipe pays a fixed cost per workgroup); L <= 2048, dh <= 128.
// Parameters: MhaParams (`rows` = B L, `l` = L).
#import nn_bindings

// keep in sync with MhaParams in src/kernels/nn/params.rs
struct MhaParams {
    rows: u32,
    l: u32,
    heads: u32,
    dh: u32,
    scale: f32,
    causal: u32,
    _pad0: u32,
    _pad1: u32,
}

@group(0) @binding(0) var<uniform> prm: MhaParams;

var<workgroup> score: array<f32, 2048>;
var<workgroup> part: array<f32, 64>;

fn wg_reduce(v: f32, lid: u32, is_max: bool) -> f32 {
    part[lid] = v;
    workgroupBarrier();
    for (var s = 32u; s > 0u; s >>= 1u) {
        if lid < s {
            if is_max {
                part[lid] = max(part[lid], part[lid + s]);
            } else {
                part[lid] += part[lid + s];
            }
        }
        workgroupBarrier();
    }
    let r = part[0];
    workgroupBarrier();
    return r;
}

// rows a workgroup (the host sizes its grid by it: consts::nn_mha::ROWS)
const ROWS: u32 = 8u;

@compute @workgroup_size(64)
fn main(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let l_all = prm.l;
    let heads = prm.heads;
    let dh = prm.dh;
    let d_all = heads * dh;
    let h = wg.y;
    for (var r = 0u; r < ROWS; r++) {
    let row = wg.x * ROWS + r;
    if row >= prm.rows {
        break;
    }
    let b = row / l_all;
    let l = row % l_all;
    var n_keys = l_all;
    if prm.causal != 0u {
        n_keys = l + 1u;
    }
    let qo = row * 3u * d_all + h * dh;
    let scale = prm.scale;
    var m = -3.4e38;
    for (var j = lid; j < n_keys; j += 64u) {
        let ko = (b * l_all + j) * 3u * d_all + d_all + h * dh;
        var s = 0.0;
        for (var d = 0u; d < dh; d++) {
            s += src[qo + d] * src[ko + d];
        }
        s *= scale;
        score[j] = s;
        m = max(m, s);
    }
    let mx = wg_reduce(m, lid, true);
    var z = 0.0;
    for (var j = lid; j < n_keys; j += 64u) {
        let e = exp(score[j] - mx);
        score[j] = e;
        z += e;
    }
    let total = wg_reduce(z, lid, false);
    for (var d = lid; d < dh; d += 64u) {
        var acc = 0.0;
        for (var j = 0u; j < n_keys; j++) {
            acc += score[j] * src[(b * l_all + j) * 3u * d_all + 2u * d_all + h * dh + d];
        }
        dst[row * d_all + h * dh + d] = acc / total;
    }
    // the next row overwrites the scores
    workgroupBarrier();
    }
}
