// Deterministic workgroup tree reduction of one vec4 per invocation over 256 invocations.
var<workgroup> red: array<vec4<f32>, 256>;

// Must be called from uniform control flow by all 256 invocations; result valid in lane 0.
fn reduce256(li: u32, x: vec4<f32>) -> vec4<f32> {
    red[li] = x;
    workgroupBarrier();
    for (var s = 128u; s > 0u; s >>= 1u) {
        if li < s {
            red[li] = red[li] + red[li + s];
        }
        workgroupBarrier();
    }
    let r = red[0];
    workgroupBarrier();
    return r;
}
