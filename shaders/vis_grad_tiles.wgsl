// Gradient of J for adapters whose subgroups have exactly 8 lanes (llvmpipe): tile-major,
// as vis_forward. Workgroup = one subgroup = one 8 x 16 tile of this band; lane l takes
// column l and all 16 rows, so that for each pose near the tile (vis_bin's lists, walked by
// subgroupShuffle as in vis_forward_sg) a lane evaluates 16 independent pairs in one block
// (the 16 calls below are written out: the compiler interleaves their chains, where the
// walk kernel's few pairs per block are bound by latency). Rows are taken four at a time,
// skipped where all their weights are 0 (llvmpipe skips a block no lane enters): with many
// trajectories most cells are seen almost surely and have none. The tile's weights
// B (1 - V_union) are loaded once, not once per pose, and subgroupAdd sums the 8 columns:
// partial[tile * P + p] holds the tile's part of (S + eps) dJ/dpose_p, which
// vis_grad_gather adds up over the tiles per pose. Trajectory groups (workgroup z) as in
// vis_forward keep the loops under llvmpipe's 65535 iterations per invocation.
#import vis_bindings
#import sensor

@compute @workgroup_size(8)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_index) li: u32) {
    let tile = wid.y * params.tiles_x + wid.x;
    let col = wid.x * TILE_W + li;
    let row0 = wid.y * TILE_H;
    let sk = sensor_k();
    let cx = f32(col);
    let cy0 = f32(params.row0 + row0);
    // rows 4i .. 4i + 3 of this lane's column; 0 past the band or the map
    var w: array<vec4<f32>, 4>;
    for (var r = 0u; r < TILE_H; r++) {
        var v = 0.0;
        if col < params.width && row0 + r < params.band_rows {
            v = logq[(row0 + r) * params.width + col].y;
        }
        w[r / 4u][r % 4u] = v;
    }
    let bs = traj_span(wid.z);
    for (var b = bs.x; b < bs.y; b++) {
        let n = bins[tile * params.n_traj + b];
        let base = bin_base(tile, b);
        for (var c0 = 0u; c0 < n; c0 += 8u) {
            var mine = vec4<f32>(0.0);
            var mine_p = 0u;
            if c0 + li < n {
                mine_p = bins[base + c0 + li];
                mine = poses[mine_p];
            }
            let m = min(8u, n - c0);
            var mine_g = vec3<f32>(0.0);
            for (var j = 0u; j < m; j++) {
                let q = subgroupShuffle(mine, j);
                var g = vec3<f32>(0.0);
                if any(w[0u] != vec4<f32>(0.0)) {
                    g += pose_grad_weighted(sk, cx, cy0 + 0.0, q.x, q.y, q.z, q.w, w[0u].x);
                    g += pose_grad_weighted(sk, cx, cy0 + 1.0, q.x, q.y, q.z, q.w, w[0u].y);
                    g += pose_grad_weighted(sk, cx, cy0 + 2.0, q.x, q.y, q.z, q.w, w[0u].z);
                    g += pose_grad_weighted(sk, cx, cy0 + 3.0, q.x, q.y, q.z, q.w, w[0u].w);
                }
                if any(w[1u] != vec4<f32>(0.0)) {
                    g += pose_grad_weighted(sk, cx, cy0 + 4.0, q.x, q.y, q.z, q.w, w[1u].x);
                    g += pose_grad_weighted(sk, cx, cy0 + 5.0, q.x, q.y, q.z, q.w, w[1u].y);
                    g += pose_grad_weighted(sk, cx, cy0 + 6.0, q.x, q.y, q.z, q.w, w[1u].z);
                    g += pose_grad_weighted(sk, cx, cy0 + 7.0, q.x, q.y, q.z, q.w, w[1u].w);
                }
                if any(w[2u] != vec4<f32>(0.0)) {
                    g += pose_grad_weighted(sk, cx, cy0 + 8.0, q.x, q.y, q.z, q.w, w[2u].x);
                    g += pose_grad_weighted(sk, cx, cy0 + 9.0, q.x, q.y, q.z, q.w, w[2u].y);
                    g += pose_grad_weighted(sk, cx, cy0 + 10.0, q.x, q.y, q.z, q.w, w[2u].z);
                    g += pose_grad_weighted(sk, cx, cy0 + 11.0, q.x, q.y, q.z, q.w, w[2u].w);
                }
                if any(w[3u] != vec4<f32>(0.0)) {
                    g += pose_grad_weighted(sk, cx, cy0 + 12.0, q.x, q.y, q.z, q.w, w[3u].x);
                    g += pose_grad_weighted(sk, cx, cy0 + 13.0, q.x, q.y, q.z, q.w, w[3u].y);
                    g += pose_grad_weighted(sk, cx, cy0 + 14.0, q.x, q.y, q.z, q.w, w[3u].z);
                    g += pose_grad_weighted(sk, cx, cy0 + 15.0, q.x, q.y, q.z, q.w, w[3u].w);
                }
                // lane j keeps pose j's sum, and the 8 lanes store theirs together below
                let s = subgroupAdd(g);
                if li == j {
                    mine_g = s;
                }
            }
            if c0 + li < n {
                partial[tile * params.n_poses + mine_p] = vec4<f32>(mine_g, 0.0);
            }
        }
    }
}
