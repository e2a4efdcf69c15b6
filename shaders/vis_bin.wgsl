// Bins poses by 16 x 16 cell tile: for tile t and trajectory b, the ordered list of the
// poses of b within r_cut of the tile's bounding box. Invocation (t, b); lists in `bins`.
#import vis_bindings

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let tile = gid.x;
    let b = gid.y;
    let n_tiles = params.tiles_x * params.tiles_y;
    if tile >= n_tiles || b >= params.n_traj {
        return;
    }
    let tx = tile % params.tiles_x;
    let ty = tile / params.tiles_x;
    let lo = vec2<f32>(f32(tx * 16u), f32(params.row0 + ty * 16u));
    let hi = lo + vec2<f32>(15.0, 15.0);
    let rc2 = params.r_cut * params.r_cut;
    let first = traj_off[b];
    let last = traj_off[b + 1u];
    let base = n_tiles * params.n_traj + tile * params.n_poses + first;
    var n = 0u;
    for (var p = first; p < last; p++) {
        let q = poses[p].xy;
        let nearest = clamp(q, lo, hi);
        let e = q - nearest;
        if dot(e, e) <= rc2 {
            bins[base + n] = p;
            n += 1u;
        }
    }
    bins[tile * params.n_traj + b] = n;
}
