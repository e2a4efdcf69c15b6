// The sampler's starting noise x_K ~ N(0, I) on (B, C, T), with the start poses imposed
// on t = 0 when inpainting. Words: 0 n = B C T, 1 C, 2 T, 3 seed, 4 stream, 5 flags (1 inpaint).
#import nn_bindings
#import rng

// invocations per workgroup (the host sizes its grids by it: Kernel::groups in nn.rs)
const WG: u32 = 64u;

@compute @workgroup_size(WG)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = gid.x;
    if i >= pu(0u) {
        return;
    }
    let c_all = pu(1u);
    let t_all = pu(2u);
    var y = gauss(pu(3u), pu(4u), i);
    if (pu(5u) & 1u) != 0u && i % t_all == 0u {
        let b = i / (c_all * t_all);
        let c = (i / t_all) % c_all;
        y = wt[b * c_all + c];
    }
    dst[i] = y;
}
