// Winograd F(3, 5) input transform: 7 points of 7 inputs a tile (common/wino_in.wgsl has the
// layout, parameters and grid; src/kernels/nn/winograd.rs is the CPU twin).
#import wino_in

// outputs a tile
const MT: u32 = 3u;
// inputs a tile
const NIN: u32 = 7u;

// The transform of four columns at once (d_j: input j of each column) and its 7 stores.
fn transform(d0: vec4<f32>, d1: vec4<f32>, d2: vec4<f32>, d3: vec4<f32>, d4: vec4<f32>, d5: vec4<f32>,
             d6: vec4<f32>, at: u32, zs: u32) {
    dst[at] = d0 - 2.0 * d1 - 1.25 * d2 + 2.5 * d3 + 0.25 * d4 - 0.5 * d5;
    dst[at + zs] = (-2.0 / 3.0) * d1 + (2.0 / 3.0) * d2 + 1.5 * d3 - (1.0 / 6.0) * d4 - (1.0 / 3.0) * d5;
    dst[at + 2u * zs] = (-2.0 / 9.0) * d1 + (2.0 / 3.0) * d2 - (7.0 / 18.0) * d3 - (1.0 / 6.0) * d4 + (1.0 / 9.0) * d5;
    dst[at + 3u * zs] = (1.0 / 36.0) * (d1 + d5) - (1.0 / 24.0) * (d2 - d4) - (1.0 / 18.0) * d3;
    dst[at + 4u * zs] = (1.0 / 60.0) * (d1 - d5) - (1.0 / 24.0) * (d2 - d4);
    dst[at + 5u * zs] = (128.0 / 45.0) * d1 - (32.0 / 9.0) * d3 + (32.0 / 45.0) * d5;
    dst[at + 6u * zs] = d6 - 2.0 * d1 + 4.0 * d2 + 2.5 * d3 - 5.0 * d4 - 0.5 * d5;
}

// The four columns' inputs from one row's window of 16 (column i's input j is input 3 i + j).
fn together(first: bool, row: u32, s: i32, t: u32, at: u32, zs: u32) {
    let a = ld4(first, row, s, t);
    let b = ld4(first, row, s + 4, t);
    let e = ld4(first, row, s + 8, t);
    let f = ld4(first, row, s + 12, t);
    let w = array<f32, 16>(a.x, a.y, a.z, a.w, b.x, b.y, b.z, b.w, e.x, e.y, e.z, e.w, f.x, f.y, f.z, f.w);
    transform(vec4<f32>(w[0], w[3], w[6], w[9]), vec4<f32>(w[1], w[4], w[7], w[10]),
              vec4<f32>(w[2], w[5], w[8], w[11]), vec4<f32>(w[3], w[6], w[9], w[12]),
              vec4<f32>(w[4], w[7], w[10], w[13]), vec4<f32>(w[5], w[8], w[11], w[14]),
              vec4<f32>(w[6], w[9], w[12], w[15]), at, zs);
}

// transform of spread's inputs (common/wino_in.wgsl)
fn transform_inputs(d: array<vec4<f32>, 8>, at: u32, zs: u32) {
    transform(d[0], d[1], d[2], d[3], d[4], d[5], d[6], at, zs);
}
