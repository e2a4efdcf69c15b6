// nn_attn_rows for adapters whose subgroups have exactly 8 lanes (llvmpipe on AVX2): same
// parameters, inputs and result, one pass over the keys (online softmax) and the keys shared by
// the lanes of a subgroup. The 8 lanes of a subgroup work on the same head and batch element
// (the row groups of each are padded to a multiple of 8 invocations), so they read the same
// keys: each lane loads the key and value of one of 8 consecutive keys, and the 8 are walked
// unrolled, each taken from its lane with subgroupBroadcast at a constant lane. On llvmpipe a
// storage load with a per-lane address is a loop over the lanes, so this loads each key once
// per subgroup instead of once per lane and pass (about 8 x 1.5 fewer loads).
// Online softmax: a block's scores raise the running maximum m of each row, and the sums so
// far are scaled by exp(m_old - m_new) before the block's exp(score - m_new) are added.
// Invocation i: head i / (batches gp), batch element and four rows from the rest, with
// groups = ceil(L / 4) row groups per batch element padded to gp = 8 ceil(groups / 8); the
// padding lanes take part in the loads and write nothing.
#import attn_rows

// The four rows' partial scores (chunks q0..q3) against key chunk k.
fn sc(q0: vec4<f32>, q1: vec4<f32>, q2: vec4<f32>, q3: vec4<f32>, k: vec4<f32>) -> vec4<f32> {
    return vec4<f32>(dot(q0, k), dot(q1, k), dot(q2, k), dot(q3, k));
}

// exp(s - m) for the rows that see key j (j < n and, with `causal`, j <= the row's
// position), 0 for the others.
fn weight(s: vec4<f32>, m: vec4<f32>, j: u32, n: u32, pos: vec4<u32>, causal: bool) -> vec4<f32> {
    let hidden = (vec4<u32>(j) > pos) & vec4<bool>(causal);
    return select(exp(s - m), vec4<f32>(0.0), hidden | vec4<bool>(j >= n));
}

// s where the rows see key j, else the lowest score (see weight).
fn visible(s: vec4<f32>, j: u32, n: u32, pos: vec4<u32>, causal: bool) -> vec4<f32> {
    let hidden = (vec4<u32>(j) > pos) & vec4<bool>(causal);
    return select(s, vec4<f32>(-3.4e38), hidden | vec4<bool>(j >= n));
}

// invocations per workgroup (the host sizes its grids by it: Kernel::groups in src/kernels/nn/mod.rs)
const WG: u32 = 16u;

