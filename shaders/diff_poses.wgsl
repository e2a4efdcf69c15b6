// Poses of the predicted x0 of every (b, t), written as the visibility kernels' raw poses
// out[P + p] = (x, y, theta, 0) in px, p = b T + t, and clamped into the map as the planner's
// output poses are (decode_pose), so guidance climbs the J of the trajectories it returns.
// Reads x_t and eps; prm.n = P poses.
#import diff_bindings

// invocations per workgroup (the host sizes its grids by it)
const WG: u32 = 64u;

@compute @workgroup_size(WG)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let p = gid.x;
    let n_p = prm.n;
    if p >= n_p {
        return;
    }
    let c_all = prm.channels;
    let t_all = prm.horizon;
    let b = p / t_all;
    let t = p % t_all;
    let base = b * c_all * t_all + t;
    let px = clamp((x0_at(base) + 0.5) * prm.width, 0.0, prm.width - 1.0);
    let py = clamp((x0_at(base + t_all) + 0.5) * prm.height, 0.0, prm.height - 1.0);
    let th = atan2(x0_at(base + 2u * t_all), x0_at(base + 3u * t_all));
    let o = (n_p + p) * 4u;
    out[o] = px;
    out[o + 1u] = py;
    out[o + 2u] = th;
    out[o + 3u] = 0.0;
}
