// Rows of a row-major (N, D) matrix picked by index: picked[i] = rows[indices[i]] (indices as
// f32). CLIP pools the class token / the end token this way. Parameters: GatherParams.
// the network kernels' layout (common/nn_bindings.wgsl), named for what this kernel reads
@group(0) @binding(1) var<storage, read> rows: array<f32>;
@group(0) @binding(3) var<storage, read> indices: array<f32>;
@group(0) @binding(7) var<storage, read_write> picked: array<f32>;

// keep in sync with GatherParams in src/kernels/nn/params.rs
struct GatherParams {
    rows: u32,
    d: u32,
    _pad0: u32,
    _pad1: u32,
}

@group(0) @binding(0) var<uniform> prm: GatherParams;

// invocations per workgroup (the host sizes its grids by it: Kernel::groups in src/kernels/nn/mod.rs)
const WG: u32 = 64u;

@compute @workgroup_size(WG)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let d_all = prm.d;
    if gid.x >= prm.rows * d_all {
        return;
    }
    let i = gid.x / d_all;
    let d = gid.x % d_all;
    picked[gid.x] = rows[u32(indices[i]) * d_all + d];
}
