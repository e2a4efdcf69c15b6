// GroupNorm for CPU adapters (the direct path): the result of nn_groupnorm.wgsl, but one
// invocation per (b, group) walking the group's C / groups x T values three times, with no
// workgroup memory and no barriers (llvmpipe switches every invocation of a workgroup at a
// barrier). The caller keeps 3 (C / groups) T below llvmpipe's 65535 loop iterations per
// invocation. Parameters as nn_groupnorm.wgsl.
#import groupnorm_params
#import nn_bindings
#import groupnorm_out

// invocations per workgroup (the host sizes its grids by it: Kernel::groups in src/kernels/nn/mod.rs)
const WG: u32 = 8u;

@compute @workgroup_size(WG)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let c_all = prm.c;
    let t = prm.t;
    let n_groups = prm.groups;
    let cg = c_all / n_groups;
    if gid.x >= prm.batch * n_groups {
        return;
    }
    let b = gid.x / n_groups;
    let g = gid.x % n_groups;
    let n = cg * t;
    let base = (b * c_all + g * cg) * t;
    // both passes four values an iteration (an llvmpipe loop iteration costs about as much
    // as a few per-lane loads), then the n % 4 left
    let n4 = n / 4u * 4u;
    var s4 = vec4<f32>(0.0);
    for (var i = 0u; i < n4; i += 4u) {
        let j = base + i;
        s4 += vec4<f32>(src[j], src[j + 1u], src[j + 2u], src[j + 3u]);
    }
    var s = (s4.x + s4.y) + (s4.z + s4.w);
    for (var i = n4; i < n; i++) {
        s += src[base + i];
    }
    let mean = s / f32(n);
    var q4 = vec4<f32>(0.0);
    for (var i = 0u; i < n4; i += 4u) {
        let j = base + i;
        let d = vec4<f32>(src[j], src[j + 1u], src[j + 2u], src[j + 3u]) - vec4<f32>(mean);
        q4 += d * d;
    }
    var q = (q4.x + q4.y) + (q4.z + q4.w);
    for (var i = n4; i < n; i++) {
        let d = src[base + i] - mean;
        q += d * d;
    }
    let rstd = inverseSqrt(q / f32(n) + prm.eps);
    for (var cl = 0u; cl < cg; cl++) {
        groupnorm_channel(b, g * cg + cl, base + cl * t, 0u, 1u, mean, rstd);
    }
}