@compute @workgroup_size(WG)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(subgroup_invocation_id) sg_lane: u32) {
    let dh = prm.dh;
    let groups = row_groups();
    // the grid is a multiple of 8 invocations: whole subgroups return here
    let slot = grid_slot(gid.x, (groups + 7u) / 8u * 8u);
    if slot.x >= prm.heads {
        return;
    }
    let h = slot.x;
    let b = slot.y;
    let g = slot.z;
    let writes = g < groups;
    // padding lanes repeat the last group
    let rg = row_group(b, min(g, groups - 1u) * R);
    let pos = rg.pos;
    let chunks = dh / 4u;
    let kv_stride = prm.kv_stride;
    let causal = prm.causal != 0u;
    // the same for all lanes of the subgroup (a row's causal limit is applied per lane)
    let n_tok = prm.keys;
    let kv0 = b * prm.kv_per_batch * kv_stride + h * dh;
    let k_off = prm.k_off;
    let v_off = prm.v_off;
    let lane = sg_lane % 8u;
    // q[r * 16 + c]: chunk c of row r (rows past the last repeat it)
    var q: array<vec4<f32>, 64>;
    load_q(&q, b, rg, h);
    var m = vec4<f32>(-3.4e38);
    var z = vec4<f32>(0.0);
    var acc: array<vec4<f32>, 64>;
    var kc: array<vec4<f32>, 16>;
    var vc: array<vec4<f32>, 16>;
    for (var j0 = 0u; j0 < n_tok; j0 += 8u) {
        // this lane's key of the block (past the end: the last key, weighted 0)
        let ko = kv0 + min(j0 + lane, n_tok - 1u) * kv_stride;
        for (var c = 0u; c < chunks; c++) {
            kc[c] = kv4(ko + k_off + 4u * c);
            vc[c] = kv4(ko + v_off + 4u * c);
        }
        var s0 = vec4<f32>(0.0);
        var s1 = vec4<f32>(0.0);
        var s2 = vec4<f32>(0.0);
        var s3 = vec4<f32>(0.0);
        var s4 = vec4<f32>(0.0);
        var s5 = vec4<f32>(0.0);
        var s6 = vec4<f32>(0.0);
        var s7 = vec4<f32>(0.0);
        for (var c = 0u; c < chunks; c++) {
            let q0 = q[c];
            let q1 = q[16u + c];
            let q2 = q[32u + c];
            let q3 = q[48u + c];
            let k = kc[c];
            s0 += sc(q0, q1, q2, q3, subgroupBroadcast(k, 0u));
            s1 += sc(q0, q1, q2, q3, subgroupBroadcast(k, 1u));
            s2 += sc(q0, q1, q2, q3, subgroupBroadcast(k, 2u));
            s3 += sc(q0, q1, q2, q3, subgroupBroadcast(k, 3u));
            s4 += sc(q0, q1, q2, q3, subgroupBroadcast(k, 4u));
            s5 += sc(q0, q1, q2, q3, subgroupBroadcast(k, 5u));
            s6 += sc(q0, q1, q2, q3, subgroupBroadcast(k, 6u));
            s7 += sc(q0, q1, q2, q3, subgroupBroadcast(k, 7u));
        }
        let top = max(
            max(max(visible(s0, j0, n_tok, pos, causal), visible(s1, j0 + 1u, n_tok, pos, causal)),
                max(visible(s2, j0 + 2u, n_tok, pos, causal), visible(s3, j0 + 3u, n_tok, pos, causal))),
            max(max(visible(s4, j0 + 4u, n_tok, pos, causal), visible(s5, j0 + 5u, n_tok, pos, causal)),
                max(visible(s6, j0 + 6u, n_tok, pos, causal), visible(s7, j0 + 7u, n_tok, pos, causal))));
        let mn = max(m, top);
        let f = exp(m - mn);
        m = mn;
        let e0 = weight(s0, mn, j0, n_tok, pos, causal);
        let e1 = weight(s1, mn, j0 + 1u, n_tok, pos, causal);
        let e2 = weight(s2, mn, j0 + 2u, n_tok, pos, causal);
        let e3 = weight(s3, mn, j0 + 3u, n_tok, pos, causal);
        let e4 = weight(s4, mn, j0 + 4u, n_tok, pos, causal);
        let e5 = weight(s5, mn, j0 + 5u, n_tok, pos, causal);
        let e6 = weight(s6, mn, j0 + 6u, n_tok, pos, causal);
        let e7 = weight(s7, mn, j0 + 7u, n_tok, pos, causal);
        z = z * f + ((e0 + e1) + (e2 + e3)) + ((e4 + e5) + (e6 + e7));
        for (var c = 0u; c < chunks; c++) {
            let v = vc[c];
            let v0 = subgroupBroadcast(v, 0u);
            let v1 = subgroupBroadcast(v, 1u);
            let v2 = subgroupBroadcast(v, 2u);
            let v3 = subgroupBroadcast(v, 3u);
            let v4 = subgroupBroadcast(v, 4u);
            let v5 = subgroupBroadcast(v, 5u);
            let v6 = subgroupBroadcast(v, 6u);
            let v7 = subgroupBroadcast(v, 7u);
            acc[c] = acc[c] * f.x + e0.x * v0 + e1.x * v1 + e2.x * v2 + e3.x * v3 + e4.x * v4
                + e5.x * v5 + e6.x * v6 + e7.x * v7;
            acc[16u + c] = acc[16u + c] * f.y + e0.y * v0 + e1.y * v1 + e2.y * v2 + e3.y * v3
                + e4.y * v4 + e5.y * v5 + e6.y * v6 + e7.y * v7;
            acc[32u + c] = acc[32u + c] * f.z + e0.z * v0 + e1.z * v1 + e2.z * v2 + e3.z * v3
                + e4.z * v4 + e5.z * v5 + e6.z * v6 + e7.z * v7;
            acc[48u + c] = acc[48u + c] * f.w + e0.w * v0 + e1.w * v1 + e2.w * v2 + e3.w * v3
                + e4.w * v4 + e5.w * v5 + e6.w * v6 + e7.w * v7;
        }
    }
    if writes {
        store_rows(&acc, z, b, rg, h);
    }
}
