// Winograd F(3, 5) output transform: 3 outputs a tile from 7 products (common/wino_out.wgsl
// has the layout, parameters and grid; src/kernels/nn/winograd.rs is the CPU twin).
#import wino_out

// outputs a tile and points of the transform
const MT: u32 = 3u;
const POINTS: u32 = 7u;

// Four tile columns from their products at prod[at + p quads], + b (A^T rows 1, 1, 1, 1, 1,
// 1, 0 / 0, 1, -1, 2, -2, 1/2, 0 / 0, 1, 1, 4, 4, 1/4, 1).
fn outputs(o: u32, q: u32, at: u32, quads: u32, b: vec4<f32>, res_on: bool) {
    let k = pairs(at, quads);
    let p5 = prod[at + 5u * quads];
    let p6 = prod[at + 6u * quads];
    let y0 = k.p0 + k.s1 + k.s3 + p5 + b;
    let y1 = k.d1 + 2.0 * k.d3 + 0.5 * p5 + b;
    let y2 = k.s1 + 4.0 * k.s3 + 0.25 * p5 + p6 + b;
    let n = 4u * q;
    column(n, o, vec4<f32>(y0.x, y1.x, y2.x, 0.0), res_on);
    column(n + 1u, o, vec4<f32>(y0.y, y1.y, y2.y, 0.0), res_on);
    column(n + 2u, o, vec4<f32>(y0.z, y1.z, y2.z, 0.0), res_on);
    column(n + 3u, o, vec4<f32>(y0.w, y1.w, y2.w, 0.0), res_on);
}
