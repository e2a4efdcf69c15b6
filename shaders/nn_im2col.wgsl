// The B operand of nn_gemm, Kd x N in 32-column panels (see gemm_direct.wgsl), from
//   mode 0: Conv1d / ConvTranspose1d input concat(src (C1), src2 (C2)) of (B, C, Tin):
//           row kk = ci K + j, column n = b Tout + t (mode 4, the same for Conv1ds with
//           K <= 5 and stride 1 or 2, runs as nn_im2col_conv, four columns an invocation);
//   mode 1: a strided matrix x[(n / T) sb + (n % T) st + i si] (Linear), optionally Mish'ed;
//   mode 2: Conv2d 3 x 3 stride 2 pad 1 of src (1, C, H, W): row kk = (ci 3 + ky) 3 + kx,
//           column n = oy Wo + ox;
//   mode 3: non-overlapping P x P patches of images src (B, C, S, S) (CLIP's patch embedding):
//           row kk = (c P + ky) P + kx, column n = (b G + py) G + px, G = S / P.
// One invocation per column (x = n). Parameters (common/im2col_params.wgsl): the mode, N4, Kd,
// N, and the fields of the mode: IM2COL_CONV c1, c2, tin, tout, k, stride, pad, transposed;
// IM2COL_LINEAR lin_*; IM2COL_CONV2D img_*; IM2COL_PATCHES patch_*.
#import im2col_params
#import nn_bindings
#import panel

fn conv1d_at(ci: u32, j: u32, b: u32, t: u32) -> f32 {
    let c1 = prm.c1;
    let c2 = prm.c2;
    let tin = prm.tin;
    let stride = prm.stride;
    let pad = prm.pad;
    var tt: i32;
    if prm.transposed != 0u {
        let num = i32(t) + i32(pad) - i32(j);
        if num < 0 || (num % i32(stride)) != 0 {
            return 0.0;
        }
        tt = num / i32(stride);
    } else {
        tt = i32(t * stride + j) - i32(pad);
    }
    if tt < 0 || tt >= i32(tin) {
        return 0.0;
    }
    if ci < c1 {
        return src[(b * c1 + ci) * tin + u32(tt)];
    }
    return src2[(b * c2 + ci - c1) * tin + u32(tt)];
}

// invocations per workgroup (the host sizes its grids by it: Kernel::groups in src/kernels/nn/mod.rs)
const WG: u32 = 64u;

@compute @workgroup_size(WG)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    // one invocation per column n walks its whole column (kk counted up through nested loops,
    // no per-element division); the padding columns past N are left as they are (nn_gemm drops
    // their outputs)
    let n = gid.x;
    if n >= prm.n {
        return;
    }
    let mode = prm.mode;
    // (kk, n) lies at at0 + 4 PANEL kk: value n % 4 of vec4 column n / 4 of the panel layout
    let at0 = 4u * panel_at(n / 4u, 0u, prm.kd) + n % 4u;
    var kk = 0u;
    if mode == IM2COL_CONV {
        let tout = prm.tout;
        let b = n / tout;
        let t = n % tout;
        let k = prm.k;
        let cin = prm.c1 + prm.c2;
        for (var ci = 0u; ci < cin; ci++) {
            for (var j = 0u; j < k; j++) {
                dst[at0 + kk * 4u * PANEL] = conv1d_at(ci, j, b, t);
                kk++;
            }
        }
    } else if mode == IM2COL_LINEAR {
        let t = prm.lin_t;
        let si = prm.lin_si;
        let mish_in = prm.lin_mish != 0u;
        var at = (n / t) * prm.lin_sb + (n % t) * prm.lin_st;
        for (kk = 0u; kk < prm.kd; kk++) {
            var v = src[at];
            if mish_in {
                v = mish(v);
            }
            dst[at0 + kk * 4u * PANEL] = v;
            at += si;
        }
    } else if mode == IM2COL_CONV2D {
        let h = prm.img_h;
        let w = prm.img_w;
        let wo = prm.img_wo;
        let cin = prm.kd / 9u;
        let iy0 = i32((n / wo) * 2u) - 1;
        let ix0 = i32((n % wo) * 2u) - 1;
        for (var ci = 0u; ci < cin; ci++) {
            for (var ky = 0; ky < 3; ky++) {
                for (var kx = 0; kx < 3; kx++) {
                    let iy = iy0 + ky;
                    let ix = ix0 + kx;
                    var v = 0.0;
                    if iy >= 0 && ix >= 0 && iy < i32(h) && ix < i32(w) {
                        v = src[(ci * h + u32(iy)) * w + u32(ix)];
                    }
                    dst[at0 + kk * 4u * PANEL] = v;
                    kk++;
                }
            }
        }
    } else {
        let c_all = prm.patch_c;
        let sz = prm.patch_s;
        let pp = prm.patch_p;
        let g = sz / pp;
        let b = n / (g * g);
        let py = (n / g) % g;
        let px = n % g;
        for (var c = 0u; c < c_all; c++) {
            for (var ky = 0u; ky < pp; ky++) {
                let row = ((b * c_all + c) * sz + py * pp + ky) * sz + px * pp;
                for (var kx = 0u; kx < pp; kx++) {
                    dst[at0 + kk * 4u * PANEL] = src[row + kx];
                    kk++;
                }
            }
        }
    }
}
