// The B operand of nn_gemm for a Conv1d with K <= 5 and stride 1 or 2 (every non-transposed
// convolution of the UNet), the same matrix as nn_im2col mode 0 (row kk = ci K + j, column n =
// b Tout + t, in the 32-column panels of gemm_direct.wgsl), four columns an invocation written
// as one vec4 per row (the padding columns N..N4 get 0). Where the four columns lie in one
// batch element, each input channel's window of 3 stride + K inputs is loaded once and feeds
// all K taps (8 loads for K = 5 instead of 20): on llvmpipe every storage access with a
// per-lane address is a loop over the lanes, and this kernel is nothing but such accesses.
// Input channels of src and of src2 are walked in two loops, so no access picks its buffer per
// lane.
// Parameters: the IM2COL_CONV fields of Im2colParams (the mode, IM2COL_CONV_QUADS, is unread).
#import im2col_params
#import conv_ld

#import panel

// Row kk of quad q, in the panels of the GEMM's B operand.
fn put(kk: u32, q: u32, v: vec4<f32>) {
    dst[panel_at(q, kk, prm.kd)] = v;
}

// Rows kk0 .. kk0 + K of quad q for one input channel, all four columns in one batch element:
// the window w_i = x[base + i] and tap j = (w_j, w_(j+s), w_(j+2s), w_(j+3s)); stride 1.
fn taps_shared1(first: bool, row: u32, base: i32, tin: u32, kk0: u32, q: u32) {
    let k = prm.k;
    let w0 = ld(first, row, base, tin);
    let w1 = ld(first, row, base + 1, tin);
    let w2 = ld(first, row, base + 2, tin);
    let w3 = ld(first, row, base + 3, tin);
    put(kk0, q, vec4<f32>(w0, w1, w2, w3));
    if k < 2u {
        return;
    }
    let w4 = ld(first, row, base + 4, tin);
    put(kk0 + 1u, q, vec4<f32>(w1, w2, w3, w4));
    if k < 3u {
        return;
    }
    let w5 = ld(first, row, base + 5, tin);
    put(kk0 + 2u, q, vec4<f32>(w2, w3, w4, w5));
    if k < 4u {
        return;
    }
    let w6 = ld(first, row, base + 6, tin);
    put(kk0 + 3u, q, vec4<f32>(w3, w4, w5, w6));
    if k < 5u {
        return;
    }
    let w7 = ld(first, row, base + 7, tin);
    put(kk0 + 4u, q, vec4<f32>(w4, w5, w6, w7));
}

// The same at stride 2.
fn taps_shared2(first: bool, row: u32, base: i32, tin: u32, kk0: u32, q: u32) {
    let k = prm.k;
    let w0 = ld(first, row, base, tin);
    let w1 = ld(first, row, base + 1, tin);
    let w2 = ld(first, row, base + 2, tin);
    let w3 = ld(first, row, base + 3, tin);
    let w4 = ld(first, row, base + 4, tin);
    let w5 = ld(first, row, base + 5, tin);
    let w6 = ld(first, row, base + 6, tin);
    put(kk0, q, vec4<f32>(w0, w2, w4, w6));
    if k < 2u {
        return;
    }
    let w7 = ld(first, row, base + 7, tin);
    put(kk0 + 1u, q, vec4<f32>(w1, w3, w5, w7));
    if k < 3u {
        return;
    }
    let w8 = ld(first, row, base + 8, tin);
    put(kk0 + 2u, q, vec4<f32>(w2, w4, w6, w8));
    if k < 4u {
        return;
    }
    let w9 = ld(first, row, base + 9, tin);
    put(kk0 + 3u, q, vec4<f32>(w3, w5, w7, w9));
    if k < 5u {
        return;
    }
    let w10 = ld(first, row, base + 10, tin);
    put(kk0 + 4u, q, vec4<f32>(w4, w6, w8, w10));
}

// One input channel's rows, all four columns in one batch element.
fn taps_shared(first: bool, row: u32, base: i32, tin: u32, kk0: u32, q: u32) {
    if prm.stride == 1u {
        taps_shared1(first, row, base, tin, kk0, q);
    } else {
        taps_shared2(first, row, base, tin, kk0, q);
    }
}

// The same rows where the columns may lie in different batch elements or past N: column i
// reads the row at rows[i] from its own start t0[i] (ok[i] false: 0).
fn taps_apart(first: bool, rows: vec4<u32>, t0: vec4<i32>, ok: vec4<bool>, tin: u32, kk0: u32, q: u32) {
    for (var j = 0u; j < prm.k; j++) {
        let tt = t0 + vec4<i32>(i32(j));
        let v = vec4<f32>(
            ld(first, rows.x, tt.x, tin),
            ld(first, rows.y, tt.y, tin),
            ld(first, rows.z, tt.z, tin),
            ld(first, rows.w, tt.w, tin),
        );
        put(kk0 + j, q, select(vec4<f32>(0.0), v, ok));
    }
}

// invocations per workgroup (the host sizes its grids by it: Kernel::groups in src/kernels/nn/mod.rs)
const WG: u32 = 64u;

@compute @workgroup_size(WG)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let q = gid.x;
    if q >= prm.n4 / 4u {
        return;
    }
    let n_all = prm.n;
    let tout = prm.tout;
    let k = prm.k;
    let c1 = prm.c1;
    let c2 = prm.c2;
    let tin = prm.tin;
    let s = prm.stride;
    let pad = i32(prm.pad);
    let n = vec4<u32>(4u * q) + vec4<u32>(0u, 1u, 2u, 3u);
    let ok = n < vec4<u32>(n_all);
    let nc = min(n, vec4<u32>(n_all - 1u));
    let b = nc / tout;
    let t0 = vec4<i32>((nc % tout) * s) - vec4<i32>(pad);
    if all(ok) && b.x == b.w {
        for (var ci = 0u; ci < c1; ci++) {
            taps_shared(true, (b.x * c1 + ci) * tin, t0.x, tin, ci * k, q);
        }
        for (var ci = 0u; ci < c2; ci++) {
            taps_shared(false, (b.x * c2 + ci) * tin, t0.x, tin, (c1 + ci) * k, q);
        }
    } else {
        for (var ci = 0u; ci < c1; ci++) {
            taps_apart(true, (b * c1 + vec4<u32>(ci)) * tin, t0, ok, tin, ci * k, q);
        }
        for (var ci = 0u; ci < c2; ci++) {
            taps_apart(false, (b * c2 + vec4<u32>(ci)) * tin, t0, ok, tin, (c1 + ci) * k, q);
        }
    }
}
