// vis_forward for adapters whose subgroups have exactly 8 lanes (llvmpipe), laid out as
// vis_grad_tiles: workgroup = one subgroup = one 8 x 16 tile, lane l takes column l and all
// 16 rows, so that each pose (vis_bin's lists, walked by subgroupShuffle) gives a lane 16
// independent pairs in one block (four miss_rows4, without branches), whose chains the
// compiler interleaves. No branch per pair: the pairs beyond r_cut (about a quarter of a tile's, as the
// bins are by tile) cost less than the latency the interleaving hides. Results as
// vis_forward.wgsl; where the plan is not in trajectory groups (fwd_sums) it also writes
// the tile's partial sums, in place of vis_sum.
#import vis_bindings
#import sensor

// pose_miss of rows r0 .. r0 + 3 of column t from pose q: four independent chains.
fn miss_rows4(k: SensorK, t: TileColumn, r0: u32, q: vec4<f32>) -> vec4<f32> {
    let dx = t.cx - q.x;
    return vec4<f32>(
        pose_miss(k, dx, t.cy0 + f32(r0) - q.y, q.z, q.w),
        pose_miss(k, dx, t.cy0 + f32(r0 + 1u) - q.y, q.z, q.w),
        pose_miss(k, dx, t.cy0 + f32(r0 + 2u) - q.y, q.z, q.w),
        pose_miss(k, dx, t.cy0 + f32(r0 + 3u) - q.y, q.z, q.w),
    );
}

// Stores of rows r0 .. r0 + 3 of column t (nothing where a row overhangs): V_b of trajectory
// b, and logq from lq = log(1 - V_union) and the belief bel.
fn put_vb_row(t: TileColumn, r: u32, b: u32, v: f32) {
    let c = column_cell(t, r);
    if c >= 0 {
        store_vb(u32(c), b, v);
    }
}

fn put_vb4(t: TileColumn, r0: u32, b: u32, v: vec4<f32>) {
    put_vb_row(t, r0, b, v.x);
    put_vb_row(t, r0 + 1u, b, v.y);
    put_vb_row(t, r0 + 2u, b, v.z);
    put_vb_row(t, r0 + 3u, b, v.w);
}

fn put_logq_row(t: TileColumn, r: u32, lq: f32, bel: f32) {
    let c = column_cell(t, r);
    if c >= 0 {
        logq[u32(c)] = logq_entry(lq, bel);
    }
}

fn put_logq4(t: TileColumn, r0: u32, lq: vec4<f32>, bel: vec4<f32>) {
    put_logq_row(t, r0, lq.x, bel.x);
    put_logq_row(t, r0 + 1u, lq.y, bel.y);
    put_logq_row(t, r0 + 2u, lq.z, bel.z);
    put_logq_row(t, r0 + 3u, lq.w, bel.w);
}

@compute @workgroup_size(8)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_index) li: u32) {
    let t = tile_column(wid, li);
    let tile = t.tile;
    let sk = sensor_k();
    // with fwd_sums, the tile's partial sums of vis_bindings' values (as vis_sum's, one
    // chunk per tile): per lane over its 16 rows, then subgroupAdd over the 8 columns; inb is
    // 1 on the rows inside the band and the map
    var inb: array<vec4<f32>, 4>;
    var bel: array<vec4<f32>, 4>;
    for (var r = 0u; r < TILE_H; r++) {
        let c = column_cell(t, r);
        inb[r / 4u][r % 4u] = select(0.0, 1.0, c >= 0);
        var v = 0.0;
        if c >= 0 {
            v = belief[u32(c)];
        }
        bel[r / 4u][r % 4u] = v;
    }
    let part = params.n_values * (1u + tile);
    let bs = traj_span(wid.z);
    var lq = array<vec4<f32>, 4>();
    for (var b = bs.x; b < bs.y; b++) {
        let n = bins[tile * params.n_traj + b];
        let base = bin_base(tile, b);
        var pr = array<vec4<f32>, 4>(vec4<f32>(1.0), vec4<f32>(1.0), vec4<f32>(1.0), vec4<f32>(1.0));
        for (var c0 = 0u; c0 < n; c0 += 8u) {
            var mine = vec4<f32>(0.0);
            if c0 + li < n {
                mine = poses[bins[base + c0 + li]];
            }
            let m = min(8u, n - c0);
            for (var j = 0u; j < m; j++) {
                let q = subgroupShuffle(mine, j);
                // written out, not a loop: one block, and no loop iterations (llvmpipe on
                // Mesa 22.3 stops an invocation after 65535 in all)
                pr[0] *= miss_rows4(sk, t, 0u, q);
                pr[1] *= miss_rows4(sk, t, 4u, q);
                pr[2] *= miss_rows4(sk, t, 8u, q);
                pr[3] *= miss_rows4(sk, t, 12u, q);
            }
        }
        // (no loop over the four row groups: a loop per trajectory would count against
        // Mesa 22.3's 65535 iterations, which the trajectory groups budget without it)
        let lb = array<vec4<f32>, 4>(miss_log4(pr[0]), miss_log4(pr[1]), miss_log4(pr[2]), miss_log4(pr[3]));
        lq = array<vec4<f32>, 4>(lq[0] + lb[0], lq[1] + lb[1], lq[2] + lb[2], lq[3] + lb[3]);
        let v = array<vec4<f32>, 4>(1.0 - exp(lb[0]), 1.0 - exp(lb[1]), 1.0 - exp(lb[2]), 1.0 - exp(lb[3]));
        let acc = vec2<f32>(
            dot(bel[0], v[0]) + dot(bel[1], v[1]) + dot(bel[2], v[2]) + dot(bel[3], v[3]),
            dot(inb[0], v[0]) + dot(inb[1], v[1]) + dot(inb[2], v[2]) + dot(inb[3], v[3]),
        );
        put_vb4(t, 0u, b, v[0]);
        put_vb4(t, 4u, b, v[1]);
        put_vb4(t, 8u, b, v[2]);
        put_vb4(t, 12u, b, v[3]);
        if params.fwd_sums != 0u {
            let s = subgroupAdd(acc);
            if li == 0u {
                sums[part + 2u * b] = s.x;
                sums[part + 2u * b + 1u] = s.y;
            }
        }
    }
    if params.grouped == 0u {
        put_logq4(t, 0u, lq[0], bel[0]);
        put_logq4(t, 4u, lq[1], bel[1]);
        put_logq4(t, 8u, lq[2], bel[2]);
        put_logq4(t, 12u, lq[3], bel[3]);
        if params.fwd_sums != 0u {
            var acc = vec3<f32>(0.0);
            for (var i = 0u; i < 4u; i++) {
                let u = 1.0 - exp(lq[i]);
                acc += vec3<f32>(dot(bel[i], u), dot(inb[i], u), dot(bel[i], vec4<f32>(1.0)));
            }
            let s = subgroupAdd(acc);
            if li == 0u {
                let k2 = 2u * params.n_traj;
                sums[part + k2] = s.x;
                sums[part + k2 + 1u] = s.y;
                sums[part + k2 + 2u] = s.z;
            }
        }
    }
}
