// Gradient of J for adapters whose subgroups have exactly 8 lanes (llvmpipe): tile-major,
// as vis_forward. Workgroup = one subgroup = one 8 x 16 tile of this band; lane l takes
// column l and all 16 rows, so that for each pose near the tile (vis_bin's lists, walked by
// subgroupShuffle as in vis_forward_sg) a lane evaluates 16 independent pairs in one block
// (written out, four rows to a grad_rows4 block, without loops: the compiler interleaves the
// chains, where the walk kernel's few pairs per block are bound by latency). Rows are taken four at a time,
// skipped where all their weights are 0 (llvmpipe skips a block no lane enters): with many
// trajectories most cells are seen almost surely and have none. The tile's weights
// B (1 - V_union) are loaded once, not once per pose, and subgroupAdd sums the 8 columns:
// partial[tile * P + p] holds the tile's part of (S + eps) dJ/dpose_p, which
// vis_grad_gather adds up over the tiles per pose. Trajectory groups (workgroup z) as in
// vis_forward keep the loops under llvmpipe's 65535 iterations per invocation.
#import vis_bindings
#import sensor

// The four pairs of rows r0 .. r0 + 3 of column t with pose q (weights w): one block of four
// independent chains, skipped where no lane has a weight.
fn grad_rows4(k: SensorK, t: TileColumn, r0: u32, q: vec4<f32>, w: vec4<f32>) -> vec3<f32> {
    var g = vec3<f32>(0.0);
    if any(w != vec4<f32>(0.0)) {
        g = pose_grad_weighted(k, t.cx, t.cy0 + f32(r0), q.x, q.y, q.z, q.w, w.x)
            + pose_grad_weighted(k, t.cx, t.cy0 + f32(r0 + 1u), q.x, q.y, q.z, q.w, w.y)
            + pose_grad_weighted(k, t.cx, t.cy0 + f32(r0 + 2u), q.x, q.y, q.z, q.w, w.z)
            + pose_grad_weighted(k, t.cx, t.cy0 + f32(r0 + 3u), q.x, q.y, q.z, q.w, w.w);
    }
    return g;
}

@compute @workgroup_size(8)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_index) li: u32) {
    let t = tile_column(wid, li);
    let tile = t.tile;
    let sk = sensor_k();
    // rows 4i .. 4i + 3 of this lane's column; 0 past the band or the map
    var w: array<vec4<f32>, 4>;
    for (var r = 0u; r < TILE_H; r++) {
        let c = column_cell(t, r);
        var v = 0.0;
        if c >= 0 {
            v = logq[u32(c)].y;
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
                let g = grad_rows4(sk, t, 0u, q, w[0u]) + grad_rows4(sk, t, 4u, q, w[1u])
                    + grad_rows4(sk, t, 8u, q, w[2u]) + grad_rows4(sk, t, 12u, q, w[3u]);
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
