// The bindings and the input load of the kernels that gather a convolution's inputs into the
// GEMM's B operand (nn_im2col_conv, the Winograd input transforms): the inputs src
// and src2 (the second input of a concat), and dst as vec4s (one row of four columns).

@group(0) @binding(1) var<storage, read> src: array<f32>;
@group(0) @binding(2) var<storage, read> src2: array<f32>;
@group(0) @binding(7) var<storage, read_write> dst: array<vec4<f32>>;

// Input step s of the row starting at `row` of a convolution's src (`first`) or src2; 0
// outside 0..t. The index is clamped instead of branched on, so the load is always in bounds.
// Callers pass `first` as a literal, so each inlined copy reads one buffer (llvmpipe runs a
// small `if` under a mask, both sides' loads included).
fn ld(first: bool, row: u32, s: i32, t: u32) -> f32 {
    let at = row + u32(clamp(s, 0, i32(t) - 1));
    var v: f32;
    if first {
        v = src[at];
    } else {
        v = src2[at];
    }
    return select(0.0, v, s >= 0 && s < i32(t));
}
