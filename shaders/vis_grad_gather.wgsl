// Second stage of vis_grad_tiles: invocation = pose p, which adds partial[tile * P + p] over
// the tiles of this band that list it, in a fixed order, and stores its gradient. The tiles
// are those near the pose for which tile_sees holds, the test vis_bin made on the same
// pose, so exactly the entries vis_grad_tiles wrote are read.
#import vis_bindings

// invocations per workgroup (the host sizes its grids by it, visibility.rs)
const WG: u32 = 64u;

@compute @workgroup_size(WG)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let p = gid.y * nwg.x * 64u + gid.x;
    if p >= params.n_poses {
        return;
    }
    let q = poses[p].xy;
    // a window of tiles that holds every tile within r_cut of q, a tile wider each side;
    // clamped so that far-away poses cannot overflow the integer bounds
    let qc = clamp(q, vec2<f32>(-1e7), vec2<f32>(1e7)) - vec2<f32>(0.0, f32(params.row0));
    let rc = params.r_cut;
    let tx0 = max(i32(floor((qc.x - rc) / f32(TILE_W))) - 1, 0);
    let tx1 = min(i32(floor((qc.x + rc) / f32(TILE_W))) + 1, i32(params.tiles_x) - 1);
    let ty0 = max(i32(floor((qc.y - rc) / f32(TILE_H))) - 1, 0);
    let ty1 = min(i32(floor((qc.y + rc) / f32(TILE_H))) + 1, i32(params.tiles_y) - 1);
    var s = vec4<f32>(0.0);
    for (var ty = ty0; ty <= ty1; ty++) {
        for (var tx = tx0; tx <= tx1; tx++) {
            if tile_sees(u32(tx), u32(ty), q) {
                s += partial[(u32(ty) * params.tiles_x + u32(tx)) * params.n_poses + p];
            }
        }
    }
    add_grad(p, s.xyz);
}
