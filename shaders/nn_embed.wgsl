// Token embeddings of the CLIP towers, row-major (B L, D):
//   mode 0 (vision): row (b, 0) = class embedding (wt) + pos[0]; row (b, l) = patch row
//          src[(b (L - 1) + l - 1)] + pos[l], pos = bias (L, D);
//   mode 1 (text): row (b, l) = token_embedding (wt) [ids (src, as f32) [b L + l]] + pos[l].
// One invocation per element. Parameters: EmbedParams (`mode` EMBED_VISION or EMBED_TEXT).
#import flags
#import nn_bindings

// keep in sync with EmbedParams in src/kernels/nn/params.rs
struct EmbedParams {
    batch: u32,
    l: u32,
    d: u32,
    mode: u32,
}

@group(0) @binding(0) var<uniform> prm: EmbedParams;

// invocations per workgroup (the host sizes its grids by it: Kernel::groups in nn.rs)
const WG: u32 = 64u;

@compute @workgroup_size(WG)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let l_all = prm.l;
    let d_all = prm.d;
    let i = gid.x;
    if i >= prm.batch * l_all * d_all {
        return;
    }
    let d = i % d_all;
    let row = i / d_all;
    let l = row % l_all;
    let b = row / l_all;
    var v: f32;
    if prm.mode == EMBED_VISION {
        if l == 0u {
            v = wt[d];
        } else {
            v = src[(b * (l_all - 1u) + l - 1u) * d_all + d];
        }
    } else {
        let id = u32(src[row]);
        v = wt[id * d_all + d];
    }
    dst[i] = v + bias[l * d_all + d];
}
