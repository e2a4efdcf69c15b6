// Winograd F(4, 5) input transform: 8 points of 8 inputs a tile (common/wino_in.wgsl has the
// layout, parameters and grid; src/kernels/nn/winograd.rs is the CPU twin).
#import wino_in

// outputs a tile
const MT: u32 = 4u;
// inputs a tile
const NIN: u32 = 8u;

// The transform of four columns at once (d_j: input j of each column) and its 8 stores.
fn transform(d0: vec4<f32>, d1: vec4<f32>, d2: vec4<f32>, d3: vec4<f32>, d4: vec4<f32>, d5: vec4<f32>,
             d6: vec4<f32>, d7: vec4<f32>, at: u32, zs: u32) {
    // rows 1 / 2, 3 / 4 and 5 / 6 of B^T are even +- odd parts
    let e1 = (17.0 / 18.0) * d4 - (2.0 / 9.0) * (d2 + d6);
    let o1 = (17.0 / 18.0) * d3 - (2.0 / 9.0) * (d1 + d5);
    let e3 = (1.0 / 360.0) * d2 - (1.0 / 72.0) * d4 + (1.0 / 90.0) * d6;
    let o3 = (1.0 / 180.0) * d1 - (1.0 / 36.0) * d3 + (1.0 / 45.0) * d5;
    let e5 = (128.0 / 45.0) * d2 - (32.0 / 9.0) * d4 + (32.0 / 45.0) * d6;
    let o5 = (64.0 / 45.0) * d1 - (16.0 / 9.0) * d3 + (16.0 / 45.0) * d5;
    dst[at] = d0 - d6 + 5.25 * (d4 - d2);
    dst[at + zs] = e1 + o1;
    dst[at + 2u * zs] = e1 - o1;
    dst[at + 3u * zs] = e3 + o3;
    dst[at + 4u * zs] = e3 - o3;
    dst[at + 5u * zs] = e5 + o5;
    dst[at + 6u * zs] = e5 - o5;
    dst[at + 7u * zs] = d7 - d1 + 5.25 * (d3 - d5);
}

// The four columns' inputs from one row's window of 20 (column i's input j is input 4 i + j:
// a transpose of these five vec4s).
fn together(first: bool, row: u32, s: i32, t: u32, at: u32, zs: u32) {
    let a = ld4(first, row, s, t);
    let b = ld4(first, row, s + 4, t);
    let e = ld4(first, row, s + 8, t);
    let f = ld4(first, row, s + 12, t);
    let g = ld4(first, row, s + 16, t);
    transform(vec4<f32>(a.x, b.x, e.x, f.x), vec4<f32>(a.y, b.y, e.y, f.y), vec4<f32>(a.z, b.z, e.z, f.z),
              vec4<f32>(a.w, b.w, e.w, f.w), vec4<f32>(b.x, e.x, f.x, g.x), vec4<f32>(b.y, e.y, f.y, g.y),
              vec4<f32>(b.z, e.z, f.z, g.z), vec4<f32>(b.w, e.w, f.w, g.w), at, zs);
}

// transform of spread's inputs (common/wino_in.wgsl)
fn transform_inputs(d: array<vec4<f32>, 8>, at: u32, zs: u32) {
    transform(d[0], d[1], d[2], d[3], d[4], d[5], d[6], d[7], at, zs);
}
