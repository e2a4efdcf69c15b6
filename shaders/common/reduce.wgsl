// Deterministic workgroup tree reduction of one vec4 per invocation over n (a power of two,
// at most 256) invocations.
var<workgroup> red: array<vec4<f32>, 256>;

// Must be called from uniform control flow by all 256 invocations; result valid in lane 0.
fn reduce256(li: u32, x: vec4<f32>) -> vec4<f32> {
    return reduce_n(li, x, 256u);
}

// As reduce256 for a workgroup of n invocations.
fn reduce_n(li: u32, x: vec4<f32>, n: u32) -> vec4<f32> {
    red[li] = x;
    workgroupBarrier();
    for (var s = n / 2u; s > 0u; s >>= 1u) {
        if li < s {
            red[li] = red[li] + red[li + s];
        }
        workgroupBarrier();
    }
    let r = red[0];
    workgroupBarrier();
    return r;
}
