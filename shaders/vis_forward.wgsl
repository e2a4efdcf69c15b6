// Per-trajectory soft-union visibility V_b = 1 - prod_t (1 - V_t) for each cell of a 8 x 8
// tile, and logq = (log(1 - V_union), B (1 - V_union)), V_union over all K trajectories.
// Workgroup = tile of 8 x 8 cells, invocation = cell; the poses of each trajectory near
// the tile come from vis_bin's list.
#import vis_bindings
#import sensor

@compute @workgroup_size(8, 8)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_id) lid: vec3<u32>) {
    let col = wid.x * 8u + lid.x;
    let row = wid.y * 8u + lid.y;
    if col >= params.width || row >= params.band_rows {
        return;
    }
    let tile = wid.y * params.tiles_x + wid.x;
    let n_tiles = params.tiles_x * params.tiles_y;
    let cells = params.width * params.band_rows;
    let cell = row * params.width + col;
    let cx = f32(col);
    let cy = f32(params.row0 + row);
    var lq = 0.0;
    for (var b = 0u; b < params.n_traj; b++) {
        let n = bins[tile * params.n_traj + b];
        let base = n_tiles * params.n_traj + tile * params.n_poses + traj_off[b];
        var lb = 0.0;
        for (var i = 0u; i < n; i++) {
            let q = poses[bins[base + i]];
            lb += log1p_(-pose_visibility(cx, cy, q.x, q.y, q.z, q.w));
        }
        lq += lb;
        vb[b * cells + cell] = 1.0 - exp(lb);
    }
    logq[cell] = vec2<f32>(lq, belief[cell] * exp(lq));
}
