// Per-trajectory soft-union visibility V_b = 1 - prod_t (1 - V_t) for each cell of a 8 x 8
// tile, and logq = (log(1 - V_union), B (1 - V_union)), V_union over all K trajectories.
// Workgroup = tile of 8 x 8 cells, invocation = cell (tile_cell); the poses of each trajectory near
// the tile come from vis_bin's list.
#import vis_bindings
#import sensor

@compute @workgroup_size(64)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_index) li: u32) {
    let tc = tile_cell(wid, li);
    if !tc.inside {
        return;
    }
    let tile = tc.tile;
    let cell = tc.cell;
    let cells = params.width * params.band_rows;
    let cx = tc.centre.x;
    let cy = tc.centre.y;
    // Grouped (many poses on a CPU adapter): this workgroup takes trajectory group wid.z,
    // and vis_union combines the groups into logq.
    var b0 = 0u;
    var b1 = params.n_traj;
    if params.grouped != 0u {
        b0 = wid.z * params.traj_group;
        b1 = min(b0 + params.traj_group, params.n_traj);
    }
    var lq = 0.0;
    for (var b = b0; b < b1; b++) {
        let n = bins[tile * params.n_traj + b];
        let base = bin_base(tile, b);
        var prod = 1.0;
        for (var i = 0u; i < n; i++) {
            let q = poses[bins[base + i]];
            prod *= pose_miss(cx, cy, q.x, q.y, q.z, q.w);
        }
        let lb = miss_log(prod);
        lq += lb;
        vb[b * cells + cell] = 1.0 - exp(lb);
    }
    if params.grouped == 0u {
        logq[cell] = vec2<f32>(lq, belief[cell] * exp(lq));
    }
}
