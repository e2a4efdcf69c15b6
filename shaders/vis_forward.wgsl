// Per-trajectory soft-union visibility V_b = 1 - prod_t (1 - V_t) for each cell of a 16 x 16
// tile, and logq = (log(1 - V_union), B (1 - V_union)), V_union over all K trajectories.
// Workgroup = tile of 16 x 16 cells; each invocation owns a strip of 4 cells of one row, so
// every pose loaded from memory serves 4 cells.
#import vis_bindings
#import sensor

@compute @workgroup_size(4, 16)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_id) lid: vec3<u32>) {
    let col0 = wid.x * 16u + lid.x * 4u;
    let row = wid.y * 16u + lid.y;
    if col0 >= params.width || row >= params.band_rows {
        return;
    }
    let tile = wid.y * params.tiles_x + wid.x;
    let n_tiles = params.tiles_x * params.tiles_y;
    let cells = params.width * params.band_rows;
    let cx = vec4<f32>(f32(col0), f32(col0 + 1u), f32(col0 + 2u), f32(col0 + 3u));
    let cy = f32(params.row0 + row);
    let rc2 = params.r_cut * params.r_cut;
    let n_valid = min(4u, params.width - col0);
    var lq = vec4<f32>(0.0);
    for (var b = 0u; b < params.n_traj; b++) {
        let n = bins[tile * params.n_traj + b];
        let base = n_tiles * params.n_traj + tile * params.n_poses + traj_off[b];
        var lb = vec4<f32>(0.0);
        for (var i = 0u; i < n; i++) {
            let q = poses[bins[base + i]];
            lb += log1p4(-pose_visibility4(cx, cy, q, rc2));
        }
        lq += lb;
        let v = 1.0 - exp(lb);
        for (var k = 0u; k < n_valid; k++) {
            vb[b * cells + row * params.width + col0 + k] = v[k];
        }
    }
    for (var k = 0u; k < n_valid; k++) {
        let cell = row * params.width + col0 + k;
        logq[cell] = vec2<f32>(lq[k], belief[cell] * exp(lq[k]));
    }
}
