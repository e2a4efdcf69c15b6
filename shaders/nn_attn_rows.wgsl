// Attention for CPU adapters (the direct path), barrier-free: out = softmax(q k^T scale) v per
// head, one invocation per head and four query rows, walking the keys with no workgroup
// memory and no barriers (barriers switch every invocation of a workgroup on llvmpipe); each
// key chunk is loaded once for the four rows. Pass 1 finds each row's largest score, pass 2
// sums exp(score - max) and exp(score - max) v. Serves
//   - the UNet's cross-attention (the result of nn_xattn.wgsl): q (rows, heads dh) in src, all
//     rows share the N keys of kv (N, 2 heads dh) in src2;
//   - CLIP's self-attention (the result of nn_mha.wgsl): q, k and v are column blocks of the
//     rows of qkv (B L, 3 D), bound as both src and src2; each row sees the L keys of its own
//     batch element, or with `causal` only keys j <= its position.
// dh is a multiple of 4, at most 64; the head is walked in vec4 chunks because llvmpipe caps
// the loop iterations of an invocation at 65535 in all (the caller keeps N (3 dh / 4 + 2) + dh
// below it).
// Parameters (AttnRowsParams): `keys` per row, `q_stride` / `kv_stride` the row strides, `k_off` /
// `v_off` the offsets of k and v in a kv row, `seq` rows per batch element (the rows of one
// batch element share their keys), `kv_per_batch` kv rows per batch element (0: every batch
// element reads the same keys), `causal`. The output row stride is heads dh.
// Invocation i: head i / (batches groups), batch element and four rows from the rest, with
// groups = ceil(L / 4) per batch element.
#import attn_rows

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

// Small workgroups: there are only about (rows / 4) heads invocations, and they should
// spread over every core.
// invocations per workgroup (the host sizes its grids by it: Kernel::groups in src/kernels/nn/mod.rs)
const WG: u32 = 16u;

@compute @workgroup_size(WG)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let dh = prm.dh;
    let slot = grid_slot(gid.x, row_groups());
    if slot.x >= prm.heads {
        return;
    }
    let h = slot.x;
    let b = slot.y;
    let g = row_group(b, slot.z * R);
    let pos = g.pos;
    let chunks = dh / 4u;
    let kv_stride = prm.kv_stride;
    let causal = prm.causal != 0u;
    var n_tok = prm.keys;
    if causal {
        n_tok = min(n_tok, g.last + 1u);
    }
    let kv0 = b * prm.kv_per_batch * kv_stride + h * dh;
    let k_off = prm.k_off;
    let v_off = prm.v_off;
    // q[r * 16 + c]: chunk c of row r (rows past the last repeat it)
    var q: array<vec4<f32>, 64>;
    load_q(&q, b, g, h);
    var m = vec4<f32>(-3.4e38);
    for (var j = 0u; j < n_tok; j++) {
        let s = scores(&q, kv0 + j * kv_stride + k_off, chunks);
        // a row past its causal limit ignores the key
        m = max(m, select(s, vec4<f32>(-3.4e38), (vec4<u32>(j) > pos) & vec4<bool>(causal)));
    }
    var acc: array<vec4<f32>, 64>;
    var z = vec4<f32>(0.0);
    for (var j = 0u; j < n_tok; j++) {
        let ko = kv0 + j * kv_stride;
        var e = exp(scores(&q, ko + k_off, chunks) - m);
        e = select(e, vec4<f32>(0.0), (vec4<u32>(j) > pos) & vec4<bool>(causal));
        z += e;
        let vo = ko + v_off;
        for (var c = 0u; c < chunks; c++) {
            let v = kv4(vo + 4u * c);
            acc[c] += e.x * v;
            acc[16u + c] += e.y * v;
            acc[32u + c] += e.z * v;
            acc[48u + c] += e.w * v;
        }
    }
    store_rows(&acc, z, b, g, h);
}
