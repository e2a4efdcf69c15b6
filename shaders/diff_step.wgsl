// One reverse diffusion step on (B, C, T), channels (x/W - 0.5, y/H - 0.5, sin, cos):
// x0 = clip((x - s1m eps) / sab, -1, 1), eps_hat = (x - sab x0) / s1m,
// x_prev = a x0 + c x + d eps_hat + sigma z, plus on guided steps scale * dJ/dx_t, the
// coverage gradient of the pose (from vis_grad, dJ/d(x, y, theta) in px) chained through
// the channel encoding and x0 = (x_t - s1m eps) / sab (eps held fixed); the clip passes the
// gradient straight through. Inpainting imposes the start pose on t = 0.
// src x_t, src2 eps, wt start channels (B, C), bias pose gradient (B T, 4), dst x_prev.
// Smoothness guidance (flag 8) descends S = sum_s |x0_{s+1} - 2 x0_s + x0_{s-1}|^2 over the
// position channels with weight word 15, through the same chain.
// Words: 0 n, 1 C, 2 T, 3 seed, 4 stream, 5 flags (1 inpaint, 2 guidance, 4 noise, 8 smooth),
//        6 sab, 7 s1m, 8 a, 9 c, 10 d, 11 sigma, 12 scale, 13 W, 14 H, 15 smooth (f32 from 6 on).
#import nn_bindings
#import rng

fn x0_at(i: u32) -> f32 {
    return clamp((src[i] - pf(7u) * src2[i]) / pf(6u), -1.0, 1.0);
}

// Second difference of x0 at time s of the row starting at `row` (0 outside 1..T-2).
fn accel(row: u32, s: i32, t_all: u32) -> f32 {
    if s < 1 || s > i32(t_all) - 2 {
        return 0.0;
    }
    let i = row + u32(s);
    return x0_at(i + 1u) - 2.0 * x0_at(i) + x0_at(i - 1u);
}

// invocations per workgroup (the host sizes its grids by it: Kernel::groups in nn.rs)
const WG: u32 = 64u;

@compute @workgroup_size(WG)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = gid.x;
    if i >= pu(0u) {
        return;
    }
    let c_all = pu(1u);
    let t_all = pu(2u);
    let t = i % t_all;
    let ch = (i / t_all) % c_all;
    let b = i / (c_all * t_all);
    let f = pu(5u);
    let x = src[i];
    let x0 = x0_at(i);
    let eps_hat = (x - pf(6u) * x0) / pf(7u);
    var y = pf(8u) * x0 + pf(9u) * x + pf(10u) * eps_hat;
    if (f & 4u) != 0u {
        y += pf(11u) * gauss(pu(3u), pu(4u), i);
    }
    if (f & 2u) != 0u {
        let g = (b * t_all + t) * 4u;
        var dj = 0.0;
        if ch == 0u {
            dj = bias[g] * pf(13u);
        } else if ch == 1u {
            dj = bias[g + 1u] * pf(14u);
        } else {
            let base = (b * c_all + 2u) * t_all + t;
            let s = x0_at(base);
            let co = x0_at(base + t_all);
            let r2 = max(s * s + co * co, 1e-6);
            if ch == 2u {
                dj = bias[g + 2u] * co / r2;
            } else {
                dj = -bias[g + 2u] * s / r2;
            }
        }
        y += pf(12u) * dj / pf(6u);
    }
    if (f & 8u) != 0u && ch < 2u {
        let row = i - t;
        let ti = i32(t);
        let ds = 2.0 * (accel(row, ti - 1, t_all) - 2.0 * accel(row, ti, t_all) + accel(row, ti + 1, t_all));
        y -= pf(15u) * ds / pf(6u);
    }
    if (f & 1u) != 0u && t == 0u {
        y = wt[b * c_all + ch];
    }
    dst[i] = y;
}
