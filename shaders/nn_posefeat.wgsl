// The network's input with pose features (src/model/unet/pose.rs, its CPU twin): for every
// sample b, channel ch and pose ti of the output (B, C + F, T) channels-first, the first C
// channels copy the sample (B, C, T), and channel C + f is plane f of the pose-feature maps
// (F, GH, GW) read bilinearly between cell centres at the pose's encoded position
// (x/W - 0.5, y/H - 0.5), clamped to the border cells. Parameters: PoseFeatParams.
// the network kernels' layout (common/nn_bindings.wgsl), named for what this kernel reads
@group(0) @binding(1) var<storage, read> xs: array<f32>;
@group(0) @binding(3) var<storage, read> planes: array<f32>;
@group(0) @binding(7) var<storage, read_write> net_in: array<f32>;

// keep in sync with PoseFeatParams in src/kernels/nn/params.rs
struct PoseFeatParams {
    batch: u32,
    t: u32,
    c: u32,
    f: u32,
    gh: u32,
    gw: u32,
    _pad0: u32,
    _pad1: u32,
}

@group(0) @binding(0) var<uniform> prm: PoseFeatParams;

// invocations per workgroup (the host sizes its grids by it: Kernel::groups in src/kernels/nn/mod.rs)
const WG: u32 = 64u;

// cell coordinate of encoded position `e` on an axis of `n` cells: (lower cell, upper, weight)
fn axis(e: f32, n: u32) -> vec3<f32> {
    var u = clamp((e + 0.5) * f32(n) - 0.5, 0.0, f32(n - 1u));
    // NaN fails both comparisons of clamp on some adapters: send it to cell 0
    if !(u >= 0.0) {
        u = 0.0;
    }
    let i0 = min(u32(floor(u)), max(n, 2u) - 2u);
    let i1 = min(i0 + 1u, n - 1u);
    return vec3<f32>(f32(i0), f32(i1), u - f32(i0));
}

@compute @workgroup_size(WG)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let t = prm.t;
    let cin = prm.c + prm.f;
    if gid.x >= prm.batch * cin * t {
        return;
    }
    let ti = gid.x % t;
    let ch = (gid.x / t) % cin;
    let b = gid.x / (t * cin);
    let base = b * prm.c * t + ti;
    if ch < prm.c {
        net_in[gid.x] = xs[base + ch * t];
        return;
    }
    let ax = axis(xs[base], prm.gw);
    let ay = axis(xs[base + t], prm.gh);
    let x0 = u32(ax.x);
    let x1 = u32(ax.y);
    let y0 = u32(ay.x);
    let y1 = u32(ay.y);
    let gw = prm.gw;
    let p = (ch - prm.c) * prm.gh * gw;
    let top = planes[p + y0 * gw + x0] * (1.0 - ax.z) + planes[p + y0 * gw + x1] * ax.z;
    let bot = planes[p + y1 * gw + x0] * (1.0 - ax.z) + planes[p + y1 * gw + x1] * ax.z;
    net_in[gid.x] = top * (1.0 - ay.z) + bot * ay.z;
}
