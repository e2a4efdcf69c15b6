// logq = (log(1 - V_union), B (1 - V_union)) from the per-trajectory maps, for plans whose
// vis_forward ran in trajectory groups: 1 - V_union = prod_b (1 - V_b). Invocation = cell of
// the band (two-dimensional grid for large bands).
#import vis_bindings

// invocations per workgroup (the host sizes its grids by it, visibility.rs)
const WG: u32 = 64u;

@compute @workgroup_size(WG)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let cells = params.width * params.band_rows;
    let cell = gid.y * nwg.x * 64u + gid.x;
    if cell >= cells {
        return;
    }
    var lq = 0.0;
    for (var b = 0u; b < params.n_traj; b++) {
        // V_b rounds to 1 where a trajectory sees the cell almost surely; 1e-30 keeps the
        // log finite (exp(lq) is then 0 to f32 either way).
        lq += log(max(1.0 - vb[b * cells + cell], 1e-30));
    }
    logq[cell] = logq_entry(lq, belief[cell]);
}
