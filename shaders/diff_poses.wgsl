// Poses of the predicted x0 = clip((x_t - s1m eps) / sab, -1, 1) of every (b, t), written as
// the visibility kernels' raw poses dst[P + p] = (x, y, theta, 0) in px, p = b T + t, and
// clamped into the map as the planner's output poses are (decode_pose), so guidance climbs
// the J of the trajectories it returns.
// src x_t, src2 eps. Words: 0 P, 1 C, 2 T, 6 sab, 7 s1m, 13 W, 14 H.
#import nn_bindings

fn x0_at(i: u32) -> f32 {
    return clamp((src[i] - pf(7u) * src2[i]) / pf(6u), -1.0, 1.0);
}

// invocations per workgroup (the host sizes its grids by it: Kernel::groups in nn.rs)
const WG: u32 = 64u;

@compute @workgroup_size(WG)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let p = gid.x;
    let n_p = pu(0u);
    if p >= n_p {
        return;
    }
    let c_all = pu(1u);
    let t_all = pu(2u);
    let b = p / t_all;
    let t = p % t_all;
    let base = b * c_all * t_all + t;
    let px = clamp((x0_at(base) + 0.5) * pf(13u), 0.0, pf(13u) - 1.0);
    let py = clamp((x0_at(base + t_all) + 0.5) * pf(14u), 0.0, pf(14u) - 1.0);
    let th = atan2(x0_at(base + 2u * t_all), x0_at(base + 3u * t_all));
    let o = (n_p + p) * 4u;
    dst[o] = px;
    dst[o + 1u] = py;
    dst[o + 2u] = th;
    dst[o + 3u] = 0.0;
}
