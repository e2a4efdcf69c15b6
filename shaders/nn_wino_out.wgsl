// Winograd F(4, 5) output transform (src/kernels/winograd.rs, the CPU twin): for output
// channel o and the four tile columns n = 4 q .. 4 q + 3 (n = b tiles + tile), the 8 GEMM
// products P_p = prod[(o 8 + p) quads + q] (a vec4 of the four columns each) give
// y[b, o, 4 tile + i] = (A^T P)_i (+ bias[o]) (+ res at the same index) for the i with
// 4 tile + i < T; y is (B, Cout, T) channels-first. Invocation o quads + q over a 2-D grid of
// workgroups.
// Words: 0 Cout, 1 ncols, 2 tiles per batch element, 3 T, 4 flags (1 bias, 8 res), 5 quads.
struct NnParams {
    w: array<vec4<u32>, 4>,
}

@group(0) @binding(0) var<uniform> prm: NnParams;
@group(0) @binding(1) var<storage, read> prod: array<vec4<f32>>;
@group(0) @binding(4) var<storage, read> bias: array<f32>;
@group(0) @binding(5) var<storage, read> res: array<f32>;
@group(0) @binding(7) var<storage, read_write> dst: array<f32>;

fn pu(i: u32) -> u32 {
    return prm.w[i / 4u][i % 4u];
}

// Output `at` = v (+ res[at]) where `ok`.
fn store(at: u32, v: f32, ok: bool, res_on: bool) {
    if ok {
        var y = v;
        if res_on {
            y += res[at];
        }
        dst[at] = y;
    }
}

// The 4 outputs of column n (its products' lane `lane` in the vec4s of A^T P), if n < ncols.
fn column(n: u32, o: u32, y0: f32, y1: f32, y2: f32, y3: f32, res_on: bool) {
    let ncols = pu(1u);
    let tb = pu(2u);
    let t = pu(3u);
    let s0 = 4u * (n % tb);
    let base = ((n / tb) * pu(0u) + o) * t + s0;
    let ok = n < ncols;
    store(base, y0, ok && s0 < t, res_on);
    store(base + 1u, y1, ok && s0 + 1u < t, res_on);
    store(base + 2u, y2, ok && s0 + 2u < t, res_on);
    store(base + 3u, y3, ok && s0 + 3u < t, res_on);
}

// invocations per workgroup (the host sizes its grids by it)
const WG: u32 = 64u;

@compute @workgroup_size(WG)
fn main(@builtin(workgroup_id) wg: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
        @builtin(local_invocation_index) li: u32) {
    let cout = pu(0u);
    let quads = pu(5u);
    let id = (wg.y * nwg.x + wg.x) * WG + li;
    if id >= cout * quads {
        return;
    }
    let o = id / quads;
    let q = id % quads;
    let f = pu(4u);
    let at = o * 8u * quads + q;
    let p0 = prod[at];
    let s1 = prod[at + quads] + prod[at + 2u * quads];
    let d1 = prod[at + quads] - prod[at + 2u * quads];
    let s3 = prod[at + 3u * quads] + prod[at + 4u * quads];
    let d3 = prod[at + 3u * quads] - prod[at + 4u * quads];
    let s5 = prod[at + 5u * quads] + prod[at + 6u * quads];
    let d5 = prod[at + 5u * quads] - prod[at + 6u * quads];
    let p7 = prod[at + 7u * quads];
    var b = vec4<f32>(0.0);
    if (f & 1u) != 0u {
        b = vec4<f32>(bias[o]);
    }
    let y0 = p0 + s1 + s3 + s5 + b;
    let y1 = d1 + 2.0 * d3 + 0.5 * d5 + b;
    let y2 = s1 + 4.0 * s3 + 0.25 * s5 + b;
    let y3 = d1 + 8.0 * d3 + 0.125 * d5 + p7 + b;
    let res_on = (f & 8u) != 0u;
    let n = 4u * q;
    column(n, o, y0.x, y1.x, y2.x, y3.x, res_on);
    column(n + 1u, o, y0.y, y1.y, y2.y, y3.y, res_on);
    column(n + 2u, o, y0.z, y1.z, y2.z, y3.z, res_on);
    column(n + 3u, o, y0.w, y1.w, y2.w, y3.w, res_on);
}
