// Rows of a row-major (N, D) matrix picked by index: dst[i] = src[idx[i]] with idx in wt (as
// f32). CLIP pools the class token / the end token this way. Words: 0 rows, 1 D.
#import nn_bindings

// invocations per workgroup (the host sizes its grids by it: Kernel::groups in nn.rs)
const WG: u32 = 64u;

@compute @workgroup_size(WG)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let d_all = pu(1u);
    if gid.x >= pu(0u) * d_all {
        return;
    }
    let i = gid.x / d_all;
    let d = gid.x % d_all;
    dst[gid.x] = src[u32(wt[i]) * d_all + d];
}
