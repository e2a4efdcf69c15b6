// Bins poses by 8 x 16 cell tile: for tile t and trajectory b, the ordered list of the
// poses of b within r_cut of the tile's bounding box. Invocation (t, b); lists in `bins`.
#import vis_bindings

// invocations per workgroup (the host sizes its grids by it, visibility.rs)
const WG: u32 = 64u;

@compute @workgroup_size(WG)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let tile = gid.x;
    let b = gid.y;
    let n_tiles = params.tiles_x * params.tiles_y;
    if tile >= n_tiles || b >= params.n_traj {
        return;
    }
    let tx = tile % params.tiles_x;
    let ty = tile / params.tiles_x;
    let first = traj_off[b];
    let last = traj_off[b + 1u];
    let base = bin_base(tile, b);
    var n = 0u;
    for (var p = first; p < last; p++) {
        if tile_sees(tx, ty, poses[p].xy) {
            bins[base + n] = p;
            n += 1u;
        }
    }
    bins[tile * params.n_traj + b] = n;
}
