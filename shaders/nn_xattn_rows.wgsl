// Cross-attention core for CPU adapters (the direct path): the same result as nn_xattn.wgsl,
// out (B Tq, heads dh) = softmax(q k^T scale) v over kv (N, 2 heads dh), but one invocation
// per head and four query rows, walking all N keys with no workgroup memory and no
// barriers (barriers switch every invocation of a workgroup on llvmpipe); each key chunk
// is loaded once for the four rows. Pass 1 finds each row's largest score, pass 2 sums
// exp(score - max) and exp(score - max) v. dh is a multiple of 4, at most 64; the head is
// walked in vec4 chunks because llvmpipe caps the loop iterations of an invocation at
// 65535 in all (the caller keeps N (3 dh / 4 + 2) below it).
// Words: 0 rows (B Tq), 1 N, 2 heads, 3 dh, 4 scale (f32). Invocation i: head i / groups,
// rows 4 (i % groups) .. + 3 with groups = ceil(rows / 4).
#import nn_bindings

const R: u32 = 4u;

fn kv4(o: u32) -> vec4<f32> {
    return vec4<f32>(src2[o], src2[o + 1u], src2[o + 2u], src2[o + 3u]);
}

// The four rows' scores against the key at ko (q already scaled; chunk c of row r at
// q[r * 16 + c]).
fn scores(q: ptr<function, array<vec4<f32>, 64>>, ko: u32, chunks: u32) -> vec4<f32> {
    var s = vec4<f32>(0.0);
    for (var c = 0u; c < chunks; c++) {
        let k = kv4(ko + 4u * c);
        s += vec4<f32>(dot((*q)[c], k), dot((*q)[16u + c], k), dot((*q)[32u + c], k), dot((*q)[48u + c], k));
    }
    return s;
}

// Small workgroups: there are only about (B Tq / 4) heads invocations, and they should
// spread over every core.
@compute @workgroup_size(16)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let rows = pu(0u);
    let n_tok = pu(1u);
    let heads = pu(2u);
    let dh = pu(3u);
    let groups = (rows + R - 1u) / R;
    let i = gid.x;
    if i >= groups * heads {
        return;
    }
    let h = i / groups;
    let r0 = (i % groups) * R;
    let inner = heads * dh;
    let scale = pf(4u);
    let chunks = dh / 4u;
    // q[r * 16 + c]: chunk c of row r0 + r (rows past the end repeat the last row)
    var q: array<vec4<f32>, 64>;
    for (var r = 0u; r < R; r++) {
        let qo = min(r0 + r, rows - 1u) * inner + h * dh;
        for (var c = 0u; c < chunks; c++) {
            let o = qo + 4u * c;
            q[r * 16u + c] = vec4<f32>(src[o], src[o + 1u], src[o + 2u], src[o + 3u]) * scale;
        }
    }
    var m = vec4<f32>(-3.4e38);
    for (var j = 0u; j < n_tok; j++) {
        m = max(m, scores(&q, j * 2u * inner + h * dh, chunks));
    }
    var acc: array<vec4<f32>, 64>;
    var z = vec4<f32>(0.0);
    for (var j = 0u; j < n_tok; j++) {
        let ko = j * 2u * inner + h * dh;
        let e = exp(scores(&q, ko, chunks) - m);
        z += e;
        let vo = ko + inner;
        for (var c = 0u; c < chunks; c++) {
            let v = kv4(vo + 4u * c);
            acc[c] += e.x * v;
            acc[16u + c] += e.y * v;
            acc[32u + c] += e.z * v;
            acc[48u + c] += e.w * v;
        }
    }
    for (var r = 0u; r < R; r++) {
        if r0 + r < rows {
            let qo = (r0 + r) * inner + h * dh;
            for (var c = 0u; c < chunks; c++) {
                let o = qo + 4u * c;
                let v = acc[r * 16u + c] / z[r];
                dst[o] = v.x;
                dst[o + 1u] = v.y;
                dst[o + 2u] = v.z;
                dst[o + 3u] = v.w;
            }
        }
    }
}
