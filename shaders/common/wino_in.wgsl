// The shared part of the Winograd input transforms nn_wino_in (F(4, 5)) and nn_wino3_in
// (F(3, 5)); src/kernels/nn/winograd.rs is their CPU twin. For input channel ci and the four tile
// columns n = 4 q .. 4 q + 3 (n = b tiles + tile), the including shader's transform writes the
// points V_p = B^T d of each column's inputs d_j = x[b, ci, MT tile - 2 + j] (0 outside 0..T),
// one vec4 of four columns per point, into the B operand of point p's GEMM: one panel matrix
// of Kd rows (gemm_direct.wgsl) per point, one after another. Columns past ncols get 0. Input
// channels of src (C1) come before those of src2 (C2). Invocation (ci, q) = ci quads + q over a
// 2-D grid of workgroups (so large batches stay under the 65535 workgroups of one dimension).
// Parameters: WinoInParams (kd = C1 + C2, point_stride = vec4s per point's matrix, tiles per
// batch element, quads = ceil(ncols / 4)).
#import panel

#import conv_ld

// The four columns' inputs, each from its own row (quads that straddle two batch elements or
// end past ncols), for the including shader's `transform_inputs` (its NIN inputs a tile): a loop
// over the columns, so the loads are written out once, not per column (llvmpipe's compile time
// grows faster than the code; BENCHMARKS.md).
fn spread(first: bool, rows: vec4<u32>, s0: vec4<i32>, ok: vec4<bool>, t: u32, at: u32, zs: u32) {
    var d: array<vec4<f32>, 8>;
    for (var i = 0u; i < 4u; i++) {
        d[0][i] = select(0.0, ld(first, rows[i], s0[i] + 0, t), ok[i]);
        d[1][i] = select(0.0, ld(first, rows[i], s0[i] + 1, t), ok[i]);
        d[2][i] = select(0.0, ld(first, rows[i], s0[i] + 2, t), ok[i]);
        d[3][i] = select(0.0, ld(first, rows[i], s0[i] + 3, t), ok[i]);
        d[4][i] = select(0.0, ld(first, rows[i], s0[i] + 4, t), ok[i]);
        d[5][i] = select(0.0, ld(first, rows[i], s0[i] + 5, t), ok[i]);
        d[6][i] = select(0.0, ld(first, rows[i], s0[i] + 6, t), ok[i]);
        if NIN > 7u {
            d[7][i] = select(0.0, ld(first, rows[i], s0[i] + 7, t), ok[i]);
        }
    }
    transform_inputs(d, at, zs);
}

// The columns' batch elements, first inputs and validity, and whether all four lie in one
// batch element.
struct Cols {
    b: vec4<u32>,
    s0: vec4<i32>,
    ok: vec4<bool>,
    together: bool,
}

fn columns(n: vec4<u32>, m: u32) -> Cols {
    let ncols = prm.ncols;
    let tb = prm.tiles;
    let ok = n < vec4<u32>(ncols);
    let nc = min(n, vec4<u32>(ncols - 1u));
    let b = nc / tb;
    let s0 = vec4<i32>(m * (nc % tb)) - vec4<i32>(2);
    return Cols(b, s0, ok, all(ok) && b.x == b.w);
}

// Inputs s .. s + 3 of a row (see ld).
fn ld4(first: bool, row: u32, s: i32, t: u32) -> vec4<f32> {
    return vec4<f32>(ld(first, row, s, t), ld(first, row, s + 1, t), ld(first, row, s + 2, t),
                     ld(first, row, s + 3, t));
}

// Channel c of the source's cn channels (`first`: src, else src2) at the four columns n,
// stored at `at` and the matrices of the other points after it: the including shader's
// `together` where the columns lie in one batch element (each input loaded once), else its
// `spread` (each column from its own row).
fn quad(first: bool, c: u32, cn: u32, n: vec4<u32>, at: u32) {
    let t = prm.t;
    let zs = prm.point_stride;
    let k = columns(n, MT);
    if k.together {
        together(first, (k.b.x * cn + c) * t, k.s0.x, t, at, zs);
    } else {
        spread(first, (k.b * cn + vec4<u32>(c)) * t, k.s0, k.ok, t, at, zs);
    }
}

#import grid2d

// keep in sync with WinoInParams in src/kernels/nn/params.rs
struct WinoInParams {
    ncols: u32,
    kd: u32,
    point_stride: u32,
    c1: u32,
    c2: u32,
    t: u32,
    tiles: u32,
    quads: u32,
}

@group(0) @binding(0) var<uniform> prm: WinoInParams;

@compute @workgroup_size(WG)
fn main(@builtin(workgroup_id) wg: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
        @builtin(local_invocation_index) li: u32) {
    let quads = prm.quads;
    let kd = prm.kd;
    let id = grid_id(wg, nwg, li);
    if id >= quads * kd {
        return;
    }
    let q = id % quads;
    let ci = id / quads;
    let c1 = prm.c1;
    let c2 = prm.c2;
    let n = vec4<u32>(4u * q) + vec4<u32>(0u, 1u, 2u, 3u);
    let at = panel_at(q, ci, kd);
    // the source is chosen by a literal (see conv_ld.wgsl)
    if ci < c1 {
        quad(true, ci, c1, n, at);
    } else {
        quad(false, ci - c1, c2, n, at);
    }
}
