// vis_grad for adapters with subgroups: the same walk (common/vis_grad_walk.wgsl), but the
// 64 invocations' partial sums are added within each subgroup (subgroupAdd) and then over
// the subgroups by invocation 0 in a fixed order, with one barrier instead of the tree
// reduction's seven per pose. On llvmpipe (8-lane subgroups) each barrier is a switch of
// all 8 SIMD groups of the workgroup, and the tree took about 1.5 ms of vis_grad's 13 at
// K = 5.
#import vis_bindings
#import sensor
#import vis_grad_walk

// per subgroup (at most 64, for 1-lane subgroups) and pose
var<workgroup> part: array<vec3<f32>, 256>;

@compute @workgroup_size(64)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
        @builtin(local_invocation_index) li: u32, @builtin(subgroup_size) sg_size: u32,
        @builtin(subgroup_invocation_id) sg_lane: u32) {
    let w = grad_walk(wid, nwg, li);
    // a one-dimensional workgroup: subgroup j holds invocations j sg_size .. (j + 1) sg_size - 1
    let sg = li / sg_size;
    for (var i = 0u; i < GRAD_POSES; i++) {
        let s = subgroupAdd(w.g[i]);
        if sg_lane == 0u {
            part[sg * GRAD_POSES + i] = s;
        }
    }
    workgroupBarrier();
    if li == 0u {
        let groups = (64u + sg_size - 1u) / sg_size;
        for (var i = 0u; i < GRAD_POSES; i++) {
            var s = vec3<f32>(0.0);
            for (var j = 0u; j < groups; j++) {
                s += part[j * GRAD_POSES + i];
            }
            grad_store(w, i, s);
        }
    }
}
