// Winograd F(4, 5) output transform: 4 outputs a tile from 8 products (common/wino_out.wgsl
// has the layout, parameters and grid; src/kernels/nn/winograd.rs is the CPU twin).
#import wino_out

// outputs a tile and points of the transform
const MT: u32 = 4u;
const POINTS: u32 = 8u;

// Four tile columns from their products at prod[at + p quads], + b.
fn outputs(o: u32, q: u32, at: u32, quads: u32, b: vec4<f32>, res_on: bool) {
    let k = pairs(at, quads);
    let s5 = prod[at + 5u * quads] + prod[at + 6u * quads];
    let d5 = prod[at + 5u * quads] - prod[at + 6u * quads];
    let p7 = prod[at + 7u * quads];
    let y0 = k.p0 + k.s1 + k.s3 + s5 + b;
    let y1 = k.d1 + 2.0 * k.d3 + 0.5 * d5 + b;
    let y2 = k.s1 + 4.0 * k.s3 + 0.25 * s5 + b;
    let y3 = k.d1 + 8.0 * k.d3 + 0.125 * d5 + p7 + b;
    let n = 4u * q;
    column(n, o, vec4<f32>(y0.x, y1.x, y2.x, y3.x), res_on);
    column(n + 1u, o, vec4<f32>(y0.y, y1.y, y2.y, y3.y), res_on);
    column(n + 2u, o, vec4<f32>(y0.z, y1.z, y2.z, y3.z), res_on);
    column(n + 3u, o, vec4<f32>(y0.w, y1.w, y2.w, y3.w), res_on);
}
