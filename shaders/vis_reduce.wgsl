// Second stage of the sums: adds the per-chunk partials of vis_sum into the totals
// sums[0 .. n_values], plus the previous band's totals when params.accumulate is set.
// Workgroup = value index.
#import vis_bindings
#import reduce

@compute @workgroup_size(256)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_index) li: u32) {
    let v = wid.x;
    let n_chunks = params.n_chunks;
    var acc = 0.0;
    if v < params.n_values {
        for (var t = li; t < n_chunks; t += 256u) {
            acc += sums[params.n_values * (1u + t) + v];
        }
    }
    let s = reduce256(li, vec4<f32>(acc, 0.0, 0.0, 0.0));
    if li == 0u && v < params.n_values {
        var prev = 0.0;
        if params.accumulate != 0u {
            prev = sums[v];
        }
        sums[v] = prev + s.x;
    }
}
