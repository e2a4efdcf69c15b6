// CLIP preprocessing of sliding windows on the GPU: window c of side `win` at origin
// (origins[2c], origins[2c + 1]) of an RGB `image` (H x W x 3, values 0..255, row-major) is resampled to
// S x S with PIL's antialiased bicubic (a = -0.5, support 2 max(scale, 1), taps clipped to the
// window and the weights renormalised; horizontal then vertical, each rounded to 8 bits as
// PIL does), then normalised with CLIP's mean and std, into
// `crops` (B, 3, S, S). One invocation per output pixel and channel.
// Parameters: CropsParams (`win` the window side, `s` the model's input side).
// the network kernels' layout (common/nn_bindings.wgsl), named for what this kernel reads
@group(0) @binding(1) var<storage, read> image: array<f32>;
@group(0) @binding(3) var<storage, read> origins: array<f32>;
@group(0) @binding(7) var<storage, read_write> crops: array<f32>;

// keep in sync with CropsParams in src/kernels/nn/params.rs
struct CropsParams {
    batch: u32,
    h: u32,
    w: u32,
    win: u32,
    s: u32,
    _pad0: u32,
    _pad1: u32,
    _pad2: u32,
}

@group(0) @binding(0) var<uniform> prm: CropsParams;

fn cubic(x: f32) -> f32 {
    let a = -0.5;
    let t = abs(x);
    if t < 1.0 {
        return ((a + 2.0) * t - (a + 3.0)) * t * t + 1.0;
    }
    if t < 2.0 {
        return (((t - 5.0) * t + 8.0) * t - 4.0) * a;
    }
    return 0.0;
}

// invocations per workgroup (the host sizes its grids by it: Kernel::groups in src/kernels/nn/mod.rs)
const WG: u32 = 64u;

@compute @workgroup_size(WG)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let w_img = prm.w;
    let win = prm.win;
    let s = prm.s;
    if gid.x >= s * s {
        return;
    }
    let ch = gid.y;
    let c = gid.z;
    let oy = gid.x / s;
    let ox = gid.x % s;
    let x0 = origins[2u * c];
    let y0 = origins[2u * c + 1u];
    let scale = f32(win) / f32(s);
    let fs = max(scale, 1.0);
    let support = 2.0 * fs;
    let cx = (f32(ox) + 0.5) * scale;
    let cy = (f32(oy) + 0.5) * scale;
    let xa = u32(max(floor(cx - support + 0.5), 0.0));
    let xb = u32(min(floor(cx + support + 0.5), f32(win)));
    let ya = u32(max(floor(cy - support + 0.5), 0.0));
    let yb = u32(min(floor(cy + support + 0.5), f32(win)));
    var acc = 0.0;
    var wsum_y = 0.0;
    for (var y = ya; y < yb; y++) {
        let wy = cubic((f32(y) + 0.5 - cy) / fs);
        var row = 0.0;
        var wsum_x = 0.0;
        for (var x = xa; x < xb; x++) {
            let wx = cubic((f32(x) + 0.5 - cx) / fs);
            let p = ((u32(y0) + y) * w_img + u32(x0) + x) * 3u + ch;
            row += wx * image[p];
            wsum_x += wx;
        }
        // PIL resamples 8-bit images one axis at a time, rounding and clamping in between
        acc += wy * clamp(floor(row / wsum_x + 0.5), 0.0, 255.0);
        wsum_y += wy;
    }
    var mu = array<f32, 3>(0.48145466, 0.4578275, 0.40821073);
    var sd = array<f32, 3>(0.26862954, 0.26130258, 0.27577711);
    let v = clamp(floor(acc / wsum_y + 0.5), 0.0, 255.0) / 255.0;
    crops[((c * 3u + ch) * s + oy) * s + ox] = (v - mu[ch]) / sd[ch];
}
