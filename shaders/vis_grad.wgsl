// Gradient of J = sum(B V_union) / (sum B + eps) with respect to every pose (x, y, theta):
// dJ/dpose_p = sum_cells B Q / (1 - V_p) * dV_p/dpose / (S + eps), with B Q = logq[cell].y.
// Workgroup = pose; its invocations walk the cells of the pose's disc in this band.
#import vis_bindings
#import sensor
#import reduce

@compute @workgroup_size(64)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
        @builtin(local_invocation_index) li: u32) {
    let p = wid.y * nwg.x + wid.x;
    var g = vec4<f32>(0.0);
    if p < params.n_poses {
        let q = poses[p];
        let w = i32(params.win);
        // Clamped so that far-away poses cannot overflow the integer window bounds.
        let fx = i32(floor(clamp(q.x, -1e7, 1e7)));
        let fy = i32(floor(clamp(q.y, -1e7, 1e7)));
        let c0 = max(fx - w, 0);
        let c1 = min(fx + w + 1, i32(params.width) - 1);
        let r0 = max(fy - w, i32(params.row0));
        let r1 = min(fy + w + 1, i32(params.row0 + params.band_rows) - 1);
        if c1 >= c0 && r1 >= r0 {
            // Only the cells of the disc of radius r_cut around the pose can contribute: the
            // 8 invocations of a group take one row at a time (rows 8 apart), and stride 8 over
            // its span, widened by a cell each side against rounding (pose_grad_weighted
            // cuts at r_cut exactly). Against the whole square window this skips about a
            // quarter of the pairs, and a SIMD group of 8 lanes never straddles two rows.
            let rc2 = params.r_cut * params.r_cut;
            let qx = clamp(q.x, -1e7, 1e7);
            let lane = i32(li % 8u);
            for (var row = r0 + i32(li / 8u); row <= r1; row += 8) {
                let dy = f32(row) - q.y;
                let h = sqrt(max(rc2 - dy * dy, 0.0));
                let cs = max(c0, i32(floor(qx - h)) - 1);
                let ce = min(c1, i32(ceil(qx + h)) + 1);
                let base = (u32(row) - params.row0) * params.width;
                for (var col = cs + lane; col <= ce; col += 8) {
                    let wq = logq[base + u32(col)].y;
                    g += vec4<f32>(pose_grad_weighted(f32(col), f32(row), q.x, q.y, q.z, q.w, wq), 0.0);
                }
            }
        }
    }
    let s = reduce_n(li, g, 64u);
    if li == 0u && p < params.n_poses {
        let total_b = sums[2u * params.n_traj + 2u];
        var prev = vec4<f32>(0.0);
        if params.accumulate != 0u {
            prev = grad[p];
        }
        grad[p] = prev + s / (total_b + params.eps_j);
    }
}
