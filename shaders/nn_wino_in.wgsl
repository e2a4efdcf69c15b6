// Winograd F(4, 5) input transform (src/kernels/winograd.rs, the CPU twin): for input channel
// ci and the four tile columns n = 4 q .. 4 q + 3 (n = b tiles + tile), the 8 points
// V_p = B^T d of each column's inputs d_j = x[b, ci, 4 tile - 2 + j] (0 outside 0..T), one vec4
// of four columns per point, into the B operand of point p's GEMM: 8 panel matrices of Kd rows
// (gemm_direct.wgsl) one after another. Columns past ncols get 0. Input channels of src (C1)
// come before those of src2 (C2). Invocation (ci, q) = ci quads + q over a 2-D grid of
// workgroups (so large batches stay under the 65535 workgroups of one dimension).
// Words: 1 ncols, 2 Kd = C1 + C2, 3 vec4s per point's matrix, 4 C1, 5 C2, 6 T, 7 tiles per
// batch element, 8 quads = ceil(ncols / 4).
struct NnParams {
    w: array<vec4<u32>, 4>,
}

@group(0) @binding(0) var<uniform> prm: NnParams;
@group(0) @binding(1) var<storage, read> src: array<f32>;
@group(0) @binding(2) var<storage, read> src2: array<f32>;
@group(0) @binding(7) var<storage, read_write> dst: array<vec4<f32>>;

fn pu(i: u32) -> u32 {
    return prm.w[i / 4u][i % 4u];
}

#import panel

#import conv_ld

// The transform of four columns at once (d_j: input j of each column) and its 8 stores.
fn transform(d0: vec4<f32>, d1: vec4<f32>, d2: vec4<f32>, d3: vec4<f32>, d4: vec4<f32>, d5: vec4<f32>,
             d6: vec4<f32>, d7: vec4<f32>, at: u32, zs: u32) {
    // rows 1 / 2, 3 / 4 and 5 / 6 of B^T are even +- odd parts
    let e1 = (17.0 / 18.0) * d4 - (2.0 / 9.0) * (d2 + d6);
    let o1 = (17.0 / 18.0) * d3 - (2.0 / 9.0) * (d1 + d5);
    let e3 = (1.0 / 360.0) * d2 - (1.0 / 72.0) * d4 + (1.0 / 90.0) * d6;
    let o3 = (1.0 / 180.0) * d1 - (1.0 / 36.0) * d3 + (1.0 / 45.0) * d5;
    let e5 = (128.0 / 45.0) * d2 - (32.0 / 9.0) * d4 + (32.0 / 45.0) * d6;
    let o5 = (64.0 / 45.0) * d1 - (16.0 / 9.0) * d3 + (16.0 / 45.0) * d5;
    dst[at] = d0 - d6 + 5.25 * (d4 - d2);
    dst[at + zs] = e1 + o1;
    dst[at + 2u * zs] = e1 - o1;
    dst[at + 3u * zs] = e3 + o3;
    dst[at + 4u * zs] = e3 - o3;
    dst[at + 5u * zs] = e5 + o5;
    dst[at + 6u * zs] = e5 - o5;
    dst[at + 7u * zs] = d7 - d1 + 5.25 * (d3 - d5);
}

// Input j of each of four columns, column i from its own row and start (ok false: 0).
fn apart(first: bool, rows: vec4<u32>, s0: vec4<i32>, ok: vec4<bool>, j: i32, t: u32) -> vec4<f32> {
    let s = s0 + vec4<i32>(j);
    let v = vec4<f32>(ld(first, rows.x, s.x, t), ld(first, rows.y, s.y, t), ld(first, rows.z, s.z, t),
                      ld(first, rows.w, s.w, t));
    return select(vec4<f32>(0.0), v, ok);
}

// Channel c of the source's cn channels (`first`: src, else src2) at the four columns n: the
// transform of each column's 8 inputs, stored at `at` and the 7 matrices after it.
fn quad(first: bool, c: u32, cn: u32, n: vec4<u32>, at: u32) {
    let ncols = pu(1u);
    let t = pu(6u);
    let tb = pu(7u);
    let zs = pu(3u);
    let ok = n < vec4<u32>(ncols);
    let nc = min(n, vec4<u32>(ncols - 1u));
    let b = nc / tb;
    let s0 = vec4<i32>(4u * (nc % tb)) - vec4<i32>(2);
    if all(ok) && b.x == b.w {
        // one batch element: the four tiles' 20 inputs, each loaded once
        let row = (b.x * cn + c) * t;
        let s = s0.x;
        let w0 = ld(first, row, s, t);
        let w1 = ld(first, row, s + 1, t);
        let w2 = ld(first, row, s + 2, t);
        let w3 = ld(first, row, s + 3, t);
        let w4 = ld(first, row, s + 4, t);
        let w5 = ld(first, row, s + 5, t);
        let w6 = ld(first, row, s + 6, t);
        let w7 = ld(first, row, s + 7, t);
        let w8 = ld(first, row, s + 8, t);
        let w9 = ld(first, row, s + 9, t);
        let w10 = ld(first, row, s + 10, t);
        let w11 = ld(first, row, s + 11, t);
        let w12 = ld(first, row, s + 12, t);
        let w13 = ld(first, row, s + 13, t);
        let w14 = ld(first, row, s + 14, t);
        let w15 = ld(first, row, s + 15, t);
        let w16 = ld(first, row, s + 16, t);
        let w17 = ld(first, row, s + 17, t);
        let w18 = ld(first, row, s + 18, t);
        let w19 = ld(first, row, s + 19, t);
        transform(vec4<f32>(w0, w4, w8, w12), vec4<f32>(w1, w5, w9, w13), vec4<f32>(w2, w6, w10, w14),
                  vec4<f32>(w3, w7, w11, w15), vec4<f32>(w4, w8, w12, w16), vec4<f32>(w5, w9, w13, w17),
                  vec4<f32>(w6, w10, w14, w18), vec4<f32>(w7, w11, w15, w19), at, zs);
    } else {
        // columns in different batch elements or past ncols: each reads its own row
        let rows = (b * cn + vec4<u32>(c)) * t;
        transform(apart(first, rows, s0, ok, 0, t), apart(first, rows, s0, ok, 1, t), apart(first, rows, s0, ok, 2, t),
                  apart(first, rows, s0, ok, 3, t), apart(first, rows, s0, ok, 4, t), apart(first, rows, s0, ok, 5, t),
                  apart(first, rows, s0, ok, 6, t), apart(first, rows, s0, ok, 7, t), at, zs);
    }
}

// invocations per workgroup (the host sizes its grids by it)
const WG: u32 = 64u;

@compute @workgroup_size(WG)
fn main(@builtin(workgroup_id) wg: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
        @builtin(local_invocation_index) li: u32) {
    let quads = pu(8u);
    let kd = pu(2u);
    let id = (wg.y * nwg.x + wg.x) * WG + li;
    if id >= quads * kd {
        return;
    }
    let q = id % quads;
    let ci = id / quads;
    let c1 = pu(4u);
    let c2 = pu(5u);
    let n = vec4<u32>(4u * q) + vec4<u32>(0u, 1u, 2u, 3u);
    let at = panel_at(q, ci, kd);
    // the source is chosen by a literal (see conv_ld.wgsl)
    if ci < c1 {
        quad(true, ci, c1, n, at);
    } else {
        quad(false, ci - c1, c2, n, at);
    }
}
