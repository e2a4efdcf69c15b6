// vis_forward for adapters with subgroups: the same per-cell sums, but each lane of a
// subgroup loads one binned pose and the subgroup walks them with subgroupShuffle, so a
// pose costs one memory load per subgroup instead of one per invocation. Layout and
// results as vis_forward.wgsl (8 x 8 tile per workgroup, invocation = cell).


#import vis_bindings
#import sensor

// One-dimensional workgroup (subgroup builtins require it): invocation li is cell
// (li % 8, li / 8) of the tile.
@compute @workgroup_size(64)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_index) li: u32,
        @builtin(subgroup_size) sg_size: u32, @builtin(subgroup_invocation_id) sg_lane: u32) {
    let tc = tile_cell(wid, li);
    // No early return: every lane must take part in the shuffles.
    let inside = tc.inside;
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
        for (var c0 = 0u; c0 < n; c0 += sg_size) {
            var mine = vec4<f32>(0.0);
            if c0 + sg_lane < n {
                mine = poses[bins[base + c0 + sg_lane]];
            }
            let m = min(sg_size, n - c0);
            for (var j = 0u; j < m; j++) {
                let q = subgroupShuffle(mine, j);
                prod *= pose_miss(cx, cy, q.x, q.y, q.z, q.w);
            }
        }
        let lb = miss_log(prod);
        lq += lb;
        if inside {
            vb[b * cells + cell] = 1.0 - exp(lb);
        }
    }
    if inside && params.grouped == 0u {
        logq[cell] = vec2<f32>(lq, belief[cell] * exp(lq));
    }
}
