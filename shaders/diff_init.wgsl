// The sampler's starting noise x_K ~ N(0, I) on (B, C, T) into `out`, with the start poses
// (`starts`, B x C) imposed on t = 0 when inpainting (flag DIFF_INPAINT).
#import diff_bindings
#import rng

// invocations per workgroup (the host sizes its grids by it)
const WG: u32 = 64u;

@compute @workgroup_size(WG)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = gid.x;
    if i >= prm.n {
        return;
    }
    let c_all = prm.channels;
    let t_all = prm.horizon;
    var y = gauss(prm.seed, prm.stream, i);
    if (prm.flags & DIFF_INPAINT) != 0u && i % t_all == 0u {
        let b = i / (c_all * t_all);
        let c = (i / t_all) % c_all;
        y = starts[b * c_all + c];
    }
    out[i] = y;
}
