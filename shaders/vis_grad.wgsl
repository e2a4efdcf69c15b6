// Gradient of J with respect to every pose (the walk: common/vis_grad_walk.wgsl), the 64
// invocations' partial sums added by a workgroup tree reduction. Adapters with subgroups
// run vis_grad_sg instead.
#import vis_bindings
#import sensor
#import reduce
#import vis_grad_walk

@compute @workgroup_size(64)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
        @builtin(local_invocation_index) li: u32) {
    let w = grad_walk(wid, nwg, li);
    for (var i = 0u; i < GRAD_POSES; i++) {
        let s = reduce_n(li, vec4<f32>(w.g[i], 0.0), 64u);
        if li == 0u {
            grad_store(w, i, s.xyz);
        }
    }
}
