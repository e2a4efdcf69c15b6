// Prepares each pose's heading vector: poses[2p + 1] = (cos theta, sin theta) of poses[2p].z.
// One invocation per pose.
#import vis_bindings

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let p = gid.x;
    if p >= params.n_poses {
        return;
    }
    let th = poses[2u * p].z;
    poses[2u * p + 1u] = vec4<f32>(cos(th), sin(th), 0.0, 0.0);
}
