// vis_forward for adapters with subgroups: the same per-cell sums, but each lane of a
// subgroup loads one binned pose and the subgroup walks them with subgroupShuffle, so a
// pose costs one memory load per subgroup instead of one per invocation. Layout and
// results as vis_forward.wgsl (8 x 16 tile per workgroup, two cells per invocation).


#import vis_bindings
#import sensor

// One-dimensional workgroup (subgroup builtins require it): invocation li takes cells
// (li % 8, li / 8) and (li % 8, 8 + li / 8) of the 8 x 16 tile, so each pose shuffled in
// serves two cells.
@compute @workgroup_size(64)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_index) li: u32,
        @builtin(subgroup_size) sg_size: u32, @builtin(subgroup_invocation_id) sg_lane: u32) {
    let t0 = tile_cell(wid, li, 0u);
    let t1 = tile_cell(wid, li, 1u);
    // No early return: every lane must take part in the shuffles.
    let tile = t0.tile;
    // Grouped (many poses on a CPU adapter): this workgroup takes trajectory group wid.z,
    // and vis_union combines the groups into logq.
    let bs = traj_span(wid.z);
    let sk = sensor_k();
    var lq = vec2<f32>(0.0);
    for (var b = bs.x; b < bs.y; b++) {
        let n = bins[tile * params.n_traj + b];
        let base = bin_base(tile, b);
        var prod = vec2<f32>(1.0);
        for (var c0 = 0u; c0 < n; c0 += sg_size) {
            var mine = vec4<f32>(0.0);
            if c0 + sg_lane < n {
                mine = poses[bins[base + c0 + sg_lane]];
            }
            let m = min(sg_size, n - c0);
            for (var j = 0u; j < m; j++) {
                let q = subgroupShuffle(mine, j);
                prod *= pose_miss_pair(sk, t0.centre.x, t0.centre.y, t1.centre.y, q.x, q.y, q.z, q.w);
            }
        }
        let lb = vec2<f32>(miss_log(prod.x), miss_log(prod.y));
        lq += lb;
        put_vb(t0, b, lb.x);
        put_vb(t1, b, lb.y);
    }
    if params.grouped == 0u {
        put_logq(t0, lq.x);
        put_logq(t1, lq.y);
    }
}
