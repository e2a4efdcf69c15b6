// Per-trajectory soft-union visibility V_b = 1 - prod_t (1 - V_t) for each cell of a 8 x 16
// tile, and logq = (log(1 - V_union), B (1 - V_union)), V_union over all K trajectories.
// Workgroup = tile, invocation = two cells 8 rows apart (tile_cell); the poses of each
// trajectory near the tile come from vis_bin's list.
#import vis_bindings
#import sensor

@compute @workgroup_size(64)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_index) li: u32) {
    let t0 = tile_cell(wid, li, 0u);
    let t1 = tile_cell(wid, li, 1u);
    // the lower cell is inside only if the upper one is
    if !t0.inside {
        return;
    }
    let tile = t0.tile;
    // Grouped (many poses on a CPU adapter): this workgroup takes trajectory group wid.z,
    // and vis_union combines the groups into logq.
    let bs = traj_span(wid.z);
    let sk = sensor_k();
    var lq = vec2<f32>(0.0);
    for (var b = bs.x; b < bs.y; b++) {
        let n = bins[tile * params.n_traj + b];
        let base = bin_base(tile, b);
        var prod = vec2<f32>(1.0);
        for (var i = 0u; i < n; i++) {
            let q = poses[bins[base + i]];
            prod *= pose_miss_pair(sk, t0.centre.x, t0.centre.y, t1.centre.y, q.x, q.y, q.z, q.w);
        }
        let lb = vec2<f32>(miss_log(prod.x), miss_log(prod.y));
        lq += lb;
        put_vb(t0, b, lb.x);
        put_vb(t1, b, lb.y);
    }
    if params.grouped == 0u {
        put_logq(t0, lq.x);
        put_logq(t1, lq.y);
    }
}
