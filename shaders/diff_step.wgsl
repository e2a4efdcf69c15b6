// One reverse diffusion step on (B, C, T), channels (x/W - 0.5, y/H - 0.5, sin, cos):
// x0 = clip((x - s1m eps) / sab) (to the map for positions, [-1, 1] for sin and cos), eps_hat = (x - sab x0) / s1m,
// x_prev = a x0 + c x + d eps_hat + sigma z, plus on guided steps (DIFF_GUIDANCE) scale *
// dJ/dx_t, the coverage gradient of the pose (`pose_grad` from vis_grad, dJ/d(x, y, theta) in
// px) chained through the channel encoding and x0 = (x_t - s1m eps) / sab (eps held fixed);
// the clip passes the gradient straight through. Inpainting (DIFF_INPAINT) imposes the start
// pose on t = 0. Smoothness guidance (DIFF_SMOOTH) descends S = sum_s |x0_{s+1} - 2 x0_s +
// x0_{s-1}|^2 over the position channels with weight prm.smooth_scale, through the same chain.
#import diff_bindings
#import rng

// Second difference of x0 at time s of the row starting at `row` (0 outside 1..T-2).
fn accel(row: u32, s: i32, t_all: u32) -> f32 {
    if s < 1 || s > i32(t_all) - 2 {
        return 0.0;
    }
    let i = row + u32(s);
    return x0_at(i + 1u) - 2.0 * x0_at(i) + x0_at(i - 1u);
}

// invocations per workgroup (the host sizes its grids by it)
const WG: u32 = 64u;

@compute @workgroup_size(WG)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = gid.x;
    if i >= prm.n {
        return;
    }
    let c_all = prm.channels;
    let t_all = prm.horizon;
    let t = i % t_all;
    let ch = (i / t_all) % c_all;
    let b = i / (c_all * t_all);
    let f = prm.flags;
    let x = x_t[i];
    let x0 = x0_at(i);
    let eps_hat = (x - prm.sqrt_abar * x0) / prm.sqrt_one_minus_abar;
    var y = prm.a * x0 + prm.c * x + prm.d * eps_hat;
    if (f & DIFF_NOISE) != 0u {
        y += prm.sigma * gauss(prm.seed, prm.stream, i);
    }
    if (f & DIFF_GUIDANCE) != 0u {
        let g = (b * t_all + t) * 4u;
        var dj = 0.0;
        if ch == 0u {
            dj = pose_grad[g] * prm.width;
        } else if ch == 1u {
            dj = pose_grad[g + 1u] * prm.height;
        } else {
            let base = (b * c_all + 2u) * t_all + t;
            let s = x0_at(base);
            let co = x0_at(base + t_all);
            let r2 = max(s * s + co * co, 1e-6);
            if ch == 2u {
                dj = pose_grad[g + 2u] * co / r2;
            } else {
                dj = -pose_grad[g + 2u] * s / r2;
            }
        }
        y += prm.scale * dj / prm.sqrt_abar;
    }
    if (f & DIFF_SMOOTH) != 0u && ch < 2u {
        let row = i - t;
        let ti = i32(t);
        let ds = 2.0 * (accel(row, ti - 1, t_all) - 2.0 * accel(row, ti, t_all) + accel(row, ti + 1, t_all));
        y -= prm.smooth_scale * ds / prm.sqrt_abar;
    }
    if (f & DIFF_INPAINT) != 0u && t == 0u {
        y = starts[b * c_all + ch];
    }
    out[i] = y;
}
