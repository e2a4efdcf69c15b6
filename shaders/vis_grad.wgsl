// Gradient of J = sum(B V_union) / (sum B + eps) with respect to every pose (x, y, theta):
// dJ/dpose_p = sum_cells B Q / (1 - V_p) * dV_p/dpose / (S + eps), with B Q = logq[cell].y.
// Workgroup = pose; invocations stride over the cells of the pose's window in this band.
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
            let ww = u32(c1 - c0 + 1);
            let n = ww * u32(r1 - r0 + 1);
            let inv_ww = 1.0 / f32(ww);
            for (var k = li; k < n; k += 64u) {
                // k / ww in float, and vectorised: (k + 0.5) / ww lies at least 0.5 / ww from an
                // integer, more than the rounding of the reciprocal for windows below 2^22 cells
                let dr = u32(floor((f32(k) + 0.5) * inv_ww));
                let col = u32(c0) + k - dr * ww;
                let row = u32(r0) + dr;
                let cell = (row - params.row0) * params.width + col;
                let pc = pose_visibility_grad(f32(col), f32(row), q.x, q.y, q.z, q.w);
                let wgt = logq[cell].y / (1.0 - pc.v);
                g += wgt * vec4<f32>(pc.dv_dx, pc.dv_dy, pc.dv_dtheta, 0.0);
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
