// Prepares each pose for the hot loops: poses[p] = (x, y, cos theta, sin theta) from the
// input pose poses[P + p] = (x, y, theta, 0). One invocation per pose.
#import vis_bindings

// invocations per workgroup (the host sizes its grids by it, visibility.rs)
const WG: u32 = 64u;

@compute @workgroup_size(WG)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let p = gid.x;
    if p >= params.n_poses {
        return;
    }
    let q = poses[params.n_poses + p];
    poses[p] = vec4<f32>(q.x, q.y, cos(q.z), sin(q.z));
}
