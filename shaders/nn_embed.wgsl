// Token embeddings of the CLIP towers, row-major (B L, D):
//   EMBED_VISION: row (b, 0) = class embedding (`table`) + positions[0]; row (b, l) = patch row
//          input[(b (L - 1) + l - 1)] + positions[l] (positions: (L, D));
//   EMBED_TEXT: row (b, l) = token embedding `table` [ids (`input`, as f32) [b L + l]] +
//          positions[l].
// One invocation per element. Parameters: EmbedParams (`mode` EMBED_VISION or EMBED_TEXT).
#import flags
// the network kernels' layout (common/nn_bindings.wgsl), named for what this kernel reads
@group(0) @binding(1) var<storage, read> input: array<f32>;
@group(0) @binding(3) var<storage, read> table: array<f32>;
@group(0) @binding(4) var<storage, read> positions: array<f32>;
@group(0) @binding(7) var<storage, read_write> embeddings: array<f32>;

// keep in sync with EmbedParams in src/kernels/nn/params.rs
struct EmbedParams {
    batch: u32,
    l: u32,
    d: u32,
    mode: u32,
}

@group(0) @binding(0) var<uniform> prm: EmbedParams;

// invocations per workgroup (the host sizes its grids by it: Kernel::groups in src/kernels/nn/mod.rs)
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
            v = table[d];
        } else {
            v = input[(b * (l_all - 1u) + l - 1u) * d_all + d];
        }
    } else {
        let id = u32(input[row]);
        v = table[id * d_all + d];
    }
    embeddings[i] = v + positions[l * d_all + d];
}
