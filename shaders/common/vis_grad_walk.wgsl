// The walk of vis_grad and vis_grad_sg: the gradient of J = sum(B V_union) / (sum B + eps)
// with respect to every pose (x, y, theta) is
// dJ/dpose_p = sum_cells B Q / (1 - V_p) * dV_p/dpose / (S + eps), with B Q = logq[cell].y.
// Workgroup = GRAD_POSES consecutive poses (neighbours along a trajectory) and 64
// invocations, which walk the cells of the union of their discs in this band, loading each
// cell's weight once for all of them: on llvmpipe a load whose address differs between
// invocations is a loop over the SIMD lanes, which cost about as much as the pair itself.
// grad_walk gives one invocation's partial sums; the two kernels differ in how they add
// the 64 of them up.

// Poses per workgroup (the host sizes its dispatch from this through build.rs).
const GRAD_POSES: u32 = 4u;

struct GradWalk {
    p0: u32,  // first pose of the group
    n: u32,   // poses of the group that exist (the last group may have fewer)
    g: array<vec3<f32>, GRAD_POSES>,
}

fn grad_walk(wid: vec3<u32>, nwg: vec3<u32>, li: u32) -> GradWalk {
    let p0 = (wid.y * nwg.x + wid.x) * GRAD_POSES;
    var g: array<vec3<f32>, GRAD_POSES>;
    var q: array<vec4<f32>, GRAD_POSES>;
    let n = min(GRAD_POSES, max(params.n_poses, p0) - p0);
    let w = i32(params.win);
    // Rows of the union of the discs (a pose past the last is a copy of the group's first,
    // so it widens nothing; its sums are dropped).
    var lo = i32(0x7fffffff);
    var hi = -i32(0x7fffffff);
    for (var i = 0u; i < GRAD_POSES; i++) {
        g[i] = vec3<f32>(0.0);
        q[i] = poses[select(p0, p0 + i, i < n)];
        // Clamped so that far-away poses cannot overflow the integer window bounds.
        let fy = i32(floor(clamp(q[i].y, -1e7, 1e7)));
        lo = min(lo, fy - w);
        hi = max(hi, fy + w + 1);
    }
    let r0 = max(lo, i32(params.row0));
    let r1 = min(hi, i32(params.row0 + params.band_rows) - 1);
    let sk = sensor_k();
    let rc2 = sk.r_cut2;
    let lane = i32(li % 8u);
    if n > 0u {
        // Only the cells of the discs of radius r_cut can contribute: the 8 invocations of a
        // group take one row at a time (rows 8 apart), and stride 8 over the union of the
        // discs' spans on it, widened by a cell each side against rounding
        // (pose_grad_weighted cuts at r_cut exactly). A SIMD group of 8 lanes never
        // straddles two rows.
        for (var row = r0 + i32(li / 8u); row <= r1; row += 8) {
            var cs = i32(params.width);
            var ce = -1;
            for (var i = 0u; i < GRAD_POSES; i++) {
                let dy = f32(row) - q[i].y;
                if dy * dy <= rc2 {
                    let h = sqrt(rc2 - dy * dy);
                    let qx = clamp(q[i].x, -1e7, 1e7);
                    cs = min(cs, i32(floor(qx - h)) - 1);
                    ce = max(ce, i32(ceil(qx + h)) + 1);
                }
            }
            cs = max(cs, 0);
            ce = min(ce, i32(params.width) - 1);
            let base = (u32(row) - params.row0) * params.width;
            for (var col = cs + lane; col <= ce; col += 8) {
                let wq = logq[base + u32(col)].y;
                // cells without weight (no belief, or seen almost surely) add nothing;
                // llvmpipe skips the body where all 8 lanes have none
                if wq != 0.0 {
                    for (var i = 0u; i < GRAD_POSES; i++) {
                        g[i] += pose_grad_weighted(sk, f32(col), f32(row), q[i].x, q[i].y, q[i].z, q[i].w, wq);
                    }
                }
            }
        }
    }
    return GradWalk(p0, n, g);
}

// Stores the group's sum s for its pose i (nothing for a pose past the last).
fn grad_store(w: GradWalk, i: u32, s: vec3<f32>) {
    if i < w.n {
        add_grad(w.p0 + i, s);
    }
}
