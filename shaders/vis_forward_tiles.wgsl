// vis_forward for adapters whose subgroups have exactly 8 lanes (llvmpipe), laid out as
// vis_grad_tiles: workgroup = one subgroup = one 8 x 16 tile, lane l takes column l and all
// 16 rows, so that each pose (vis_bin's lists, walked by subgroupShuffle) gives a lane 16
// independent pairs in one block, written out below so that the compiler interleaves their
// chains. No branch per pair: the pairs beyond r_cut (about a quarter of a tile's, as the
// bins are by tile) cost less than the latency the interleaving hides. Results as
// vis_forward.wgsl; where the plan is not in trajectory groups (fwd_sums) it also writes
// the tile's partial sums, in place of vis_sum.
#import vis_bindings
#import sensor

// 1 where row `row` of this lane's column lies inside the band and the map.
fn inside(row: u32, col: u32) -> f32 {
    return select(0.0, 1.0, col < params.width && row < params.band_rows);
}

fn put_row_vb(b: u32, row: u32, col: u32, v: f32) {
    if col < params.width && row < params.band_rows {
        vb[b * params.width * params.band_rows + row * params.width + col] = v;
    }
}

fn put_row_logq(row: u32, col: u32, lq: f32, b: f32) {
    if col < params.width && row < params.band_rows {
        logq[row * params.width + col] = logq_entry(lq, b);
    }
}

@compute @workgroup_size(8)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_index) li: u32) {
    let tile = wid.y * params.tiles_x + wid.x;
    let col = wid.x * TILE_W + li;
    let row0 = wid.y * TILE_H;
    let sk = sensor_k();
    let cx = f32(col);
    let cy0 = f32(params.row0 + row0);
    // with fwd_sums, the tile's partial sums of vis_bindings' values (as vis_sum's, one
    // chunk per tile): per lane over its 16 rows, then subgroupAdd over the 8 columns
    var inb: array<vec4<f32>, 4>;
    var bel: array<vec4<f32>, 4>;
    for (var r = 0u; r < TILE_H; r++) {
        inb[r / 4u][r % 4u] = inside(row0 + r, col);
        var v = 0.0;
        if col < params.width && row0 + r < params.band_rows {
            v = belief[(row0 + r) * params.width + col];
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
                let dx = cx - q.x;
                pr[0].x *= pose_miss(sk, dx, cy0 + 0.0 - q.y, q.z, q.w);
                pr[0].y *= pose_miss(sk, dx, cy0 + 1.0 - q.y, q.z, q.w);
                pr[0].z *= pose_miss(sk, dx, cy0 + 2.0 - q.y, q.z, q.w);
                pr[0].w *= pose_miss(sk, dx, cy0 + 3.0 - q.y, q.z, q.w);
                pr[1].x *= pose_miss(sk, dx, cy0 + 4.0 - q.y, q.z, q.w);
                pr[1].y *= pose_miss(sk, dx, cy0 + 5.0 - q.y, q.z, q.w);
                pr[1].z *= pose_miss(sk, dx, cy0 + 6.0 - q.y, q.z, q.w);
                pr[1].w *= pose_miss(sk, dx, cy0 + 7.0 - q.y, q.z, q.w);
                pr[2].x *= pose_miss(sk, dx, cy0 + 8.0 - q.y, q.z, q.w);
                pr[2].y *= pose_miss(sk, dx, cy0 + 9.0 - q.y, q.z, q.w);
                pr[2].z *= pose_miss(sk, dx, cy0 + 10.0 - q.y, q.z, q.w);
                pr[2].w *= pose_miss(sk, dx, cy0 + 11.0 - q.y, q.z, q.w);
                pr[3].x *= pose_miss(sk, dx, cy0 + 12.0 - q.y, q.z, q.w);
                pr[3].y *= pose_miss(sk, dx, cy0 + 13.0 - q.y, q.z, q.w);
                pr[3].z *= pose_miss(sk, dx, cy0 + 14.0 - q.y, q.z, q.w);
                pr[3].w *= pose_miss(sk, dx, cy0 + 15.0 - q.y, q.z, q.w);
            }
        }
        var lb: array<vec4<f32>, 4>;
        var v: array<vec4<f32>, 4>;
        var acc = vec2<f32>(0.0);
        for (var i = 0u; i < 4u; i++) {
            lb[i] = log(max(pr[i], vec4<f32>(1e-37)));
            lq[i] += lb[i];
            v[i] = 1.0 - exp(lb[i]);
            acc += vec2<f32>(dot(bel[i], v[i]), dot(inb[i], v[i]));
        }
        put_row_vb(b, row0 + 0u, col, v[0].x);
        put_row_vb(b, row0 + 1u, col, v[0].y);
        put_row_vb(b, row0 + 2u, col, v[0].z);
        put_row_vb(b, row0 + 3u, col, v[0].w);
        put_row_vb(b, row0 + 4u, col, v[1].x);
        put_row_vb(b, row0 + 5u, col, v[1].y);
        put_row_vb(b, row0 + 6u, col, v[1].z);
        put_row_vb(b, row0 + 7u, col, v[1].w);
        put_row_vb(b, row0 + 8u, col, v[2].x);
        put_row_vb(b, row0 + 9u, col, v[2].y);
        put_row_vb(b, row0 + 10u, col, v[2].z);
        put_row_vb(b, row0 + 11u, col, v[2].w);
        put_row_vb(b, row0 + 12u, col, v[3].x);
        put_row_vb(b, row0 + 13u, col, v[3].y);
        put_row_vb(b, row0 + 14u, col, v[3].z);
        put_row_vb(b, row0 + 15u, col, v[3].w);
        if params.fwd_sums != 0u {
            let s = subgroupAdd(acc);
            if li == 0u {
                sums[part + 2u * b] = s.x;
                sums[part + 2u * b + 1u] = s.y;
            }
        }
    }
    if params.grouped == 0u {
        put_row_logq(row0 + 0u, col, lq[0].x, bel[0].x);
        put_row_logq(row0 + 1u, col, lq[0].y, bel[0].y);
        put_row_logq(row0 + 2u, col, lq[0].z, bel[0].z);
        put_row_logq(row0 + 3u, col, lq[0].w, bel[0].w);
        put_row_logq(row0 + 4u, col, lq[1].x, bel[1].x);
        put_row_logq(row0 + 5u, col, lq[1].y, bel[1].y);
        put_row_logq(row0 + 6u, col, lq[1].z, bel[1].z);
        put_row_logq(row0 + 7u, col, lq[1].w, bel[1].w);
        put_row_logq(row0 + 8u, col, lq[2].x, bel[2].x);
        put_row_logq(row0 + 9u, col, lq[2].y, bel[2].y);
        put_row_logq(row0 + 10u, col, lq[2].z, bel[2].z);
        put_row_logq(row0 + 11u, col, lq[2].w, bel[2].w);
        put_row_logq(row0 + 12u, col, lq[3].x, bel[3].x);
        put_row_logq(row0 + 13u, col, lq[3].y, bel[3].y);
        put_row_logq(row0 + 14u, col, lq[3].z, bel[3].z);
        put_row_logq(row0 + 15u, col, lq[3].w, bel[3].w);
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
