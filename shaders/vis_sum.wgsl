// First stage of the sums: workgroup (chunk, b) adds up SUM_CHUNK cells of V_b and B V_b
// (b < K) or of V_union, B V_union and B (b = K) into per-chunk partials (see vis_bindings).
#import vis_bindings
#import reduce

const SUM_CHUNK: u32 = 16384u;

@compute @workgroup_size(256)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_index) li: u32) {
    let chunk = wid.x;
    let b = wid.y;
    let cells = params.width * params.band_rows;
    let first = chunk * SUM_CHUNK;
    let last = min(first + SUM_CHUNK, cells);
    var acc = vec4<f32>(0.0);
    for (var c = first + li; c < last; c += 256u) {
        let bel = belief[c];
        if b < params.n_traj {
            let v = vb[b * cells + c];
            acc += vec4<f32>(bel * v, v, 0.0, 0.0);
        } else {
            let v = 1.0 - exp(logq[c].x);
            acc += vec4<f32>(bel * v, v, bel, 0.0);
        }
    }
    let s = reduce256(li, acc);
    if li == 0u {
        let part = params.n_values * (1u + chunk);
        if b < params.n_traj {
            sums[part + 2u * b] = s.x;
            sums[part + 2u * b + 1u] = s.y;
        } else {
            let k2 = 2u * params.n_traj;
            sums[part + k2] = s.x;
            sums[part + k2 + 1u] = s.y;
            sums[part + k2 + 2u] = s.z;
        }
    }
}
