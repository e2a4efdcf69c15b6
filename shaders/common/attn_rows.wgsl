// Shared by the attention-rows kernels (nn_attn_rows, nn_attn_rows_sg): an invocation holds
// R = 4 query rows of one head and batch element. Parameters: AttnRowsParams (nn_attn_rows.wgsl).
#import nn_bindings

// keep in sync with AttnRowsParams in src/kernels/nn/params.rs
struct AttnRowsParams {
    rows: u32,
    keys: u32,
    heads: u32,
    dh: u32,
    scale: f32,
    q_stride: u32,
    kv_stride: u32,
    k_off: u32,
    v_off: u32,
    seq: u32,
    kv_per_batch: u32,
    causal: u32,
}

@group(0) @binding(0) var<uniform> prm: AttnRowsParams;

const R: u32 = 4u;

// Four consecutive values of src2 (keys / values) from o.
fn kv4(o: u32) -> vec4<f32> {
    return vec4<f32>(src2[o], src2[o + 1u], src2[o + 2u], src2[o + 3u]);
}

// Row groups of R rows per batch element, ceil(L / R).
fn row_groups() -> u32 {
    return (prm.seq + R - 1u) / R;
}

// Invocation i of a grid with `per` invocations per (head, batch element), heads outermost:
// (head, batch element, index within them), or x = heads past the grid's end.
fn grid_slot(i: u32, per: u32) -> vec3<u32> {
    let seq = prm.seq;
    let n = per * ((prm.rows + seq - 1u) / seq);
    if i >= n * prm.heads {
        return vec3<u32>(prm.heads, 0u, 0u);
    }
    return vec3<u32>(i / n, (i % n) / per, (i % n) % per);
}

// The invocation's rows of batch element b: at positions l0.. in it, the last one that
// exists (rows past the batch element or the end repeat it), and each row's position.
struct RowGroup {
    l0: u32,
    last: u32,
    pos: vec4<u32>,
}

fn row_group(b: u32, l0: u32) -> RowGroup {
    let seq = prm.seq;
    let last = min(min(seq, l0 + R), prm.rows - b * seq) - 1u;
    let pos = vec4<u32>(l0, min(l0 + 1u, last), min(l0 + 2u, last), min(l0 + 3u, last));
    return RowGroup(l0, last, pos);
}

// q[r * 16 + c] = chunk c of row r of the group for head h, scaled.
fn load_q(q: ptr<function, array<vec4<f32>, 64>>, b: u32, g: RowGroup, h: u32) {
    let dh = prm.dh;
    let scale = prm.scale;
    for (var r = 0u; r < R; r++) {
        let qo = (b * prm.seq + g.pos[r]) * prm.q_stride + h * dh;
        for (var c = 0u; c < dh / 4u; c++) {
            let o = qo + 4u * c;
            (*q)[r * 16u + c] = vec4<f32>(src[o], src[o + 1u], src[o + 2u], src[o + 3u]) * scale;
        }
    }
}

// Writes acc[r * 16 + c] / z[r] for the group's rows that exist (output row stride heads dh).
fn store_rows(acc: ptr<function, array<vec4<f32>, 64>>, z: vec4<f32>, b: u32, g: RowGroup, h: u32) {
    let dh = prm.dh;
    let out_stride = prm.heads * dh;
    for (var r = 0u; r < R; r++) {
        if g.l0 + r <= g.last {
            let qo = (b * prm.seq + g.l0 + r) * out_stride + h * dh;
            for (var c = 0u; c < dh / 4u; c++) {
                let o = qo + 4u * c;
                let v = (*acc)[r * 16u + c] / z[r];
                dst[o] = v.x;
                dst[o + 1u] = v.y;
                dst[o + 2u] = v.z;
                dst[o + 3u] = v.w;
            }
        }
    }
}
