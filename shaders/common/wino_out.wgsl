// The shared part of the Winograd output transforms nn_wino_out (F(4, 5)) and nn_wino3_out
// (F(3, 5)); src/kernels/nn/winograd.rs is their CPU twin. For output channel o and the four tile
// columns n = 4 q .. 4 q + 3 (n = b tiles + tile), the GEMM products P_p = prod[(o POINTS + p)
// quads + q] (a vec4 of the four columns each) give y[b, o, MT tile + i] = (A^T P)_i (+ bias[o])
// (+ res at the same index) for the i with MT tile + i < T, in the including shader's
// `outputs`; y is (B, Cout, T) channels-first. Invocation o quads + q over a 2-D grid of
// workgroups.
// Parameters: WinoOutParams (tiles per batch element; flags EPI_BIAS, EPI_RES).
// keep in sync with WinoOutParams in src/kernels/nn/params.rs
struct WinoOutParams {
    cout: u32,
    ncols: u32,
    tiles: u32,
    t: u32,
    flags: u32,
    quads: u32,
    _pad0: u32,
    _pad1: u32,
}

@group(0) @binding(0) var<uniform> prm: WinoOutParams;

@group(0) @binding(1) var<storage, read> prod: array<vec4<f32>>;
@group(0) @binding(4) var<storage, read> bias: array<f32>;
@group(0) @binding(5) var<storage, read> res: array<f32>;
@group(0) @binding(7) var<storage, read_write> dst: array<f32>;

#import flags
#import store_res

// Output `at` = v (+ res[at]) where `ok`.
fn store(at: u32, v: f32, ok: bool, res_on: bool) {
    if ok {
        store_y(at, v, res_on);
    }
}

// Where column n's outputs start in dst, its first step and whether the column exists.
struct Col {
    base: u32,
    s0: u32,
    ok: bool,
}

fn column_at(n: u32, o: u32) -> Col {
    let tb = prm.tiles;
    let s0 = MT * (n % tb);
    return Col(((n / tb) * prm.cout + o) * prm.t + s0, s0, n < prm.ncols);
}

// Products 0..4 as both tiles' A^T takes them: point 0, and the sums and differences of the
// points 1 / -1 and 2 / -2.
struct Pairs {
    p0: vec4<f32>,
    s1: vec4<f32>,
    d1: vec4<f32>,
    s3: vec4<f32>,
    d3: vec4<f32>,
}

fn pairs(at: u32, quads: u32) -> Pairs {
    let p1 = prod[at + quads];
    let p2 = prod[at + 2u * quads];
    let p3 = prod[at + 3u * quads];
    let p4 = prod[at + 4u * quads];
    return Pairs(prod[at], p1 + p2, p1 - p2, p3 + p4, p3 - p4);
}

// The MT outputs y.x, y.y, ... of column n (one lane of the vec4s of A^T P).
fn column(n: u32, o: u32, y: vec4<f32>, res_on: bool) {
    let c = column_at(n, o);
    let t = prm.t;
    store(c.base, y.x, c.ok && c.s0 < t, res_on);
    store(c.base + 1u, y.y, c.ok && c.s0 + 1u < t, res_on);
    store(c.base + 2u, y.z, c.ok && c.s0 + 2u < t, res_on);
    if MT > 3u {
        store(c.base + 3u, y.w, c.ok && c.s0 + 3u < t, res_on);
    }
}

#import grid2d

@compute @workgroup_size(WG)
fn main(@builtin(workgroup_id) wg: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
        @builtin(local_invocation_index) li: u32) {
    let cout = prm.cout;
    let quads = prm.quads;
    let id = grid_id(wg, nwg, li);
    if id >= cout * quads {
        return;
    }
    let o = id / quads;
    let q = id % quads;
    let f = prm.flags;
    var b = vec4<f32>(0.0);
    if (f & EPI_BIAS) != 0u {
        b = vec4<f32>(bias[o]);
    }
    outputs(o, q, o * POINTS * quads + q, quads, b, (f & EPI_RES) != 0u);
}
