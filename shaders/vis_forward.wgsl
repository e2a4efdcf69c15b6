// Per-trajectory soft-union visibility V_b = 1 - prod_t (1 - V_t) for each cell of a 16 x 16
// tile, the log of the union's complement, and per-tile partial sums (see vis_bindings).
// Workgroup = tile, invocation = cell.
#import vis_bindings
#import sensor
#import reduce

@compute @workgroup_size(16, 16)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_id) lid: vec3<u32>,
        @builtin(local_invocation_index) li: u32) {
    let tile = wid.y * params.tiles_x + wid.x;
    let n_tiles = params.tiles_x * params.tiles_y;
    let col = wid.x * 16u + lid.x;
    let row = wid.y * 16u + lid.y;
    let inside = col < params.width && row < params.band_rows;
    let cell = row * params.width + col;
    let cells = params.width * params.band_rows;
    let cx = f32(col);
    let cy = f32(params.row0 + row);
    var bel = 0.0;
    if inside {
        bel = belief[cell];
    }
    let part = params.n_values * (1u + tile);
    var lq = 0.0;
    for (var b = 0u; b < params.n_traj; b++) {
        let n = bins[tile * params.n_traj + b];
        let base = n_tiles * params.n_traj + tile * params.n_poses + traj_off[b];
        var lb = 0.0;
        for (var i = 0u; i < n; i++) {
            let p = bins[base + i];
            let q = poses[2u * p];
            let h = poses[2u * p + 1u];
            lb += log1p_(-pose_visibility(cx, cy, q.x, q.y, h.x, h.y));
        }
        lq += lb;
        var v = 0.0;
        if inside {
            v = 1.0 - exp(lb);
            vb[b * cells + cell] = v;
        }
        let s = reduce256(li, vec4<f32>(bel * v, v, 0.0, 0.0));
        if li == 0u {
            sums[part + 2u * b] = s.x;
            sums[part + 2u * b + 1u] = s.y;
        }
    }
    var vu = 0.0;
    if inside {
        vu = 1.0 - exp(lq);
        logq[cell] = lq;
    }
    let s = reduce256(li, vec4<f32>(bel * vu, vu, bel, 0.0));
    if li == 0u {
        let k2 = 2u * params.n_traj;
        sums[part + k2] = s.x;
        sums[part + k2 + 1u] = s.y;
        sums[part + k2 + 2u] = s.z;
    }
}
